"""OsqpMPC (racing/control/mpc_osqp/): the QP against a direct KKT solve, the constraints,
closed loops with the single-track model as the plant, the fixed sparsity pattern."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pytest
from scipy.optimize import root

from racing.control.base import ControlProblem, ControlSolution
from racing.control.mpc_osqp import MPCSettings, OsqpMPC
from racing.control.registry import make_controller
from racing.vehicle.envelope import Envelope, EnvelopeGrid
from racing.vehicle.single_track import SingleTrackParams, f_c, jacobians_batch, rollout, step

FloatArray = npt.NDArray[np.float64]

P = SingleTrackParams.from_vehicle()


def envelope(
    a_acc: float = 8.0, a_dec: float = 15.0, a_y: float = 15.0, c: float = 2.0
) -> Envelope:
    """A speed-independent E_t."""
    ones = np.ones(2)
    return Envelope(
        EnvelopeGrid(
            speeds=np.array([0.0, 100.0]),
            a_x_max_acc=a_acc * ones,
            a_x_max_dec=a_dec * ones,
            a_y_max=a_y * ones,
            c=c * ones,
        )
    )


def road_along(x_ref: FloatArray, d_max: float, d_min: float) -> FloatArray:
    """(H+1, 4) road rows with the reference heading's left normal."""
    psi = x_ref[:, 2]
    n = len(psi)
    return np.column_stack((-np.sin(psi), np.cos(psi), np.full(n, d_max), np.full(n, d_min)))


def straight_problem(
    x0: FloatArray,
    *,
    H: int = 25,
    dt: float = 0.05,
    v: float = 30.0,
    y_ref: float = 0.0,
    d_max: float = 5.0,
    d_min: float = -5.0,
    env: Envelope | None = None,
    u_prev: FloatArray | None = None,
    u_ref: FloatArray | None = None,
) -> ControlProblem:
    """Follow the line Y = y_ref along +X at speed v from the car's current X."""
    s = x0[0] + v * dt * np.arange(H + 1)
    x_ref = np.column_stack(
        (s, np.full(H + 1, y_ref), np.zeros(H + 1), np.full(H + 1, v), np.zeros((H + 1, 2)))
    )
    return ControlProblem(
        x0=x0,
        x_ref=x_ref,
        u_ref=np.zeros((H, 2)) if u_ref is None else u_ref,
        road=road_along(x_ref, d_max, d_min),
        envelope=env or envelope(),
        u_prev=np.zeros(2) if u_prev is None else u_prev,
        dt=dt,
    )


def steady_turn(v: float, R: float) -> tuple[float, float, float]:
    """(v_y, r, δ) of steady cornering at speed v on radius R (left, R > 0)."""
    r = v / R

    def res(z: FloatArray) -> FloatArray:
        xd = f_c(np.array([0.0, 0.0, 0.0, v, z[0], r]), np.array([0.0, z[1]]), P)
        return np.array([xd[4], xd[5]])

    sol = root(res, np.array([0.0, (P.l_f + P.l_r) / R]))
    assert sol.success
    return float(sol.x[0]), r, float(sol.x[1])


def arc_problem(
    x0: FloatArray,
    *,
    R: float,
    v: float,
    H: int = 25,
    dt: float = 0.05,
    env: Envelope | None = None,
    u_prev: FloatArray | None = None,
    d_max: float = 5.0,
    d_min: float = -5.0,
    a_ref: float = 0.0,
) -> ControlProblem:
    """Follow the left-hand circle of radius R around (0, R) (start at the origin along +X)
    at speed v (changing at a_ref), from the projection of the car onto the circle."""
    theta0 = math.atan2(x0[0], R - x0[1])
    vk = np.maximum(v + a_ref * dt * np.arange(H + 1), 1.0)
    s = np.concatenate(([0.0], np.cumsum(vk[:-1] * dt)))
    theta = theta0 + s / R
    vy, _, delta = steady_turn(v, R)
    x_ref = np.column_stack(
        (
            R * np.sin(theta),
            R - R * np.cos(theta),
            theta,
            vk,
            np.full(H + 1, vy),
            vk / R,
        )
    )
    u_ref = np.column_stack((np.full(H, a_ref), np.full(H, delta)))
    return ControlProblem(
        x0=x0,
        x_ref=x_ref,
        u_ref=u_ref,
        road=road_along(x_ref, d_max, d_min),
        envelope=env or envelope(),
        u_prev=np.zeros(2) if u_prev is None else u_prev,
        dt=dt,
    )


