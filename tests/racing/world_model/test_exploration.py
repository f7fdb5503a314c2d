"""S4.4's envelope exploration (racing/world_model/exploration.py): the reward and acceptance
rule against known answers, the policy's learning signal, the coverage measure and the
world-model probe on a real circuit."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from racing.vehicle import car_envelope
from racing.world_model.exploration import (
    STATE_DIM,
    Evaluation,
    ExplorationPolicy,
    ExplorationSettings,
    coverage,
    explore,
    safe_rl_reward,
    segment_features,
    segment_index,
)


@given(st.integers(2, 500), st.integers(2, 20))
@settings(max_examples=50, deadline=None)
def test_segments_cover_the_line_in_order_and_about_equally(n: int, k: int) -> None:
    if n < k:
        return
    seg = segment_index(n, k)
    assert seg[0] == 0 and seg[-1] == k - 1
    assert np.all(np.diff(seg) >= 0) and np.all(np.diff(seg) <= 1)
    counts = np.bincount(seg, minlength=k)
    assert counts.max() - counts.min() <= 1


def test_segment_features_of_a_straight_and_a_circle() -> None:
    kappa = np.concatenate([np.zeros(100), np.full(100, 1 / 50.0)])
    f = segment_features(kappa, 2)
    np.testing.assert_allclose(f[0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(f[1], [2.0, 2.0, 1.0])  # 100 / R, and all of it a corner


def test_the_reward_is_eq_supp_safe_rl_reward() -> None:
    s = ExplorationSettings(beta=5.0, lam=20.0)
    # −T/T_ref − β‖a‖² − λ max(η − 1, 0)²
    assert safe_rl_reward(9.0, 10.0, [0.0, 0.0, 0.0], 0.7, s) == pytest.approx(-0.9)
    r = safe_rl_reward(9.0, 10.0, [0.01, 0.02, 0.02], 1.1, s)
    assert r == pytest.approx(-0.9 - 5.0 * 0.0009 - 20.0 * 0.01)


def _lateral_limited(limit: float, K: int = 6):
    """A synthetic car: each segment's time falls with the mean factor, η with the lateral
    one, over 1 where ρ_y passes ``limit``."""

    def evaluate(rho: tuple[float, float, float]) -> Evaluation:
        r = np.asarray(rho)
        T = np.full(K, 10.0) / np.sqrt(r.mean())
        eta = np.full(K, r[2] / limit)
        eta[K // 2] *= 1.02  # one segment binds first
        return Evaluation(T=T, eta=eta)

    return evaluate


def test_no_accepted_step_breaks_the_criterion_and_the_factor_only_grows() -> None:
    st_ = ExplorationSettings(segments=6, passes=5)
    res = explore(
        (0.8, 0.8, 0.8), _lateral_limited(1.0), segment_features(np.zeros(60), 6),
        ExplorationPolicy(), st_, seed=3,
    )  # fmt: skip
    assert res.accepted > 0
    assert all(s.eta_max <= 1.0 for s in res.steps if s.accepted)
    assert any(not s.accepted for s in res.steps)  # it did reach the limit
    assert res.eta_max <= 1.0
    assert all(a >= b for a, b in zip(res.rho_e, (0.8, 0.8, 0.8), strict=True))
    # the accepted lateral factor stays within one step of the limit
    assert 1.0 / 1.02 - st_.d_rho_max <= res.rho_e[2] <= 1.0 / 1.02
    # the steps are the proposals a ∈ [0, Δρ_max]³
    a = np.array([s.a for s in res.steps])
    assert np.all(a >= 0) and np.all(a <= st_.d_rho_max)


def test_a_start_at_the_limit_accepts_nothing() -> None:
    res = explore(
        (1.0, 1.0, 1.0), _lateral_limited(0.5), segment_features(np.zeros(60), 6),
        ExplorationPolicy(), ExplorationSettings(segments=6, passes=2),
    )  # fmt: skip
    assert res.accepted == 0 and res.rho_e == (1.0, 1.0, 1.0)


def test_exploration_is_seeded() -> None:
    def run(seed: int) -> tuple[float, float, float]:
        return explore(
            (0.8, 0.8, 0.8), _lateral_limited(1.0), segment_features(np.zeros(60), 6),
            ExplorationPolicy(), ExplorationSettings(segments=6), seed=seed,
        ).rho_e  # fmt: skip

    assert run(1) == run(1)
    assert run(1) != run(2)


def test_reinforce_moves_the_policy_towards_rewarded_proposals() -> None:
    """A bandit whose reward grows with a: the mean proposal must rise."""
    st_ = ExplorationSettings(lr=0.2)
    pol = ExplorationPolicy()
    rng = np.random.default_rng(0)
    s = np.ones(STATE_DIM)
    before = pol.act(s, st_, None)[0].mean()
    for _ in range(40):
        states, zs, rewards = [], [], []
        for _ in range(8):
            a, z = pol.act(s, st_, rng)
            states.append(s)
            zs.append(z)
            rewards.append(float(a.sum()))
        # one-step episodes: reward-to-go is the step's own reward
        for si, zi, ri in zip(states, zs, rewards, strict=True):
            pol.update([si], [zi], [ri], st_)
    assert pol.act(s, st_, None)[0].mean() > before + 0.2 * st_.d_rho_max


def test_the_policy_saves_and_loads(tmp_path: Path) -> None:
    pol = ExplorationPolicy(
        np.arange(3 * STATE_DIM, dtype=float).reshape(3, STATE_DIM), np.ones(3), 0.5, 7
    )
    pol.save(tmp_path / "p.npz")
    back = ExplorationPolicy.load(tmp_path / "p.npz")
    np.testing.assert_array_equal(back.W, pol.W)
    np.testing.assert_array_equal(back.b, pol.b)
    assert (back.baseline, back.updates) == (0.5, 7)


def _ring(E, v: float, frac: float, n: int = 24) -> tuple[np.ndarray, ...]:
    """n samples at ``frac`` of E's radius in every sector's centre direction at speed v."""
    phi = -np.pi + (np.arange(n) + 0.5) * 2 * np.pi / n
    vv = np.full(n, v)
    rad = E.eta(np.cos(phi), np.sin(phi), vv) ** (-1.0 / E.limits(vv).c)
    return frac * rad * np.cos(phi), frac * rad * np.sin(phi), vv


def test_coverage_known_answers() -> None:
    E = car_envelope()
    speeds = (20.0, 30.0, 5.0)  # two bins

    def both_bins(frac: float) -> list[np.ndarray]:
        rings = zip(_ring(E, 22.5, frac), _ring(E, 27.5, frac), strict=True)
        return [np.concatenate(x) for x in rings]

    assert coverage(*both_bins(1.0), E, speeds=speeds) == pytest.approx(1.0, abs=1e-9)
    assert coverage(*both_bins(0.5), E, speeds=speeds) == pytest.approx(0.5, abs=1e-9)
    # one bin driven to the limit, the other never: half
    assert coverage(*_ring(E, 22.5, 1.0), E, speeds=speeds) == pytest.approx(0.5, abs=1e-9)
    # beyond the limit counts as the limit; outside the speed range counts nothing
    assert coverage(*both_bins(2.0), E, speeds=speeds) == pytest.approx(1.0)
    assert coverage(*_ring(E, 80.0, 1.0), E, speeds=speeds) == 0.0


def test_the_probe_times_the_lap_and_reports_finite_limit_use(tiny_bundle: Path) -> None:
    from racing.planning import racing_line
    from racing.planning.raceline import speed_profile
    from racing.track import load_track
    from racing.world_model import load_bundle
    from racing.world_model.exploration import SegmentProbe

    track = load_track("yas_north")
    E0 = car_envelope()
    line = racing_line(track, E0)
    geo = line.geometry()
    model = load_bundle(tiny_bundle).world_model(track)
    probe = SegmentProbe(model, geo, E0, ExplorationSettings(segments=8))
    slow, fast = probe((0.7, 0.7, 0.7)), probe((0.9, 0.9, 0.9))
    lap = speed_profile(geo, E0.scaled(rho_e=(0.85 * 0.7,) * 3)).lap_time
    assert slow.T.sum() == pytest.approx(lap, rel=1e-9)
    assert probe.profile((0.7, 0.7, 0.7)).lap_time == pytest.approx(lap, rel=1e-12)
    assert np.all(fast.T < slow.T)
    assert slow.eta.shape == (8,) and np.all(np.isfinite(slow.eta)) and np.all(slow.eta >= 0)
    assert probe((0.7, 0.7, 0.7)) is slow  # cached per factor
    with pytest.raises(ValueError, match="indicator"):
        SegmentProbe(model, geo, E0, ExplorationSettings(), indicator="speed")
    assert replace(ExplorationSettings(), passes=1).passes == 1
