"""The recording benchmark's fleet run of the npz protocol (benchmarks/recording.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


@pytest.mark.fleet
def test_the_fleet_drives_the_npz_protocol_into_a_recording(tmp_path: Path) -> None:
    """sim_bridge, recorder and one controller per scenario as processes over Zenoh: the
    recording holds each scenario as an episode of its seed, driven from its reset (the
    seed's start speed, no standing car) with the seed's racing line."""
    from benchmarks.recording import record_fleet_protocol
    from racing.sim import ScenarioSettings, generate_scenario
    from racing.track import DEFAULT_TRACK, load_track
    from services.recording.dataset import episodes_from_recordings

    files = record_fleet_protocol(tmp_path / "mcap", [5, 6], tmp_path / "logs")
    assert files and all(f.suffix == ".mcap" for f in files)
    episodes = episodes_from_recordings(files, min_s=0.5)
    assert [ep.meta["seed"] for ep in episodes] == [5, 6]
    track = load_track(DEFAULT_TRACK)
    for ep in episodes:
        v0 = generate_scenario(ep.meta["seed"], track, ScenarioSettings()).v0
        assert ep.ego[0, 4] == pytest.approx(v0, abs=0.5)  # the reset's car, not the last one
        assert np.all(ep.ego[:, 4] > 1.0)  # no car standing after an end
        assert np.count_nonzero(ep.ego[:, 12]) > 0.9 * len(ep.ego)  # commanded throughout
