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


def test_the_bundle_carries_its_exploration_factor(tiny_bundle: Path, tmp_path: Path) -> None:
    """ρ_e is saved and loaded with E0; the planner's and controller's envelope
    (agent_envelope) is ρ_e ⊙ E0 and follows a rewritten file."""
    import os
    from dataclasses import replace

    from racing.world_model import agent_envelope, load_envelope, save_bundle

    b = load_bundle(tiny_bundle)
    assert b.rho_e == (1.0, 1.0, 1.0)
    save_bundle(replace(b, rho_e=(0.7, 0.8, 0.9)), tmp_path)
    assert load_bundle(tmp_path).rho_e == (0.7, 0.8, 0.9)
    env = agent_envelope(tmp_path)
    assert env.rho_e == (0.7, 0.8, 0.9)
    v = np.array([20.0, 50.0])
    lim, lim0 = env.limits(v), car_envelope().limits(v)
    np.testing.assert_allclose(lim.a_x_dec, 0.7 * lim0.a_x_dec)
    np.testing.assert_allclose(lim.a_x_acc, 0.8 * lim0.a_x_acc)
    np.testing.assert_allclose(lim.a_y, 0.9 * lim0.a_y)
    save_bundle(replace(b, rho_e=(1.1, 1.1, 1.1)), tmp_path)
    st = os.stat(tmp_path / "envelope.npz")
    os.utime(tmp_path / "envelope.npz", ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert agent_envelope(tmp_path).rho_e == (1.1, 1.1, 1.1)
    assert load_envelope(tmp_path).rho_e == (1.1, 1.1, 1.1)


def test_an_envelope_file_without_a_factor_reads_as_ones(tmp_path: Path) -> None:
    E0 = car_envelope().E0
    keys = ("speeds", "a_x_max_acc", "a_x_max_dec", "a_y_max", "c")
    np.savez(tmp_path / "envelope.npz", mu_ref=1.0, **{k: getattr(E0, k) for k in keys})
    from racing.world_model import load_envelope

    assert load_envelope(tmp_path).rho_e == (1.0, 1.0, 1.0)
    np.savez(tmp_path / "envelope.npz", mu_ref=1.0, rho_e=np.array([1.0, -1.0, 1.0]),
             **{k: getattr(E0, k) for k in keys})  # fmt: skip
    with pytest.raises(ValueError, match="rho_e"):
        load_envelope(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"envelope\.npz"):
        load_envelope(tmp_path / "nowhere")
