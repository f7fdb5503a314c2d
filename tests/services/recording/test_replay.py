"""``limitrace replay``: the recorded timing at any rate, --start and --topics, a cut file
replayed up to its end, and a dashboard fed by a replay at 2× shows what was recorded."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from schemas import Clock, EgoState, Mode, SafetyMode, decode, encode, key
from services.recording.files import RecordingError, RecordingWriter, RotationSettings
from services.recording.replay import SessionPublisher, replay
from tests.conftest import free_port

EGO_HZ, MODE_HZ, CLOCK_HZ = 50.0, 10.0, 20.0
SPAN_S = 6.0
MODE_CHANGE_S = 3.0
SKEW_S = 0.05  # [s] simulated: 25 ms of wall time at 2×


def _ego(t: float) -> EgoState:
    m = EgoState(
        x=100.0 + 40.0 * t, y=5.0 * math.sin(t), psi=0.1 * t, vx=40.0, vy=0.0, r=0.1,
        s=40.0 * t, l=0.2, cov=np.eye(6) * 1e-3,
    )  # fmt: skip
    m.header.stamp, m.header.source = t, "localizer@rec"
    return m


def _mode(t: float) -> SafetyMode:
    m = SafetyMode(mode=Mode(0 if t < MODE_CHANGE_S else 1), source="automatic")
    m.header.stamp, m.header.source = t, "safety_monitor@rec"
    return m


def _clock(t: float) -> Clock:
    c = Clock(rate=1.0, running=True)
    c.header.stamp, c.header.source = t, "sim_bridge@rec"
    return c


def _recording(folder: Path) -> Path:
    """A drive as a recorder writes it: arrival time = simulated time (+ a fixed epoch)."""
    w = RecordingWriter(folder)
    epoch = 1_700_000_000_000_000_000
    events = [(i / CLOCK_HZ, "sim/clock", _clock) for i in range(int(SPAN_S * CLOCK_HZ))]
    events += [(i / EGO_HZ, "state/ego", _ego) for i in range(int(SPAN_S * EGO_HZ))]
    events += [(i / MODE_HZ, "safety/mode", _mode) for i in range(int(SPAN_S * MODE_HZ))]
    for t, name, make in sorted(events, key=lambda e: (e[0], e[1] != "sim/clock")):
        w.raw(key(name), encode(make(t)), epoch + round(t * 1e9))
    w.close()
    return w.path


class FakeTime:
    def __init__(self) -> None:
        self.now = 0.0

    def sleep(self, s: float) -> None:
        self.now += s

    def clock(self) -> float:
        return self.now


@pytest.mark.parametrize("rate", [1.0, 2.0, 0.5])
def test_the_recorded_spacing_is_kept_at_any_rate(tmp_path: Path, rate: float) -> None:
    path = _recording(tmp_path)
    ft = FakeTime()
    sent: list[tuple[float, str, bytes]] = []
    reports: list[float] = []
    stats = replay(
        str(path),
        lambda k, p: sent.append((ft.now, k, p)),
        rate=rate,
        sleep=ft.sleep,
        clock=ft.clock,
        on_progress=lambda st: reports.append(st.span_s),
    )
    assert stats.published == len(sent) == int(SPAN_S * (CLOCK_HZ + EGO_HZ + MODE_HZ))
    # about once a second of wall time, each further into the recording
    assert len(reports) == pytest.approx(SPAN_S / rate, abs=1.5) and reports == sorted(reports)
    for wall, k, p in sent:
        cls = {key("sim/clock"): Clock, key("state/ego"): EgoState, key("safety/mode"): SafetyMode}
        stamp = decode(p, cls[k]).header.stamp
        assert wall == pytest.approx(stamp / rate, abs=1e-6)


def test_start_and_topics_select_what_is_replayed(tmp_path: Path) -> None:
    path = _recording(tmp_path)
    ft = FakeTime()
    sent: list[tuple[float, bytes]] = []
    replay(
        str(path),
        lambda k, p: sent.append((ft.now, p)),
        topics=["state/ego"],
        start_s=2.0,
        sleep=ft.sleep,
        clock=ft.clock,
    )
    stamps = [decode(p, EgoState).header.stamp for _, p in sent]
    assert stamps[0] == pytest.approx(2.0) and len(stamps) == int((SPAN_S - 2.0) * EGO_HZ)
    assert sent[0][0] == 0.0  # the replay starts at once, not after the skipped seconds


def test_a_cut_file_is_replayed_up_to_its_last_valid_record(tmp_path: Path) -> None:
    w = RecordingWriter(tmp_path / "r", settings=RotationSettings(chunk_kb=4))
    for i in range(500):
        w.raw(key("state/ego"), encode(_ego(i / EGO_HZ)), i * 20_000_000)
    w.close()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(w.path.read_bytes()[: w.path.stat().st_size // 2])
    ft = FakeTime()
    stats = replay(str(cut), lambda k, p: None, sleep=ft.sleep, clock=ft.clock)
    assert 0 < stats.published < 500 and "cut short" in stats.truncated
    foreign = tmp_path / "foreign.mcap"
    foreign.write_text("time,x,y\n0,1,2\n")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        replay(str(foreign), lambda k, p: None)
    with pytest.raises(ValueError, match="rate"):
        replay(str(cut), lambda k, p: None, rate=0.0)


@pytest.mark.fleet
def test_a_dashboard_fed_by_a_replay_at_2x_shows_the_recorded_state(
    router_endpoint: str, client_session: Any, tmp_path: Path
) -> None:
    """/api/state, polled while the replay runs: the ego pose is the recorded message of its
    stamp and that stamp within one ego period of the dashboard's bus time; the mode is the
    recorded mode of that time, within one mode period."""
    from services.nodes.dashboard import DashboardNode, DashboardSettings
    from services.runtime import ZenohBus, ZenohSettings

    path = _recording(tmp_path)
    settings = DashboardSettings(http_port=free_port(), viser_port=free_port())
    node = DashboardNode(settings, token="replay-token")
    zbus = ZenohBus(ZenohSettings(connect=(router_endpoint,)))
    stop = threading.Event()
    runner = threading.Thread(target=zbus.run, args=(node, stop), daemon=True)
    runner.start()
    url = f"http://127.0.0.1:{settings.http_port}/api/state"
    publish = SessionPublisher(client_session)

    snapshots: list[dict[str, Any]] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # the dashboard's HTTP server is up
            try:
                httpx.get(url, timeout=1.0)
                break
            except httpx.HTTPError:
                time.sleep(0.2)
        time.sleep(1.0)  # its subscriptions reach the router
        done = threading.Event()

        def run_replay() -> None:
            try:
                replay(str(path), publish, rate=2.0)
            finally:
                done.set()

        threading.Thread(target=run_replay, daemon=True).start()
        while not done.is_set():
            r = httpx.get(url, timeout=2.0)
            if r.status_code == 200:
                snapshots.append(r.json())
            time.sleep(0.05)
        time.sleep(0.3)
        snapshots.append(httpx.get(url, timeout=2.0).json())
    finally:
        stop.set()
        runner.join(timeout=10)
        zbus.close()
        publish.close()
    # samples of different keys reach the dashboard on different Zenoh threads: on a loaded
    # machine one may overtake another by a few ms of wall time (SKEW_S of simulated time)
    seen = [s for s in snapshots if s["ego"] is not None and s["mode"] is not None]
    assert len(seen) >= 10, f"only {len(seen)} of {len(snapshots)} snapshots had a state"
    for s in seen:
        e, want = s["ego"], _ego(s["ego"]["t"])
        assert (e["x"], e["y"], e["psi"]) == pytest.approx((want.x, want.y, want.psi), abs=1e-9)
        assert s["t"] - e["t"] <= 1.0 / EGO_HZ + SKEW_S
        t_mode = s["mode"]["t"]
        assert abs(s["t"] - t_mode) <= 1.0 / MODE_HZ + SKEW_S
        assert s["mode"]["mode"] == ("normal" if t_mode < MODE_CHANGE_S else "degradation")
    final = seen[-1]
    assert final["ego"]["t"] == pytest.approx(SPAN_S - 1.0 / EGO_HZ)
    assert final["mode"]["mode"] == "degradation"


def test_loop_starts_again_until_stopped(tmp_path: Path) -> None:
    path = _recording(tmp_path)
    ft = FakeTime()
    stop = threading.Event()
    stamps: list[float] = []
    per_pass = int(SPAN_S * EGO_HZ)

    def publish(k: str, p: bytes) -> None:
        stamps.append(decode(p, EgoState).header.stamp)
        if len(stamps) == 2 * per_pass + 5:
            stop.set()

    stats = replay(
        str(path), publish, topics=["state/ego"], loop=True, stop=stop,
        sleep=ft.sleep, clock=ft.clock,
    )  # fmt: skip
    assert stats.loops == 3 and len(stamps) == 2 * per_pass + 5
    assert stamps[per_pass] == stamps[0] == 0.0  # each pass from the start of the file
