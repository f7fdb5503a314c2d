"""D_real from MCAP: a recorder on the recording bus of ``limitrace record`` gives the very
arrays the npz episode holds, and bad input is refused clearly."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from racing.world_model import load_episodes
from schemas import (
    ControlCommand,
    Episode,
    EpisodeStatus,
    GroundTruth,
    VehicleTruth,
    encode,
    key,
)
from services.cli import build_parser
from services.nodes.recorder import RecorderNode, RecorderSettings
from services.recording.dataset import episodes_from_recordings, recordings_hash
from services.recording.files import RecordingWriter
from services.runtime.settings import settings_from_args
from services.train.record import RecordSettings, record_episode
from services.train.world_model import TrainWorldModelSettings, training_episodes


def test_a_recording_of_an_episode_gives_the_npz_episode_arrays(tmp_path: Path) -> None:
    rec = RecorderNode(RecorderSettings(out=str(tmp_path / "mcap"), views=False))
    st = RecordSettings(duration_s=6.0)
    record_episode(3, st, tmp_path, extra=(rec,))
    rec.on_stop()  # LocalBus stops nodes only on remove: close the file
    (npz,) = load_episodes(tmp_path / "episode_00003.npz")
    (ep,) = episodes_from_recordings([tmp_path / "mcap"])
    assert ep.meta["seed"] == 3 and ep.meta["track"] == st.track
    assert ep.ego_hz == pytest.approx(st.ego_hz)
    for name in ("ego", "world", "action"):
        assert np.array_equal(getattr(ep, name), getattr(npz, name)), name
    h = recordings_hash([tmp_path / "mcap"])
    assert len(h) == 64 and h == recordings_hash(sorted((tmp_path / "mcap").glob("*.mcap")))
    # `limitrace train world-model --from DIR` takes these episodes and cites the files
    args = build_parser().parse_args(["train", "world-model", "--from", str(tmp_path / "mcap")])
    run = settings_from_args(TrainWorldModelSettings, args)
    eps, data = training_episodes(run)
    assert [e.meta["source"] for e in eps] == [ep.meta["source"]]
    assert data == {"recordings": [str(tmp_path / "mcap")], "data_hash": h, "episodes": 1}


def test_a_recording_without_episodes_is_refused(tmp_path: Path) -> None:
    w = RecordingWriter(tmp_path)
    w.raw("limitrace/ego/sensors/imu", b"\x80", 1)
    w.close()
    with pytest.raises(FileNotFoundError, match="no episode"):
        episodes_from_recordings([tmp_path])


def _put(w: RecordingWriter, name: str, msg: Any, stamp: float) -> None:
    msg.header.stamp = stamp
    w.raw(key(name), encode(msg), round(stamp * 1e9))


def _truth(vx: float) -> GroundTruth:
    return GroundTruth(ego=VehicleTruth(id=0, x=vx, y=0.0, psi=0.0, vx=vx, vy=0.0, r=0.0))


def _episode(episode_id: int, status: EpisodeStatus, t: float) -> Episode:
    return Episode(episode_id=episode_id, seed=episode_id, track="yas_north", status=status, t=t)


def test_a_fleet_recording_keeps_each_episode_from_its_reset_to_its_end(tmp_path: Path) -> None:
    """What a fleet that waits between scenarios writes: the car waiting before the first
    reset, the car standing after an end with the same stamp as the next reset, the new
    episode's truth arriving before its sim/episode, and a command computed for the old car
    after the reset. Each episode holds its own driving only, with the commands the
    sim_bridge applied."""
    dt = 0.02
    w = RecordingWriter(tmp_path)
    for k in range(10):  # waiting: no episode yet
        _put(w, "sim/ground_truth", _truth(0.0), k * dt)
    t1 = 10 * dt  # episode 1: 5 s of driving at 30 m/s, then the car stands
    _put(w, "sim/episode", _episode(1, EpisodeStatus.running, 0.0), t1)
    for k in range(1, 251):
        _put(w, "sim/ground_truth", _truth(30.0), t1 + k * dt)
        _put(w, "control/command", ControlCommand(a_x=1.0, delta=0.01, state_stamp=t1 + k * dt),
             t1 + k * dt)  # fmt: skip
    end = t1 + 250 * dt
    _put(w, "sim/episode", _episode(1, EpisodeStatus.collision, 250 * dt), end)
    for k in range(1, 31):  # standing after the end
        _put(w, "sim/ground_truth", _truth(0.0), end + k * dt)
    t2 = end + 30 * dt  # episode 2 starts at the stamp of the last standing sample
    _put(w, "sim/ground_truth", _truth(40.0), t2 + dt)  # before its sim/episode
    _put(w, "sim/episode", _episode(2, EpisodeStatus.running, 0.0), t2)
    _put(w, "control/command", ControlCommand(a_x=-9.0, delta=0.3, state_stamp=end), t2 + dt)
    for k in range(2, 251):
        _put(w, "sim/ground_truth", _truth(40.0), t2 + k * dt)
        _put(w, "control/command", ControlCommand(a_x=2.0, delta=0.0, state_stamp=t2 + k * dt),
             t2 + k * dt)  # fmt: skip
    w.close()
    one, two = episodes_from_recordings([tmp_path])
    assert [one.meta["seed"], two.meta["seed"]] == [1, 2]
    assert np.all(one.ego[:, 4] == 30.0) and len(one.ego) == 250
    assert np.all(two.ego[:, 4] == 40.0) and len(two.ego) == 250
    assert one.ego[0, 0] == pytest.approx(t1 + dt) and one.ego[-1, 0] == pytest.approx(end)
    # the old car's command is not the new one's: none yet at its first sample, then its own
    assert np.all(one.ego[:, 12] == 1.0)
    assert tuple(two.ego[0, 12:]) == (0.0, 0.0)
    assert not np.any(two.ego[:, 12] == -9.0)
    assert np.all(two.ego[1:, 12] == 2.0)
