"""D_real from MCAP: a recorder on the recording bus of ``limitrace record`` gives the very
arrays the npz episode holds, and bad input is refused clearly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from racing.world_model import load_episodes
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
