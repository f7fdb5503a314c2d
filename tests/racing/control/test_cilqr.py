"""CiLQR (S6.3–S6.6): LQR equivalence, barrier derivatives, closed-loop tracking, envelope."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg

from racing.control.base import ControlProblem, TrackingController
from racing.control.cilqr import (
    BARRIER_NAMES,
    CiLQR,
    CiLQRSettings,
    LinearModel,
    SingleTrackModel,
    exp_barrier,
)
from racing.vehicle.envelope import Envelope, EnvelopeGrid
from racing.vehicle.single_track import SingleTrackParams, f_c, rollout, step

P = SingleTrackParams.from_vehicle()


# ---- helpers ----------------------------------------------------------------------------------
def flat_envelope(acc: float = 10.0, dec: float = 25.0, lat: float = 25.0) -> Envelope:
    """An envelope with speed-independent limits and c = 2 (the quadratic form)."""
    s = np.array([0.0, 100.0])
    return Envelope(
        EnvelopeGrid(
            speeds=s,
            a_x_max_acc=np.full(2, acc),
            a_x_max_dec=np.full(2, dec),
            a_y_max=np.full(2, lat),
            c=np.full(2, 2.0),
        )
    )


def steady_cornering(v: float, R: float | None) -> tuple[float, float, float]:
    """(v_y, δ, a_x) that hold v_x = v, r = v/R on the single-track model (Newton on f_c)."""
    r = 0.0 if R is None else v / R
    z = np.zeros(3)
    for _ in range(30):

        def res(z: np.ndarray) -> np.ndarray:
            return f_c(np.array([0.0, 0.0, 0.0, v, z[0], r]), np.array([z[2], z[1]]), P)[3:6]

        J = np.column_stack([(res(z + e) - res(z - e)) / 2e-7 for e in np.eye(3) * 1e-7])
        z = z - np.linalg.solve(J, res(z))
    return float(z[0]), float(z[1]), float(z[2])


def reference_problem(
    x: np.ndarray,
    *,
    v: float,
    R: float | None,
    H: int,
    dt: float,
    envelope: Envelope,
    u_prev: np.ndarray,
    half_width: float = 5.0,
) -> ControlProblem:
    """Reference from the car's progress: a straight along +x (R None) or a left circle of
    radius R centred at (0, R), driven at v with the steady-state v_y, r and inputs."""
    vy, delta, a_x = steady_cornering(v, R)
    k = np.arange(H + 1)
    if R is None:
        s = x[0] + v * dt * k
        z = np.zeros_like(s)
        x_ref = np.column_stack([s, z, z, z + v, z + vy, z])
        n = np.tile([0.0, 1.0], (H + 1, 1))
    else:
        th = math.atan2(x[0], R - x[1]) + v * dt * k / R
        one = np.ones_like(th)
        x_ref = np.column_stack(
            [R * np.sin(th), R - R * np.cos(th), th, v * one, vy * one, v / R * one]
        )
        n = np.column_stack([-np.sin(th), np.cos(th)])
    road = np.column_stack([n, np.full(H + 1, half_width), np.full(H + 1, -half_width)])
    return ControlProblem(
        x0=np.asarray(x, dtype=float),
        x_ref=x_ref,
        u_ref=np.tile([a_x, delta], (H, 1)),
        road=road,
        envelope=envelope,
        u_prev=np.asarray(u_prev, dtype=float),
        dt=dt,
    )


def lateral_error(x: np.ndarray, R: float | None) -> float:
    return float(x[1]) if R is None else R - math.hypot(x[0], x[1] - R)


def closed_loop(
    ctl: CiLQR,
    x: np.ndarray,
    *,
    v: float,
    R: float | None,
    seconds: float,
    dt: float,
    H: int,
    envelope: Envelope,
    half_width: float = 5.0,
) -> dict[str, list]:
    """Run the controller against the single-track model (fine Euler, 20 substeps per dt)."""
    u_prev = np.zeros(2)
    log: dict[str, list] = {"x": [], "u": [], "sol": []}
    for _ in range(round(seconds / dt)):
        prob = reference_problem(
            x, v=v, R=R, H=H, dt=dt, envelope=envelope, u_prev=u_prev, half_width=half_width
        )
        sol = ctl.solve(prob)
        u_prev = sol.u[0]
        log["x"].append(x)
        log["u"].append(u_prev)
        log["sol"].append(sol)
        x = step(x, u_prev, P, dt, substeps=20)
    log["x"].append(x)
    return log


def _problem_for_lqr(H: int, x0: np.ndarray, u_prev: np.ndarray) -> ControlProblem:
    road = np.tile([0.0, 1.0, 5.0, -5.0], (H + 1, 1))
    return ControlProblem(
        x0=x0,
        x_ref=np.zeros((H + 1, 6)),
        u_ref=np.zeros((H, 2)),
        road=road,
        envelope=flat_envelope(),
        u_prev=u_prev,
        dt=0.1,
    )


def _lqr_system(seed: int, stable: bool = False) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    A = np.eye(6) + 0.1 * rng.normal(size=(6, 6))
    if stable:
        A = 0.9 * A / max(1.0, float(np.max(np.abs(np.linalg.eigvals(A)))))
    B = 0.3 * rng.normal(size=(6, 2))
    return A, B


LQR_SETTINGS = CiLQRSettings(
    tracking="xy",
    Q=(1.0, 2.0, 0.5, 1.5, 0.7, 1.2),
    R=(0.8, 1.3),
    P=(0.0, 0.0),
    Q_terminal_scale=3.0,
    barriers=False,
    lambda_init=1e-12,
    lambda_min=0.0,
    tolerance=1e-12,
    max_iterations=5,
)


def _assert_inside_box(U: np.ndarray, st: CiLQRSettings) -> None:
    """The LQR comparison only holds if the hard clamp did nothing."""
    assert np.all(U[:, 0] < st.a_max) and np.all(U[:, 0] > st.a_min)
    assert np.all(np.abs(U[:, 1]) < st.delta_max)


# ---- settings ---------------------------------------------------------------------------------
def test_settings_validate() -> None:
    CiLQRSettings()
    for bad in (
        {"tracking": "frenet"},
        {"Q": (1.0, 1.0)},
        {"R": (-1.0, 1.0)},
        {"barrier_road": (1.0, -2.0)},
        {"a_min": 1.0},
        {"lambda_decay": 2.0},
        {"lambda_init": 1e9},
        {"gamma": 1.5},
        {"max_iterations": 0},
        {"envelope_hessian": "newton"},
        {"envelope_exponent": 0.5},
    ):
        with pytest.raises(ValueError):
            CiLQRSettings(**bad)  # type: ignore[arg-type]


def test_is_a_tracking_controller() -> None:
    ctl: TrackingController = CiLQR()
    assert ctl.name == "cilqr"


# ---- iLQR = LQR on a linear-quadratic problem -------------------------------------------------
def test_unconstrained_ilqr_equals_finite_horizon_lqr() -> None:
    H = 25
    A, B = _lqr_system(seed=0)
    st = LQR_SETTINGS
    x0 = 0.3 * np.array([0.4, -0.3, 0.2, 0.5, -0.1, 0.3])
    ctl = CiLQR(st, model=LinearModel(A, B))
    sol = ctl.solve(_problem_for_lqr(H, x0, np.zeros(2)))
    # Riccati recursion for Σ_{k=1}^{H-1} x'Qx + x_H' Q_f x_H + Σ_{k=0}^{H-1} u'Ru
    Q, R = np.diag(st.Q), np.diag(st.R)
    S = st.Q_terminal_scale * Q
    K = np.zeros((H, 2, 6))
    for k in range(H - 1, -1, -1):
        K[k] = -np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
        S = Q + A.T @ S @ (A + B @ K[k])
    x, U = x0, np.zeros((H, 2))
    for k in range(H):
        U[k] = K[k] @ x
        x = A @ x + B @ U[k]
    _assert_inside_box(U, st)
    assert sol.converged and sol.iterations <= 3
    np.testing.assert_allclose(sol.u, U, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(sol.x[-1], x, rtol=1e-8, atol=1e-10)
    assert ctl.K is not None
    np.testing.assert_allclose(ctl.K[:, :, 0:6], K, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(ctl.K[:, :, 6:8], 0.0, atol=1e-12)  # no Δu cost, no u_{k-1}


def test_delta_u_cost_equals_lqr_of_the_augmented_system() -> None:
    """‖Δu‖_P handled exactly: LQR on z = [x, u_{k−1}] with the cross term −2 uᵀP u_{k−1}."""
    H = 20
    A, B = _lqr_system(seed=1)
    st = dataclasses.replace(LQR_SETTINGS, P=(0.6, 2.0))
    x0 = 0.3 * np.array([-0.3, 0.2, 0.1, -0.4, 0.2, -0.2])
    u_prev = np.array([0.3, -0.02])
    ctl = CiLQR(st, model=LinearModel(A, B))
    sol = ctl.solve(_problem_for_lqr(H, x0, u_prev))
    Q, R, Pm = np.diag(st.Q), np.diag(st.R), np.diag(st.P)
    Aa = np.zeros((8, 8))
    Aa[:6, :6] = A
    Ba = np.vstack([B, np.eye(2)])
    Qz = scipy.linalg.block_diag(Q, Pm)  # z'Qz z + u'(R+P)u + 2 u' N z
    N = np.hstack([np.zeros((2, 6)), -Pm])
    S = scipy.linalg.block_diag(st.Q_terminal_scale * Q, np.zeros((2, 2)))
    K = np.zeros((H, 2, 8))
    for k in range(H - 1, -1, -1):
        M = R + Pm + Ba.T @ S @ Ba
        G = N + Ba.T @ S @ Aa
        K[k] = -np.linalg.solve(M, G)
        S = Qz + Aa.T @ S @ Aa + G.T @ K[k]
    z, U = np.concatenate([x0, u_prev]), np.zeros((H, 2))
    for k in range(H):
        U[k] = K[k] @ z
        z = Aa @ z + Ba @ U[k]
    _assert_inside_box(U, st)
    np.testing.assert_allclose(sol.u, U, rtol=1e-8, atol=1e-10)
    assert ctl.K is not None
    np.testing.assert_allclose(ctl.K, K, rtol=1e-7, atol=1e-9)


def test_long_horizon_gain_equals_infinite_horizon_lqr() -> None:
    H = 200
    A, B = _lqr_system(seed=2, stable=True)
    st = dataclasses.replace(LQR_SETTINGS, Q_terminal_scale=1.0)
    ctl = CiLQR(st, model=LinearModel(A, B))
    ctl.solve(_problem_for_lqr(H, np.full(6, 0.1), np.zeros(2)))
    Q, R = np.diag(st.Q), np.diag(st.R)
    S = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K_inf = -np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
    assert ctl.K is not None
    np.testing.assert_allclose(ctl.K[0, :, 0:6], K_inf, rtol=1e-7, atol=1e-9)


# ---- barriers: values, gradients and Gauss–Newton Hessians -----------------------------------
def test_exp_barrier_slope_curvature_and_overflow_guard() -> None:
    q1, q2, z_max = 0.7, 8.0, 3.0
    c = np.linspace(-1.0, 2.0, 301)
    B, B_c, B_cc = exp_barrier(c, q1, q2, z_max)
    inside = q2 * c <= z_max
    np.testing.assert_allclose(B[inside], q1 * np.exp(q2 * c[inside]), rtol=1e-14)
    np.testing.assert_allclose(B_c[inside], q2 * B[inside], rtol=1e-14)  # eq. supp_barrier_grad
    np.testing.assert_allclose(B_cc[inside], q2**2 * B[inside], rtol=1e-14)
    eps = 1e-6
    Bp, Bp_c, _ = exp_barrier(c + eps, q1, q2, z_max)
    Bm, Bm_c, _ = exp_barrier(c - eps, q1, q2, z_max)
    np.testing.assert_allclose(B_c, (Bp - Bm) / (2 * eps), rtol=1e-6)
    np.testing.assert_allclose(B_cc, (Bp_c - Bm_c) / (2 * eps), rtol=1e-6)
    # no overflow far outside, and continuity at z_max
    big = exp_barrier(np.array([1e6]), 1.0, 50.0, 5.0)
    assert all(np.isfinite(v).all() for v in big)
    c0 = z_max / q2
    lo, hi = exp_barrier(np.array([c0 - 1e-12, c0 + 1e-12]), q1, q2, z_max)[0]
    assert hi == pytest.approx(lo, rel=1e-9)


def _barrier_problem(seed: int, H: int = 6) -> tuple[ControlProblem, np.ndarray, np.ndarray]:
    """A trajectory that sits near every bound, some inside, some past it."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(-math.pi, math.pi, H + 1)
    n = np.column_stack([-np.sin(th), np.cos(th)])
    p_ref = rng.uniform(-50, 50, (H + 1, 2))
    d = rng.uniform(-3.5, 3.5, H + 1)
    X = np.column_stack(
        [
            p_ref + d[:, None] * n,
            rng.uniform(-3, 3, H + 1),
            rng.uniform(20.0, 50.0, H + 1),
            rng.uniform(-4.5, 4.5, H + 1),
            rng.uniform(-0.6, 0.6, H + 1),
        ]
    )
    U = np.column_stack([rng.uniform(-14.0, 9.0, H), rng.uniform(-0.37, 0.37, H)])
    x_ref = np.column_stack([p_ref, np.zeros((H + 1, 4))])
    road = np.column_stack([n, np.full(H + 1, 3.0), np.full(H + 1, -2.5)])
    prob = ControlProblem(
        x0=X[0],
        x_ref=x_ref,
        u_ref=np.zeros((H, 2)),
        road=road,
        envelope=flat_envelope(acc=8.0, dec=12.0, lat=20.0),
        u_prev=np.zeros(2),
        dt=0.05,
        v_max=45.0,
    )
    return prob, X, U