def closed_loop(
    mpc: OsqpMPC,
    make: Callable[[FloatArray, FloatArray], ControlProblem],
    x0: FloatArray,
    *,
    steps: int,
    dt: float = 0.05,
    plant_dt: float = 0.005,
) -> tuple[FloatArray, list[ControlSolution]]:
    """Run the MPC against the single-track model (fine Euler steps); states (steps+1, 6)."""
    x, u_prev = x0.copy(), np.zeros(2)
    xs, sols = [x.copy()], []
    for _ in range(steps):
        sol = mpc.solve(make(x, u_prev))
        sols.append(sol)
        u_prev = sol.u[0]
        for _ in range(round(dt / plant_dt)):
            x = step(x, u_prev, P, plant_dt)
        xs.append(x.copy())
    return np.array(xs), sols


def eta_predicted(sol: ControlSolution, env: Envelope) -> FloatArray:
    """η_env of (a_x,k−1, v_x,k r_k) at v_x,k along the prediction, k = 1..H."""
    vx, r = sol.x[1:, 3], sol.x[1:, 5]
    return env.eta(sol.u[:, 0], vx * r, vx)


# ---- the QP is the LQ problem -------------------------------------------------------------------
def test_unconstrained_solution_equals_the_kkt_solution() -> None:
    """Without active constraints the first QP is the equality-constrained LQ problem
    around the rollout x̄ of u_ref from x_0: solve its KKT system directly and compare."""
    H, dt, sub = 8, 0.05, 2
    st = MPCSettings(
        q_vy=0.5,
        q_r=2.0,
        terminal_scale=3.0,
        a_min=-50.0,
        a_max=50.0,
        delta_max=1.0,
        delta_rate_max=50.0,
        substeps=sub,
        eps_abs=1e-10,
        eps_rel=1e-10,
        max_iter=500_000,
        polishing=True,  # the exact KKT solution of the active set (here: none)
    )
    u_ref = np.column_stack((np.full(H, 0.5), np.linspace(0.01, 0.03, H)))
    x_ref = rollout(np.array([10.0, -3.0, 0.3, 25.0, 0.0, 0.0]), u_ref, P, dt, substeps=sub)
    x_ref[:, 5] += 0.01
    x0 = x_ref[0] + np.array([0.1, 0.3, 0.02, 0.4, 0.05, -0.02])
    u_prev = np.array([0.2, 0.005])
    problem = ControlProblem(
        x0=x0,
        x_ref=x_ref,
        u_ref=u_ref,
        road=road_along(x_ref, 50.0, -50.0),
        envelope=envelope(100.0, 100.0, 100.0),
        u_prev=u_prev,
        dt=dt,
    )
    sol = OsqpMPC(P, settings=st).solve(problem)
    assert sol.converged, sol.status

    # w = [δx_1 … δx_H, δu_0 … δu_{H−1}] around (x̄, u_ref); J = ½ wᵀ G w + cᵀ w + const
    x_bar = rollout(x0, u_ref, P, dt, substeps=sub)
    A, B = jacobians_batch(x_bar[:-1], u_ref, P, dt, substeps=sub)
    nx, nu = 6 * H, 2 * H
    G = np.zeros((nx + nu, nx + nu))
    c = np.zeros(nx + nu)
    for k in range(1, H + 1):
        psi = x_ref[k, 2]
        n = np.array([-math.sin(psi), math.cos(psi)])
        t = np.array([n[1], -n[0]])
        Q = np.diag([0.0, 0.0, st.q_psi, st.q_v, st.q_vy, st.q_r])
        Q[:2, :2] = st.q_lat * np.outer(n, n) + st.q_lon * np.outer(t, t)
        w = st.terminal_scale if k == H else 1.0
        i = 6 * (k - 1)
        G[i : i + 6, i : i + 6] += 2.0 * w * Q
        c[i : i + 6] += 2.0 * w * Q @ (x_bar[k] - x_ref[k])
    R = np.diag([st.r_a_x, st.r_delta])
    Pd = np.diag([st.p_a_x, st.p_delta])
    for k in range(H):
        i = nx + 2 * k
        G[i : i + 2, i : i + 2] += 2.0 * R  # ū = u_ref: no linear term
        # Δu_k = (u_ref,k + δu_k) − (u_ref,k−1 + δu_k−1), u_−1 = u_prev
        before = u_prev if k == 0 else u_ref[k - 1]
        du_bar = u_ref[k] - before
        G[i : i + 2, i : i + 2] += 2.0 * Pd
        c[i : i + 2] += 2.0 * Pd @ du_bar
        if k > 0:
            G[i - 2 : i, i - 2 : i] += 2.0 * Pd
            G[i : i + 2, i - 2 : i] -= 2.0 * Pd
            G[i - 2 : i, i : i + 2] -= 2.0 * Pd
            c[i - 2 : i] -= 2.0 * Pd @ du_bar
    # δx_{k+1} − A_k δx_k − B_k δu_k = 0 (x̄ is the model's own rollout), δx_0 = 0
    E = np.zeros((nx, nx + nu))
    for k in range(H):
        r = 6 * k
        E[r : r + 6, r : r + 6] = np.eye(6)
        E[r : r + 6, nx + 2 * k : nx + 2 * k + 2] = -B[k]
        if k > 0:
            E[r : r + 6, r - 6 : r] = -A[k]
    K = np.block([[G, E.T], [E, np.zeros((nx, nx))]])
    w_opt = np.linalg.solve(K, np.concatenate((-c, np.zeros(nx))))[: nx + nu]
    u_lq = u_ref + w_opt[nx:].reshape(H, 2)
    np.testing.assert_allclose(sol.u, u_lq, atol=1e-6, rtol=0)


