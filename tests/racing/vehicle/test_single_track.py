"""The S6.1 single-track model and its S6.2 Jacobians against finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racing.vehicle import VehicleParams, single_track_fit
from racing.vehicle.single_track import (
    INPUT_NAMES,
    STATE_NAMES,
    VX_MIN,
    SingleTrackParams,
    euler_substeps,
    f_c,
    jacobians,
    jacobians_batch,
    jacobians_c,
    lateral_rate,
    rollout,
    step,
)

P = SingleTrackParams.from_vehicle()


def _random_points(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """States and inputs over the racing range: v_x 5…75 m/s, any heading, moderate slip."""
    rng = np.random.default_rng(seed)
    x = np.column_stack(
        [
            rng.uniform(-500, 500, n),
            rng.uniform(-500, 500, n),
            rng.uniform(-math.pi, math.pi, n),
            rng.uniform(5.0, 75.0, n),
            rng.uniform(-3.0, 3.0, n),
            rng.uniform(-1.5, 1.5, n),
        ]
    )
    u = np.column_stack([rng.uniform(-30.0, 10.0, n), rng.uniform(-0.35, 0.35, n)])
    return x, u


def _fd(fun, z: np.ndarray, eps: float) -> np.ndarray:
    """Central differences of fun (returning (6,)) w.r.t. each entry of z; (6, len(z))."""
    cols = []
    for i in range(z.size):
        e = np.zeros_like(z)
        e[i] = eps
        cols.append((fun(z + e) - fun(z - e)) / (2.0 * eps))
    return np.stack(cols, axis=1)


def test_names_and_params() -> None:
    assert STATE_NAMES == ("X", "Y", "psi", "vx", "vy", "r")
    assert INPUT_NAMES == ("a_x", "delta")
    vp = VehicleParams()
    fit = single_track_fit(vp, vx=55.0, mu=0.8)
    p = SingleTrackParams.from_vehicle(vp, vx=55.0, mu=0.8)
    assert (p.m, p.I_z, p.l_f, p.l_r, p.C_f, p.C_r) == (
        fit.m,
        fit.I_z,
        fit.l_f,
        fit.l_r,
        fit.C_f,
        fit.C_r,
    )
    with pytest.raises(ValueError, match="C_f"):
        SingleTrackParams(m=760.0, I_z=1000.0, l_f=1.6, l_r=1.4, C_f=-1.0, C_r=1e5)


def test_f_c_straight_and_signs() -> None:
    # straight driving at heading 30°: pure kinematics, v̇_x = a_x
    x = np.array([1.0, 2.0, math.radians(30.0), 40.0, 0.0, 0.0])
    xd = f_c(x, np.array([2.0, 0.0]), P)
    np.testing.assert_allclose(xd, [40.0 * math.cos(math.radians(30)), 20.0, 0, 2.0, 0, 0])
    # steering left (δ > 0) pushes left and yaws counter-clockwise (docs/conventions.md)
    xd = f_c(np.array([0, 0, 0, 40.0, 0, 0]), np.array([0.0, 0.02]), P)
    assert xd[4] > 0.0 and xd[5] > 0.0
    # linear tires: F_yf = C_f α_f with α_f = δ − atan2(v_y + l_f r, v_x)
    alpha_f = 0.02
    F_yf = P.C_f * alpha_f * math.cos(0.02)
    np.testing.assert_allclose(xd[4], F_yf / P.m)
    np.testing.assert_allclose(xd[5], P.l_f * F_yf / P.I_z)


def test_f_c_is_finite_at_standstill_and_reverse() -> None:
    for vx in (0.0, -3.0, 0.5 * VX_MIN):
        xd = f_c(np.array([0, 0, 0, vx, 0.3, 0.2]), np.array([1.0, 0.1]), P)
        assert np.all(np.isfinite(xd))


def test_f_c_broadcasts() -> None:
    x, u = _random_points(7, seed=1)
    batch = f_c(x, u, P)
    assert batch.shape == (7, 6)
    for i in range(7):
        np.testing.assert_allclose(batch[i], f_c(x[i], u[i], P), rtol=1e-14, atol=1e-12)


def test_continuous_jacobians_match_finite_differences() -> None:
    x, u = _random_points(200, seed=2)
    A_b, B_b = jacobians_c(x, u, P)
    assert A_b.shape == (200, 6, 6) and B_b.shape == (200, 6, 2)
    for i in range(200):
        A_fd = _fd(lambda z, i=i: f_c(z, u[i], P), x[i], 1e-6)
        B_fd = _fd(lambda z, i=i: f_c(x[i], z, P), u[i], 1e-7)
        A_c, B_c = jacobians_c(x[i], u[i], P)
        np.testing.assert_allclose(A_c, A_b[i], rtol=1e-14, atol=0)
        np.testing.assert_allclose(A_c, A_fd, rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(B_c, B_fd, rtol=1e-6, atol=1e-4)


def test_jacobian_below_the_speed_floor_ignores_vx() -> None:
    x = np.array([0.0, 0.0, 0.1, 0.5 * VX_MIN, 0.2, 0.1])
    u = np.array([0.0, 0.05])
    A_c, _ = jacobians_c(x, u, P)
    A_fd = _fd(lambda z: f_c(z, u, P), x, 1e-7)
    np.testing.assert_allclose(A_c, A_fd, rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize(("dt", "substeps"), [(0.05, 1), (0.1, 1), (0.05, 3), (0.1, 5)])
def test_discrete_jacobians_match_finite_differences(dt: float, substeps: int) -> None:
    x, u = _random_points(60, seed=3)
    A_b, B_b = jacobians_batch(x, u, P, dt, substeps=substeps)
    assert A_b.shape == (60, 6, 6) and B_b.shape == (60, 6, 2)
    for i in range(60):
        A, B = jacobians(x[i], u[i], P, dt, substeps=substeps)
        np.testing.assert_allclose(A, A_b[i], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(B, B_b[i], rtol=1e-13, atol=1e-13)
        A_fd = _fd(lambda z, i=i: step(z, u[i], P, dt, substeps=substeps), x[i], 1e-6)
        B_fd = _fd(lambda z, i=i: step(x[i], z, P, dt, substeps=substeps), u[i], 1e-7)
        np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-5)
    if substeps == 1:  # eq. supp_discrete_jacobians exactly
        A_c, B_c = jacobians_c(x, u, P)
        np.testing.assert_allclose(A_b, np.eye(6) + dt * A_c, rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(B_b, dt * B_c, rtol=1e-15, atol=1e-15)


def test_step_is_euler_and_rollout_chains_steps() -> None:
    x, u = _random_points(5, seed=4)
    np.testing.assert_allclose(step(x[0], u[0], P, 0.05), x[0] + 0.05 * f_c(x[0], u[0], P))
    np.testing.assert_allclose(
        step(x, u, P, 0.05, substeps=2)[3], step(x[3], u[3], P, 0.05, substeps=2)
    )
    X = rollout(x[0], u, P, 0.1, substeps=3)
    assert X.shape == (6, 6)
    np.testing.assert_array_equal(X[0], x[0])
    xk = x[0]
    for k in range(5):
        xk = step(xk, u[k], P, 0.1, substeps=3)
        np.testing.assert_allclose(X[k + 1], xk, rtol=1e-15, atol=1e-12)
    with pytest.raises(ValueError, match="substeps"):
        step(x[0], u[0], P, 0.1, substeps=0)


def test_euler_substeps_keep_the_prediction_stable() -> None:
    """One Euler step of 0.1 s is unstable on the lateral/yaw modes at 20 m/s; the automatic
    substep count is not (S6.1 discretisation, docs/control.md)."""
    dt, vx = 0.1, 20.0
    n = euler_substeps(P, vx, dt)
    assert n == math.ceil(dt * lateral_rate(P, vx))
    assert 1 < n <= 8
    x0 = np.array([0.0, 0.0, 0.0, vx, 0.5, 0.0])
    U = np.zeros((30, 2))
    coarse = rollout(x0, U, P, dt)
    fine = rollout(x0, U, P, dt, substeps=n)
    assert abs(coarse[-1, 4]) > 10.0  # diverged
    assert abs(fine[-1, 4]) < 0.5 and abs(fine[-1, 5]) < 0.1  # decayed
    assert euler_substeps(P, 70.0, 0.02) == 1
    assert euler_substeps(P, 1.0, 0.1) == 8  # capped