def _only(name: str, **changes: object) -> CiLQRSettings:
    """Settings whose cost is the one barrier ``name`` (q1 = 1), everything else zero."""
    off = {f"barrier_{b}": (0.0, 1.0) for b in BARRIER_NAMES}
    off[f"barrier_{name}"] = {
        "accel": (1.0, 1.5),
        "steer": (1.0, 40.0),
        "speed": (1.0, 0.8),
        "vy": (1.0, 2.0),
        "yaw": (1.0, 10.0),
        "road": (1.0, 2.0),
        "envelope": (1.0, 6.0),
    }[name]
    if name == "yaw":
        changes = {"r_max": 0.4, **changes}  # so that the random yaw rates reach it
    return CiLQRSettings(
        Q=(0.0,) * 6,
        q_lat=0.0,
        q_lon=0.0,
        R=(0.0, 0.0),
        P=(0.0, 0.0),
        barrier_z_max=2.0,  # both the exponential and its Taylor continuation are visited
        **off,  # type: ignore[arg-type]
        **changes,  # type: ignore[arg-type]
    )


def _fd_gradient(ctl: CiLQR, prob: ControlProblem, X: np.ndarray, U: np.ndarray, eps: float):
    gX, gU = np.zeros_like(X), np.zeros_like(U)
    for Z, g in ((X, gX), (U, gU)):
        for idx in np.ndindex(Z.shape):
            Zp, Zm = Z.copy(), Z.copy()
            Zp[idx] += eps
            Zm[idx] -= eps
            args_p = (Zp, U) if Z is X else (X, Zp)
            args_m = (Zm, U) if Z is X else (X, Zm)
            g[idx] = (ctl.cost(prob, *args_p) - ctl.cost(prob, *args_m)) / (2 * eps)
    return gX, gU