# ---- constraints --------------------------------------------------------------------------------
def test_inputs_and_steering_rate_stay_in_their_limits() -> None:
    """The reference asks for far too much steering and acceleration."""
    st = MPCSettings()
    dt = 0.05
    u_prev = np.array([0.0, 0.3])
    x0 = np.array([0.0, 0.0, 0.0, 30.0, 0.0, 0.0])
    H = 25
    problem = straight_problem(
        x0,
        y_ref=15.0,
        d_max=100.0,
        d_min=-100.0,
        env=envelope(100.0, 100.0, 100.0),
        u_prev=u_prev,
        u_ref=np.column_stack((np.full(H, 20.0), np.full(H, 0.6))),
    )
    sol = OsqpMPC(P, settings=st).solve(problem)
    u = sol.u
    assert np.all(u[:, 0] <= st.a_max) and np.all(u[:, 0] >= st.a_min)
    assert np.all(np.abs(u[:, 1]) <= st.delta_max)
    rate = np.abs(np.diff(np.concatenate(([u_prev[1]], u[:, 1])))) / dt
    assert np.all(rate <= st.delta_rate_max * (1 + 1e-9))
    assert np.isclose(u[:, 0].max(), st.a_max)  # the limits are reached, not avoided
    assert np.isclose(u[:, 1].max(), st.delta_max)
    assert np.isclose(u[0, 1], u_prev[1] + st.delta_rate_max * dt, atol=2e-3)  # OSQP's eps


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_road_bounds_hold_when_the_reference_leaves_the_road(side: float) -> None:
    """Reference 3 m beside the car, road edge 2 m beside it: the prediction stops at the
    edge, the hard part of the problem needs no slack."""
    x0 = np.array([0.0, 0.0, 0.0, 30.0, 0.0, 0.0])
    y_ref = 3.0 * side
    # road |Y| <= 2 in the reference's lateral coordinate d = Y − y_ref
    d_max, d_min = 2.0 - y_ref, -2.0 - y_ref
    mpc = OsqpMPC(P)
    xs, sols = closed_loop(
        mpc,
        lambda x, u: straight_problem(x, y_ref=y_ref, d_max=d_max, d_min=d_min, u_prev=u),
        x0,
        steps=40,
    )
    for sol in sols:
        assert np.all(sol.x[1:, 1] * side <= 2.0 + 0.03)
        assert "relaxed" not in sol.status
    assert np.all(xs[:, 1] * side <= 2.0 + 0.03)
    assert xs[-1, 1] * side > 1.9  # it does go as far as it may


