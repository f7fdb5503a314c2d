"""MCAP recordings: every message type round-trips byte for byte, channels carry msgpack with
the exported JSON Schema, the Foxglove views use Foxglove's own schemas, a truncated file
reads up to its last valid record, rotation keeps the disk budget."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import jsonschema
import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import schemas
from schemas import TOPICS, Message, decode, encode, json_schema, key
from services.recording.files import (
    MSGPACK,
    RecordingError,
    RecordingWriter,
    RotationSettings,
    read_recording,
    recording_files,
)
from services.recording.views import FoxgloveViews, score_colours
from tests.schemas.test_codec import models, same

#: a key of the wire contract for every message type that travels on a topic of its own
KEY_OF: dict[type[Message], str] = {}
for _t in TOPICS.values():
    _name = _t.name.replace("{service}", "planner")
    KEY_OF.setdefault(_t.message, key(_name))
    if _t.reply is not None:  # replies are not published: they still round-trip as bytes
        KEY_OF.setdefault(_t.reply, key(f"replies/{_t.reply.SCHEMA_NAME}"))


def _envelope(n: int) -> schemas.Envelope:
    """An E_t on ``n`` speeds."""
    return schemas.Envelope(
        speeds=np.linspace(0, 80, n),
        a_x_max_acc=np.full(n, 8.0),
        a_x_max_dec=np.full(n, 20.0),
        a_y_max=np.full(n, 22.0),
        c=np.full(n, 2.0),
        rho_e=np.ones(3),
    )


def _summary(path: Path) -> Any:
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        return make_reader(fh).get_summary()


def _as_json_value(obj: Any) -> Any:
    """A decoded msgpack value as JSON sees it: arrays (ext type 1) as nested lists."""
    if isinstance(obj, msgpack.ExtType):
        dtype, shape, raw = msgpack.unpackb(obj.data, raw=False)
        return np.frombuffer(raw, dtype=np.dtype(dtype)).reshape(shape).tolist()
    if isinstance(obj, dict):
        return {k: _as_json_value(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_as_json_value(v) for v in obj]
    return obj


@pytest.mark.parametrize("cls", sorted(KEY_OF, key=lambda c: c.__name__), ids=lambda c: c.__name__)
def test_every_message_type_round_trips_byte_for_byte(cls: type[Message], tmp_path: Path) -> None:
    counter = iter(range(10**6))

    @given(st.lists(models(cls), min_size=1, max_size=4))
    @settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    def check(msgs: list[Message]) -> None:
        folder = tmp_path / f"r{next(counter)}"
        w = RecordingWriter(folder)
        payloads = [encode(m) for m in msgs]
        for i, p in enumerate(payloads):
            w.raw(KEY_OF[cls], p, 1_000_000_000 + i)
        w.close()
        got = list(read_recording(w.path))
        assert [m.payload for m in got] == payloads
        assert all(m.topic == KEY_OF[cls] and m.encoding == MSGPACK for m in got)
        assert [m.log_time for m in got] == [1_000_000_000 + i for i in range(len(msgs))]
        for m, orig in zip(got, msgs, strict=True):
            assert same(decode(m.payload, cls), orig)

    check()


def test_channels_carry_msgpack_with_the_exported_json_schema_and_validate(
    tmp_path: Path,
) -> None:
    w = RecordingWriter(tmp_path)
    ego = schemas.EgoState(
        x=1.0, y=2.0, psi=0.1, vx=30.0, vy=0.2, r=0.01, s=12.0, l=0.5, cov=np.eye(6)
    )
    ego.header.stamp = 3.25
    env = _envelope(5)
    for k, m in ((key("state/ego"), ego), (key("wm/envelope"), env)):
        w.raw(k, encode(m), time.time_ns())
    w.raw("somebody/else", b"\x01\x02", time.time_ns())  # outside the contract: kept too
    w.close()
    summary = _summary(w.path)
    by_topic = {c.topic: c for c in summary.channels.values()}
    assert set(by_topic) == {key("state/ego"), key("wm/envelope"), "somebody/else"}
    for k, cls in ((key("state/ego"), schemas.EgoState), (key("wm/envelope"), schemas.Envelope)):
        ch = by_topic[k]
        sch = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "msgpack"
        assert (sch.name, sch.encoding) == (cls.SCHEMA_NAME, "jsonschema")
        assert json.loads(sch.data) == json_schema(cls)
    for m in read_recording(w.path, topics=["state/ego", "wm/envelope"]):
        sch = summary.schemas[by_topic[m.topic].schema_id]
        value = _as_json_value(msgpack.unpackb(m.payload, raw=False))
        jsonschema.validate(value, json.loads(sch.data))
    meta = _metadata(w.path)
    assert meta["limitrace"]["file_index"] == "0"


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}


@given(st.floats(0.0, 1.0))
@settings(max_examples=25, deadline=None)
def test_a_file_cut_anywhere_reads_a_prefix_of_what_was_written(frac: float) -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        w = RecordingWriter(d, settings=RotationSettings(chunk_kb=2))
        sent = []
        for i in range(400):
            m = schemas.SafetyMode(mode=schemas.Mode(i % 3))
            m.header.seq = i
            p = encode(m)
            sent.append(p)
            w.raw(key("safety/mode"), p, i)
        w.close()
        data = w.path.read_bytes()
        cut = Path(d) / "cut.mcap"
        cut.write_bytes(data[: max(8, int(len(data) * frac))])
        notes: list[str] = []
        got = [m.payload for m in read_recording(cut, on_truncated=notes.append)]
        assert got == sent[: len(got)]
        if frac < 0.5:  # half of the file is gone: it says so
            assert len(got) < len(sent) and notes and "cut short" in notes[0]


@pytest.mark.parametrize(
    ("content", "what"),
    [(b"", "empty"), (b"PK\x03\x04 a zip file", "not an MCAP"), (b"\x89MCA", "not an MCAP")],
)
def test_a_foreign_file_is_refused_with_a_clear_error(
    tmp_path: Path, content: bytes, what: str
) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    with pytest.raises(RecordingError, match=what):
        list(read_recording(p))
    with pytest.raises(RecordingError, match="no such file"):
        list(read_recording(tmp_path / "missing.mcap"))


def test_rotation_by_size_keeps_the_disk_budget_and_every_file_reads(tmp_path: Path) -> None:
    st_ = RotationSettings(max_file_mb=0.02, budget_mb=0.06, flush_s=1e-3, chunk_kb=4)
    w = RecordingWriter(tmp_path, settings=st_)
    rng = np.random.default_rng(0)
    sent = []
    for i in range(3000):
        p = rng.bytes(64)  # incompressible
        sent.append(p)
        w.raw(key("sensors/imu"), p, i)
        if i % 50 == 0:
            w.tick()
    w.close()
    files = recording_files([tmp_path])
    assert len(w.files) > 4 and len(files) < len(w.files)  # rotated, and the oldest deleted
    assert sum(f.stat().st_size for f in files) <= st_.budget_mb * 1e6 + st_.max_file_mb * 2e6
    kept = [m.payload for f in files for m in read_recording(f)]
    assert kept == sent[len(sent) - len(kept) :]  # what is left is the newest, in order


def test_rotation_settings_refuse_nonsense() -> None:
    with pytest.raises(ValueError, match="hold at least one file"):
        RotationSettings(max_file_mb=100, budget_mb=10)
    with pytest.raises(ValueError, match="must be > 0"):
        RotationSettings(flush_s=0)


def test_views_use_foxglove_schemas_and_their_json_validates(tmp_path: Path) -> None:
    w = RecordingWriter(tmp_path)
    views = FoxgloveViews(w.context)
    n = 200
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    track = schemas.TrackGeometry(
        name="circle",
        length=2 * np.pi * 100,
        s=th * 100,
        x=100 * np.cos(th),
        y=100 * np.sin(th),
        psi=th + np.pi / 2,
        kappa=np.full(n, 0.01),
        w_left=np.full(n, 6.0),
        w_right=np.full(n, 6.0),
    )
    views.set_track(track, 1)
    car = schemas.VehicleTruth(id=0, x=100.0, y=0.0, psi=np.pi / 2, vx=40.0, vy=0.0, r=0.4)
    opp = schemas.VehicleTruth(id=1, x=90.0, y=30.0, psi=2.0, vx=38.0, vy=0.0, r=0.4)
    k, h = 36, 20
    cands = schemas.Candidates(
        points=np.zeros((k, h, 9)),
        score=np.linspace(-1, 1, k),
        s_safety=np.zeros(k),
        s_speed=np.zeros(k),
        s_violation=np.zeros(k),
        rho_track=np.zeros(k),
        rho_opponent=np.zeros(k),
        eta_lim_max=np.zeros(k),
        rejected=np.arange(k) % 4 == 0,
        selected=35,
    )
    scan = schemas.LidarScan(
        t_meas=1.0, points=np.ones((50, 4), dtype=np.float32), mount=np.array([1.0, 0, 1.5, 0])
    )
    mode = schemas.SafetyMode(mode=schemas.Mode(1), reasons=["dropout: wheels"], source="automatic")
    env = _envelope(3)
    for topic, m in (
        ("sim/ground_truth", schemas.GroundTruth(ego=car, opponents=[opp])),
        ("state/ego", schemas.EgoState(x=1, y=2, psi=0, vx=1, vy=0, r=0, s=0, l=0, cov=np.eye(6))),
        ("plan/candidates", cands),
        ("sensors/lidar", scan),
        ("safety/mode", mode),
        ("wm/envelope", env),
    ):
        views.sample(key(topic), encode(m), 2)
    views.sample(key("plan/candidates"), b"garbage", 3)  # counted, never raised
    w.close()
    assert views.errors == 1
    summary = _summary(w.path)
    chans = {c.topic: c for c in summary.channels.values()}
    expect = {
        "/foxglove/track": "foxglove.SceneUpdate",
        "/foxglove/cars": "foxglove.SceneUpdate",
        "/foxglove/tf": "foxglove.FrameTransform",
        "/foxglove/ego_estimate": "foxglove.PoseInFrame",
        "/foxglove/candidates": "foxglove.SceneUpdate",
        "/foxglove/lidar": "foxglove.PointCloud",
    }
    counts = summary.statistics.channel_message_counts
    for topic, schema_name in expect.items():
        ch = chans[topic]
        sch = summary.schemas[ch.schema_id]
        assert (ch.message_encoding, sch.name, sch.encoding) == (
            "protobuf",
            schema_name,
            "protobuf",
        )
        assert counts[ch.id] >= 1
    for topic in ("/foxglove/safety_mode", "/foxglove/envelope"):
        ch = chans[topic]
        sch = summary.schemas[ch.schema_id]
        assert (ch.message_encoding, sch.encoding) == ("json", "jsonschema")
        msgs = [m for m in read_recording(w.path, topics=[topic])]
        assert len(msgs) == 1
        jsonschema.validate(json.loads(msgs[0].payload), json.loads(sch.data))


def test_score_colours_run_from_red_to_green_and_grey_out_the_rejected() -> None:
    c = score_colours(np.array([0.0, 1.0, 0.5, 9.0]), np.array([False, False, False, True]))
    assert c[0, 0] == 1.0 and c[0, 1] == 0.0  # worst admissible: red
    assert c[1, 0] == 0.0 and c[1, 1] == 1.0  # best: green
    assert c[3, 3] < 0.5 and c[3, 0] == c[3, 1] == c[3, 2]  # rejected: translucent grey


def test_the_track_is_asked_for_at_most_every_retry_until_one_is_drawn(tmp_path: Path) -> None:
    w = RecordingWriter(tmp_path)
    views = FoxgloveViews(w.context)
    asked: list[float] = []
    n = 50
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    track = schemas.TrackGeometry(
        name="circle", length=2 * np.pi * 50, s=th * 50, x=50 * np.cos(th), y=50 * np.sin(th),
        psi=th + np.pi / 2, kappa=np.full(n, 0.02), w_left=np.full(n, 5.0),
        w_right=np.full(n, 5.0),
    )  # fmt: skip
    answers = iter([None, track])

    def ask() -> Any:
        asked.append(now)
        return next(answers)

    drawn = []
    for now in (0.0, 1.0, 2.5, 3.0, 5.0, 9.0):
        drawn.append(views.ensure_track(ask, now, 1))
    w.close()
    assert asked == [0.0, 2.5]  # no answer at 0 s; asked again 2 s later, then never
    assert drawn == [False, False, True, False, False, False]
    assert views.track is track