@pytest.mark.parametrize("name", BARRIER_NAMES)
def test_barrier_gradients_match_finite_differences(name: str) -> None:
    prob, X, U = _barrier_problem(seed=10)
    ctl = CiLQR(_only(name))
    D = ctl.cost_derivatives(prob, X, U)
    gX, gU = _fd_gradient(ctl, prob, X, U, 1e-6)
    assert np.max(np.abs(gX)) + np.max(np.abs(gU)) > 1e-3  # the barrier is active somewhere
    scale = 1.0 + np.max(np.abs(D.l_x))
    np.testing.assert_allclose(D.l_x[:, 0:6], gX, rtol=1e-5, atol=1e-6 * scale)
    # ∂J/∂u_k = l_u[k] + the u_{k-1} block of x̃_{k+1}
    np.testing.assert_allclose(D.l_u + D.l_x[1:, 6:8], gU, rtol=1e-5, atol=1e-6 * scale)


@pytest.mark.parametrize("name", ["accel", "steer", "speed", "vy", "yaw", "road"])
def test_box_barrier_hessians_are_exact(name: str) -> None:
    """c is linear for box constraints, so the Gauss–Newton Hessian is the Hessian."""
    prob, X, U = _barrier_problem(seed=11)
    ctl = CiLQR(_only(name))
    D = ctl.cost_derivatives(prob, X, U)
    eps = 1e-6
    for k in range(X.shape[0]):
        for i in range(6):
            Xp, Xm = X.copy(), X.copy()
            Xp[k, i] += eps
            Xm[k, i] -= eps
            col = (
                ctl.cost_derivatives(prob, Xp, U).l_x[k, 0:6]
                - ctl.cost_derivatives(prob, Xm, U).l_x[k, 0:6]
            ) / (2 * eps)
            np.testing.assert_allclose(D.l_xx[k, 0:6, i], col, rtol=1e-5, atol=1e-6)
    for k in range(U.shape[0]):
        for i in range(2):
            Up, Um = U.copy(), U.copy()
            Up[k, i] += eps
            Um[k, i] -= eps
            col = (
                ctl.cost_derivatives(prob, X, Up).l_u[k] - ctl.cost_derivatives(prob, X, Um).l_u[k]
            ) / (2 * eps)
            np.testing.assert_allclose(D.l_uu[k, :, i], col, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(D.l_ux, 0.0)


def _c_lim(vx: float, r: float, a_x: float, env: Envelope) -> float:
    """eq. supp_limit_constraint_quad, written out independently of the solver."""
    a_x_acc, a_x_dec, a_y_max, _ = env.limits_at(vx)
    ax_max = a_x_acc if a_x >= 0.0 else a_x_dec
    return (a_x / ax_max) ** 2 + (vx * r / a_y_max) ** 2 - 1.0


@pytest.mark.parametrize("hessian", ["gauss_newton", "composite"])
def test_envelope_barrier_value_and_hessians(hessian: str) -> None:
    """S6.4 on (x_k, u_{k−1}): value from the paper's formula, gradient (eqs. supp_lu_limit,
    supp_lx_limit) through FD above, GN Hessian (eqs. supp_luu_limit, supp_lxx_limit) =
    B''(c) ∇c ∇cᵀ with ∇c by FD, and the composite term = B'(c) × PSD part of ∇²c."""
    prob, X, U = _barrier_problem(seed=12)
    st = _only("envelope", envelope_hessian=hessian)
    ctl = CiLQR(st)
    q1, q2 = st.barrier_envelope
    env = prob.envelope
    total = 0.0
    D = ctl.cost_derivatives(prob, X, U)
    eps = 1e-6
    for k in range(1, X.shape[0]):
        vx, r, a_x = X[k, 3], X[k, 5], U[k - 1, 0]
        c = _c_lim(vx, r, a_x, env)
        B, B_c, B_cc = (float(v) for v in exp_barrier(np.array(c), q1, q2, st.barrier_z_max))
        total += B
        grad_c = np.array(
            [
                (_c_lim(vx + eps, r, a_x, env) - _c_lim(vx - eps, r, a_x, env)) / (2 * eps),
                (_c_lim(vx, r + eps, a_x, env) - _c_lim(vx, r - eps, a_x, env)) / (2 * eps),
                (_c_lim(vx, r, a_x + eps, env) - _c_lim(vx, r, a_x - eps, env)) / (2 * eps),
            ]
        )
        expected = B_cc * np.outer(grad_c, grad_c)
        if hessian == "composite":
            a_x_acc, a_x_dec, a_y_max, _ = env.limits_at(vx)
            ax_max = a_x_acc if a_x >= 0.0 else a_x_dec
            w = np.array([r, vx, 0.0])  # ∇a_y over (v_x, r, a_x)
            e = np.array([0.0, 0.0, 1.0])  # ∇a_x
            expected = expected + B_c * (
                2.0 / ax_max**2 * np.outer(e, e) + 2.0 / a_y_max**2 * np.outer(w, w)
            )
        idx = [3, 5, 6]  # v_x, r of x_k and a_x of u_{k−1} in x̃_k
        np.testing.assert_allclose(D.l_xx[k][np.ix_(idx, idx)], expected, rtol=1e-6, atol=1e-9)
    assert ctl.cost(prob, X, U) == pytest.approx(total, rel=1e-12)
    np.testing.assert_array_equal(D.l_uu, 0.0)


def test_envelope_barrier_is_off_below_v_thr() -> None:
    prob, X, U = _barrier_problem(seed=13)
    X[:, 3] = 1.0  # below v_thr = 2 m/s
    st = _only("envelope")
    D = CiLQR(st).cost_derivatives(prob, X, U)
    np.testing.assert_array_equal(D.l_x, 0.0)
    np.testing.assert_array_equal(D.l_xx, 0.0)
    q1, q2 = st.barrier_envelope
    assert CiLQR(st).cost(prob, X, U) == pytest.approx(prob.H * q1 * math.exp(-q2))


# ---- closed loop on the single-track model ----------------------------------------------------
@pytest.mark.parametrize(("R", "dt", "H"), [(None, 0.05, 30), (150.0, 0.05, 30), (150.0, 0.1, 20)])
def test_closed_loop_tracks_straight_and_arc_at_30_mps(R: float | None, dt: float, H: int) -> None:
    v = 30.0
    vy, _, _ = steady_cornering(v, R)
    r = 0.0 if R is None else v / R
    x0 = np.array([0.0, -1.0, 0.03, v - 1.0, vy, r])  # 1 m right, 1.7° off, 1 m/s slow
    log = closed_loop(
        CiLQR(params=P), x0, v=v, R=R, seconds=4.0, dt=dt, H=H, envelope=flat_envelope()
    )
    tail = log["x"][-round(1.0 / dt) :]
    lat = [abs(lateral_error(x, R)) for x in tail]
    assert abs(lateral_error(log["x"][0], R)) > 0.9
    assert max(lat) < 0.05  # [m]
    assert max(abs(x[3] - v) for x in tail) < 0.05  # [m/s]
    assert all(sol.solve_ms > 0 and sol.iterations >= 1 for sol in log["sol"])
    assert all(np.all(np.abs(sol.u[:, 1]) <= 0.35) for sol in log["sol"])


def test_envelope_barrier_keeps_eta_within_the_envelope() -> None:
    """The reference asks for a_y = v²/R = 9 m/s² where the envelope allows 7: the controller
    slows and runs wide instead of leaving E_t; without the barrier it does not."""
    env = flat_envelope(acc=8.0, dec=12.0, lat=7.0)
    v, R, dt, H = 30.0, 100.0, 0.05, 30
    x0 = np.array([0.0, 0.0, 0.0, v, 0.0, 0.2])  # a_y = 6 m/s², inside
    runs = {}
    for label, q in (("barrier", CiLQRSettings().barrier_envelope), ("none", (0.0, 1.0))):
        ctl = CiLQR(CiLQRSettings(barrier_envelope=q), params=P)
        runs[label] = closed_loop(
            ctl, x0, v=v, R=R, seconds=3.0, dt=dt, H=H, envelope=env, half_width=8.0
        )

    def eta_realised(log: dict[str, list]) -> np.ndarray:
        xs, us = np.array(log["x"][1:]), np.array(log["u"])
        return env.eta(us[:, 0], xs[:, 3] * xs[:, 5], xs[:, 3])  # (x_k, u_{k−1})

    eta_b, eta_n = eta_realised(runs["barrier"]), eta_realised(runs["none"])
    assert eta_n.max() > 1.5  # the reference really is outside E_t
    assert eta_b.max() <= 1.02
    for sol in runs["barrier"]["sol"]:  # and so is every plan
        eta_plan = env.eta(sol.u[:, 0], sol.x[1:, 3] * sol.x[1:, 5], sol.x[1:, 3])
        assert eta_plan.max() <= 1.03
    assert runs["barrier"]["x"][-1][3] < 28.0  # it slowed down


def test_warm_start_reduces_iterations() -> None:
    v, R, dt, H = 30.0, 150.0, 0.05, 30
    vy, _, _ = steady_cornering(v, R)
    x0 = np.array([0.0, -1.0, 0.03, v - 1.0, vy, v / R])
    iters = {}
    for warm in (True, False):
        ctl = CiLQR(CiLQRSettings(warm_start=warm), params=P)
        log = closed_loop(ctl, x0, v=v, R=R, seconds=2.0, dt=dt, H=H, envelope=flat_envelope())
        iters[warm] = sum(sol.iterations for sol in log["sol"])
    assert iters[True] < iters[False]


def test_warm_start_is_the_shifted_previous_solution_and_reset_forgets_it() -> None:
    v, R, dt, H = 30.0, 150.0, 0.05, 30
    x0 = np.array([0.0, -0.5, 0.0, v, 0.0, v / R])
    prob = reference_problem(x0, v=v, R=R, H=H, dt=dt, envelope=flat_envelope(), u_prev=np.zeros(2))
    ctl = CiLQR(CiLQRSettings(max_iterations=1), params=P)
    first = ctl.solve(prob)
    fresh = CiLQR(CiLQRSettings(max_iterations=1), params=P).solve(prob)
    np.testing.assert_array_equal(first.u, fresh.u)  # deterministic
    again = ctl.solve(prob)
    assert not np.array_equal(again.u, first.u)  # started from first.u shifted
    ctl.reset()
    np.testing.assert_array_equal(ctl.solve(prob).u, first.u)


def test_hard_clamp_keeps_inputs_in_the_box() -> None:
    """Barriers off and a cost that only asks for u = u_ref = (20 m/s², 0.6 rad): the returned
    inputs are clamped to the box (S6.5) and the states re-rolled from them."""
    st = CiLQRSettings(barriers=False, Q=(0.0,) * 6, q_lat=0.0, q_lon=0.0, P=(0.0, 0.0))
    v, dt, H = 30.0, 0.05, 20
    x0 = np.array([0.0, 0.0, 0.0, v, 0.0, 0.0])
    base = reference_problem(
        x0, v=v, R=None, H=H, dt=dt, envelope=flat_envelope(), u_prev=np.zeros(2)
    )
    prob = dataclasses.replace(base, u_ref=np.tile([20.0, 0.6], (H, 1)))
    ctl = CiLQR(st, params=P)
    sol = ctl.solve(prob)
    assert np.max(sol.u[:, 1]) == pytest.approx(st.delta_max)
    assert np.max(sol.u[:, 0]) == pytest.approx(st.a_max)
    assert np.all(np.abs(sol.u[:, 1]) <= st.delta_max)
    assert np.all((sol.u[:, 0] >= st.a_min) & (sol.u[:, 0] <= st.a_max))
    model = ctl.model_for(prob)
    assert isinstance(model, SingleTrackModel)
    np.testing.assert_allclose(sol.x, rollout(x0, sol.u, P, dt, substeps=model.substeps))


def test_automatic_substeps_follow_the_speed() -> None:
    ctl = CiLQR(params=P)
    x_slow = np.array([0.0, 0.0, 0.0, 15.0, 0.0, 0.0])
    x_fast = np.array([0.0, 0.0, 0.0, 70.0, 0.0, 0.0])
    env = flat_envelope()
    n = {}
    for label, x, v in (("slow", x_slow, 15.0), ("fast", x_fast, 70.0)):
        prob = reference_problem(x, v=v, R=None, H=10, dt=0.1, envelope=env, u_prev=np.zeros(2))
        model = ctl.model_for(prob)
        assert isinstance(model, SingleTrackModel)
        n[label] = model.substeps
    assert n["slow"] > n["fast"] >= 1
    fixed = CiLQR(CiLQRSettings(substeps=3), params=P)
    prob = reference_problem(x_slow, v=15.0, R=None, H=10, dt=0.1, envelope=env, u_prev=np.zeros(2))
    model = fixed.model_for(prob)
    assert isinstance(model, SingleTrackModel) and model.substeps == 3


@pytest.mark.parametrize("exponent", [3.0, None])
def test_super_ellipse_envelope_barrier_gradient(exponent: float | None) -> None:
    """envelope_exponent = p (or the envelope's own c(v) = 2.5 here): gradient against FD."""
    prob, X, U = _barrier_problem(seed=14)
    s = np.array([0.0, 100.0])
    env = Envelope(
        EnvelopeGrid(
            speeds=s,
            a_x_max_acc=np.full(2, 8.0),
            a_x_max_dec=np.full(2, 12.0),
            a_y_max=np.full(2, 20.0),
            c=np.full(2, 2.5),
        )
    )
    prob = dataclasses.replace(prob, envelope=env)
    ctl = CiLQR(_only("envelope", envelope_exponent=exponent))
    D = ctl.cost_derivatives(prob, X, U)
    gX, gU = _fd_gradient(ctl, prob, X, U, 1e-6)
    assert np.max(np.abs(gX)) > 1e-3
    scale = 1.0 + np.max(np.abs(D.l_x))
    np.testing.assert_allclose(D.l_x[:, 0:6], gX, rtol=1e-5, atol=1e-6 * scale)
    np.testing.assert_allclose(D.l_u + D.l_x[1:, 6:8], gU, rtol=1e-5, atol=1e-6 * scale)


def test_non_finite_problem_fails_loudly() -> None:
    prob = reference_problem(
        np.array([0.0, 0.0, 0.0, 30.0, 0.0, 0.0]),
        v=30.0,
        R=None,
        H=10,
        dt=0.05,
        envelope=flat_envelope(),
        u_prev=np.zeros(2),
    )
    with pytest.raises(ValueError, match="x0"):
        CiLQR(params=P).solve(dataclasses.replace(prob, x0=np.full(6, np.nan)))