def test_envelope_holds_when_the_reference_corners_too_fast() -> None:
    """A 60 m circle at 30 m/s asks for 15 m/s² of lateral acceleration; E_t allows 10.
    The first (cold) prediction carries the linearisation error of a_y ≈ v_x r around the
    reference's rollout; from the second cycle on the nominal is the shifted solution."""
    env = envelope(8.0, 15.0, 10.0)
    x0 = np.array([0.0, 0.0, 0.0, 30.0, 0.0, 0.0])
    xs, sols = closed_loop(
        OsqpMPC(P),
        lambda x, u: arc_problem(x, R=60.0, v=30.0, env=env, u_prev=u, d_max=30, d_min=-30),
        x0,
        steps=30,
    )
    etas = np.array([eta_predicted(s, env).max() for s in sols])
    assert np.all(etas[1:] <= 1.0 + 0.03)
    assert etas.min() >= 0.9  # it does use the envelope
    a_x = np.array([s.u[0, 0] for s in sols])
    assert np.all(env.eta(a_x, xs[1:, 3] * xs[1:, 5], xs[1:, 3]) <= 1.0 + 0.03)


def test_re_linearising_removes_the_cold_start_error() -> None:
    env = envelope(8.0, 15.0, 10.0)
    x0 = np.array([0.0, 0.0, 0.0, 30.0, 0.0, 0.0])
    problem = arc_problem(x0, R=60.0, v=30.0, env=env, d_max=30.0, d_min=-30.0)
    one = OsqpMPC(P).solve(problem)
    three = OsqpMPC(P, settings=MPCSettings(sqp_iterations=3)).solve(problem)
    assert eta_predicted(three, env).max() <= 1.0 + 0.01 < eta_predicted(one, env).max()


def test_envelope_holds_when_braking_and_cornering_together() -> None:
    """Braking at 12 m/s² (of 15) and turning at 10 m/s² (of 10): η_ref ≈ 1.6."""
    env = envelope(8.0, 15.0, 10.0)
    x0 = np.array([0.0, 0.0, 0.0, 30.0, 0.0, 0.0])
    mpc = OsqpMPC(P)
    xs, sols = closed_loop(
        mpc,
        lambda x, u: arc_problem(
            x, R=90.0, v=float(x[3]), env=env, u_prev=u, a_ref=-12.0, d_max=30, d_min=-30
        ),
        x0,
        steps=20,
    )
    for sol in sols:
        assert eta_predicted(sol, env).max() <= 1.0 + 0.03
    a_y = xs[1:, 3] * xs[1:, 5]
    a_x = np.array([s.u[0, 0] for s in sols])
    assert np.all(env.eta(a_x, a_y, xs[1:, 3]) <= 1.0 + 0.05)  # and the plant's too
    assert a_x.min() < -5.0  # it still brakes


def test_speed_limit_is_kept() -> None:
    x0 = np.array([0.0, 0.0, 0.0, 28.0, 0.0, 0.0])
    base = straight_problem(x0, v=40.0)
    problem = dataclasses.replace(base, v_max=30.0)
    sol = OsqpMPC(P).solve(problem)
    assert np.all(sol.x[:, 3] <= 30.0 + 0.02)
    assert sol.x[-1, 3] > 29.5


