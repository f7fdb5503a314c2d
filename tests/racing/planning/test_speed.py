"""Speed replanning under E_t (S5.3, Algorithm alg:speed_planning) on real track geometry."""

from __future__ import annotations

import numpy as np
import pytest

from racing.planning.candidates import build_candidates, make_delta_planner
from racing.planning.decision import Decision, transition
from racing.planning.speed import replan_speed
from tests.racing.planning.test_planner import ENV, LINE, REF, TRACK, on_line


@pytest.mark.parametrize("scale", [1.0, 0.6])
def test_replanned_candidates_stay_inside_the_envelope_everywhere(scale: float) -> None:
    env = ENV.scaled(rho_a=scale)
    delta = make_delta_planner("geometric")
    for i in np.linspace(0, LINE.N, 16, endpoint=False).astype(int):
        # a speed admissible for the contracted envelope (the line itself runs at the limit
        # of its own 1 m discretisation; the candidates see a coarser, more conservative one)
        v0 = 0.95 * float(LINE.v[i]) * scale
        w = on_line(int(i), v=v0)
        ref = transition(w, Decision(v_d=90.0, l_d=0.0, on_line=True), TRACK, REF)
        c = build_candidates(ref, delta, TRACK, env, v0)
        assert c.speed.feasible[c.modes.hold_index]
        ok = c.speed.feasible
        # at every node of every feasible path (what the algorithm guarantees)
        assert float(np.max(c.speed.eta_env[ok])) <= 1.0 + 0.02
        # and at every resampled trajectory point
        P = c.points[ok]
        eta = env.eta(P[..., 5], P[..., 4] ** 2 * P[..., 6], P[..., 4])
        assert float(np.max(eta)) <= 1.0 + 0.02
        assert np.all(P[..., 4] >= 0.0)


def test_a_straight_accelerates_at_the_traction_limit_and_a_stop_brakes_at_the_limit() -> None:
    N = 40
    ds = np.full((2, N - 1), 5.0)
    kappa = np.zeros((2, N))
    v_cap = np.stack((np.full(N, 200.0), np.zeros(N)))
    plan = replan_speed(ds, kappa, v_cap, 30.0, ENV)
    # the traction limit of the segment's faster end (the power limit falls with speed)
    lo, hi = ENV.limits(plan.v[0, 1:]).a_x_acc, ENV.limits(plan.v[0, :-1]).a_x_acc
    assert np.all(plan.a_x[0] <= hi + 1e-9) and np.all(plan.a_x[0] >= 0.97 * lo)
    lim_b = ENV.limits(plan.v[1, 1:])
    moving = plan.v[1, :-1] > 0.0
    assert np.all(plan.a_x[1][moving] >= -lim_b.a_x_dec[moving] - 1e-6)
    assert plan.v[1, -1] == 0.0 and plan.feasible.all()


def test_a_corner_caps_the_speed_at_the_lateral_limit() -> None:
    N = 30
    kappa = np.full((1, N), 1.0 / 50.0)  # R = 50 m
    plan = replan_speed(np.full((1, N - 1), 3.0), kappa, np.full((1, N), 90.0), 20.0, ENV)
    v_end = plan.v[0, -1]
    a_y_max = float(ENV.limits(v_end).a_y)
    assert 0.98 * a_y_max <= v_end**2 / 50.0 <= a_y_max * (1.0 + 1e-3)  # approached from below
    assert np.all(plan.v[0] ** 2 / 50.0 <= ENV.limits(plan.v[0]).a_y * (1.0 + 1e-3))


def test_compiled_passes_equal_the_numpy_passes() -> None:
    """The compiled sweeps (``planning._jit``) give the numpy sweeps' plan to round-off, on
    the candidate paths around the lap, under E0 and a contracted E_t."""
    from dataclasses import replace

    from racing.planning.candidates import path_geometry
    from racing.planning.speed import SpeedSettings

    delta = make_delta_planner("geometric")
    for scale in (1.0, 0.6):
        env = ENV.scaled(rho_a=scale)
        for i in np.linspace(0, LINE.N, 12, endpoint=False).astype(int):
            v0 = float(LINE.v[i]) * (1.1 if i % 2 else 0.8)
            w = on_line(int(i), v=v0)
            ref = transition(w, Decision(v_d=90.0, l_d=0.0, on_line=True), TRACK, REF)
            c = build_candidates(ref, delta, TRACK, env, v0)
            _, _, ds, _, kappa = path_geometry(TRACK, c.s_nodes, c.l_nodes)
            v_cap = c.modes.speed_factor[:, None] * ref.v_at(c.s_nodes)[None, :]
            fast = replan_speed(ds, kappa, v_cap, v0, env)
            ref_plan = replan_speed(
                ds, kappa, v_cap, v0, env, replace(SpeedSettings(), compiled=False)
            )
            for name in ("v", "a_x", "t", "eta_env"):
                np.testing.assert_allclose(
                    getattr(fast, name), getattr(ref_plan, name), rtol=1e-12, atol=1e-9
                )
            assert np.array_equal(fast.feasible, ref_plan.feasible)
