"""The shipped-bundle format (racing/world_model/bundle.py): the rollout it builds on a track."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from racing.track import load_track
from racing.vehicle import car_envelope
from racing.world_model import load_bundle
from racing.world_model.rollout import RolloutSettings, WorldState
from tests.racing.world_model.test_rollout import _candidate


@pytest.mark.parametrize("name", ["yas_north", "monza"])
def test_the_bundle_builds_its_rollout_on_the_track_it_is_given(
    name: str, tiny_bundle: Path
) -> None:
    track = load_track(name)
    b = load_bundle(tiny_bundle)
    wm = b.world_model(track, RolloutSettings(J_max=2))
    assert wm.track is track and wm.settings.J_max == 2
    assert wm.interaction.track_length == pytest.approx(track.L)
    p = b.dynamics.params()
    assert (wm.l_f, wm.l_r) == (pytest.approx(p.l_f), pytest.approx(p.l_r))
    # a 1 s request rolls out
    h = wm.dynamics.h
    q = track.to_cartesian(100.0, 0.0)
    x = np.array([float(q.x), float(q.y), float(q.psi), 30.0, 0.0, 0.0])
    w = WorldState(np.tile(x, (h, 1)), np.zeros((h, 2)), (100.0, 0.0), np.zeros((0, 4)),
                   np.zeros(0, dtype=np.int64))  # fmt: skip
    f = wm.rollout(w, _candidate(100.0, np.full(10, 30.0), np.zeros(10))[None], car_envelope())
    assert f.ego.shape == (1, 11, 6) and np.all(np.isfinite(f.ego))