# ---- closed loops -------------------------------------------------------------------------------
def test_straight_with_a_lateral_offset_converges() -> None:
    x0 = np.array([0.0, 1.0, 0.0, 30.0, 0.0, 0.0])
    xs, sols = closed_loop(OsqpMPC(P), lambda x, u: straight_problem(x, u_prev=u), x0, steps=80)
    assert np.all(np.abs(xs[40:, 1]) < 0.05)
    assert np.all(np.abs(xs[40:, 2]) < 0.01)
    assert np.abs(xs[:, 1]).max() <= 1.0 + 1e-9
    assert xs[:, 1].min() > -0.3  # little overshoot
    assert np.all(np.abs(xs[:, 3] - 30.0) < 0.5)
    assert all(s.converged for s in sols)


def test_constant_radius_arc_is_tracked() -> None:
    R, v = 150.0, 25.0
    x0 = np.array([0.0, 0.0, 0.0, v, 0.0, 0.0])
    xs, sols = closed_loop(
        OsqpMPC(P), lambda x, u: arc_problem(x, R=R, v=v, u_prev=u), x0, steps=120
    )
    radius = np.hypot(xs[:, 0], xs[:, 1] - R)
    assert np.all(np.abs(radius - R) < 0.3)
    assert np.all(np.abs(radius[40:] - R) < 0.05)
    assert np.all(np.abs(xs[40:, 3] - v) < 0.1)
    assert all(s.converged for s in sols)


# ---- solver mechanics ---------------------------------------------------------------------------
def test_sparsity_pattern_is_built_once() -> None:
    mpc = OsqpMPC(P)
    x0 = np.array([0.0, 0.5, 0.0, 30.0, 0.0, 0.0])
    closed_loop(mpc, lambda x, u: arc_problem(x, R=200.0, v=30.0, u_prev=u), x0, steps=150)
    assert mpc.setup_count == 1
    mpc.reset()  # forgets the warm start, keeps the workspace
    mpc.solve(arc_problem(x0, R=200.0, v=30.0))
    assert mpc.setup_count == 1
    mpc.solve(arc_problem(x0, R=200.0, v=30.0, H=20))  # another horizon: another pattern
    assert mpc.setup_count == 2


def test_solutions_are_reproducible() -> None:
    x0 = np.array([0.0, 1.0, 0.0, 30.0, 0.0, 0.0])
    runs = [
        closed_loop(OsqpMPC(P), lambda x, u: straight_problem(x, u_prev=u), x0, steps=20)[0]
        for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0], runs[1])


def test_solution_shapes_and_wrapped_heading() -> None:
    x0 = np.array([0.0, 0.0, math.pi - 0.01, 30.0, 0.0, 0.0])
    H = 20
    x_ref = np.column_stack(
        (
            -30.0 * 0.05 * np.arange(H + 1),
            np.zeros(H + 1),
            np.full(H + 1, -math.pi + 0.02),  # the same direction on the other branch
            np.full(H + 1, 30.0),
            np.zeros((H + 1, 2)),
        )
    )
    problem = ControlProblem(
        x0=x0,
        x_ref=x_ref,
        u_ref=np.zeros((H, 2)),
        road=road_along(x_ref, 5.0, -5.0),
        envelope=envelope(),
        u_prev=np.zeros(2),
        dt=0.05,
    )
    sol = OsqpMPC(P).solve(problem)
    assert sol.u.shape == (H, 2) and sol.x.shape == (H + 1, 6)
    assert np.all(sol.x[:, 2] > -math.pi) and np.all(sol.x[:, 2] <= math.pi)
    assert sol.u[0, 1] > 0.0  # turns left by 0.03 rad, not right by 2π − 0.03
    assert sol.iterations > 0 and sol.solve_ms > 0.0 and math.isfinite(sol.cost)


def test_registry_and_settings_validation() -> None:
    ctrl = make_controller("osqp_mpc", P)
    assert isinstance(ctrl, OsqpMPC) and ctrl.name == "osqp_mpc"
    for bad in ({"env_sides": 3}, {"q_lat": -1.0}, {"a_min": 1.0}, {"sqp_iterations": 0}):
        with pytest.raises(ValueError):
            MPCSettings(**bad)
