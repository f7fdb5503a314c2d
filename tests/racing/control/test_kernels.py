"""The compiled CiLQR kernels (racing.control.kernels) against their numpy references and
finite differences: model rollout and Jacobians, J and its derivatives, the backward pass,
the line-search rollout, and a whole solve through either path."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from racing.control import kernels
from racing.control.base import ControlProblem
from racing.control.cilqr import CiLQR, CiLQRSettings, SingleTrackModel, envelope_grid
from racing.control.cilqr.objective import _Objective
from racing.control.cilqr.solver import _backward, _backward_numpy, _forward, _stack
from racing.vehicle.envelope import Envelope, EnvelopeGrid
from racing.vehicle.single_track import (
    VX_MIN,
    SingleTrackParams,
    f_c,
    jacobians_batch,
    rollout,
    theta,
)

from .test_cilqr import _barrier_problem, closed_loop, flat_envelope, reference_problem

P = SingleTrackParams.from_vehicle()


def _states(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """States over the racing range and a few below the slip-angle floor VX_MIN."""
    rng = np.random.default_rng(seed)
    x = np.column_stack(
        [
            rng.uniform(-100, 100, n),
            rng.uniform(-100, 100, n),
            rng.uniform(-math.pi, math.pi, n),
            rng.uniform(5.0, 75.0, n),
            rng.uniform(-2.0, 2.0, n),
            rng.uniform(-1.0, 1.0, n),
        ]
    )
    x[:3, 3] = [0.5 * VX_MIN, 0.0, -2.0]
    u = np.column_stack([rng.uniform(-30.0, 10.0, n), rng.uniform(-0.35, 0.35, n)])
    return x, u


class _PlainModel:
    """The single-track model without the compiled fast path (not a SingleTrackModel)."""

    def __init__(self, substeps: int) -> None:
        self.m = SingleTrackModel(P, substeps=substeps)

    def step(self, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        xa = np.asarray(x, dtype=float)
        for _ in range(self.m.substeps):  # numpy f_c, not the kernel
            xa = xa + dt / self.m.substeps * f_c(xa, u, P)
        return xa

    def jacobians(self, X: np.ndarray, U: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        return jacobians_batch(X, U, P, dt, substeps=self.m.substeps)


# ---- model ------------------------------------------------------------------------------------
@pytest.mark.parametrize("substeps", [1, 3])
def test_rollout_kernel_is_euler_on_the_numpy_f_c(substeps: int) -> None:
    x, u = _states(12, seed=1)
    dt = 0.05
    X = rollout(x[5], u, P, dt, substeps=substeps)
    ref = x[5].copy()
    h = dt / substeps
    for k in range(u.shape[0]):
        for _ in range(substeps):
            ref = ref + h * f_c(ref, u[k], P)
        np.testing.assert_allclose(X[k + 1], ref, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize(("dt", "substeps"), [(0.05, 1), (0.05, 2), (0.1, 4)])
def test_jacobian_kernel_equals_numpy_and_finite_differences(dt: float, substeps: int) -> None:
    x, u = _states(20, seed=2)
    A, B = kernels.st_jacobians(x, u, theta(P), dt / substeps, substeps)
    A_np, B_np = jacobians_batch(x, u, P, dt, substeps=substeps)
    np.testing.assert_allclose(A, A_np, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(B, B_np, rtol=1e-12, atol=1e-12)
    eps = 1e-6
    for i in range(3, 8):  # above the floor: FD of the compiled step itself

        def F(xi: np.ndarray, ui: np.ndarray) -> np.ndarray:
            return rollout(xi, ui[None], P, dt, substeps=substeps)[1]

        fd_A = np.column_stack(
            [(F(x[i] + e, u[i]) - F(x[i] - e, u[i])) / (2 * eps) for e in np.eye(6) * eps]
        )
        fd_B = np.column_stack(
            [(F(x[i], u[i] + e) - F(x[i], u[i] - e)) / (2 * eps) for e in np.eye(2) * eps]
        )
        np.testing.assert_allclose(A[i], fd_A, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(B[i], fd_B, rtol=1e-5, atol=1e-6)


# ---- objective --------------------------------------------------------------------------------
def _graded_envelope() -> Envelope:
    """Speed-dependent limits and exponents, scaled: exercises the kernel's interpolation."""
    grid = EnvelopeGrid(
        speeds=np.array([0.0, 20.0, 45.0, 80.0]),
        a_x_max_acc=np.array([9.0, 8.0, 6.0, 4.0]),
        a_x_max_dec=np.array([12.0, 14.0, 18.0, 22.0]),
        a_y_max=np.array([15.0, 18.0, 24.0, 28.0]),
        c=np.array([1.6, 1.8, 2.2, 2.5]),
    )
    return Envelope(grid, rho_a=0.9, rho_e=(0.95, 0.9, 0.85), mode_scale=0.8)


def test_envelope_grid_interpolates_to_the_envelope_limits() -> None:
    env = _graded_envelope()
    grid = envelope_grid(env)
    v = np.concatenate([np.linspace(-5.0, 90.0, 97), env.E0.speeds])
    lim = env.limits(v)
    got = np.array([[np.interp(vi, grid[:, 0], grid[:, j]) for j in range(1, 5)] for vi in v])
    ref = np.column_stack([lim.a_x_acc, lim.a_x_dec, lim.a_y, lim.c])
    np.testing.assert_allclose(got, ref, rtol=1e-14)


SETTINGS = {
    "default": CiLQRSettings(),
    "car": CiLQRSettings(q_lat=20.0, barrier_road=(1.0, 10.0)),
    "xy": CiLQRSettings(tracking="xy", Q=(1.0, 2.0, 20.0, 0.5, 0.1, 0.2)),
    "gauss_newton": CiLQRSettings(envelope_hessian="gauss_newton"),
    "own_exponent": CiLQRSettings(envelope_exponent=None),
    "p_1.5": CiLQRSettings(envelope_exponent=1.5, barrier_z_max=2.0),
    "no_barriers": CiLQRSettings(barriers=False),
}


@pytest.mark.parametrize("name", sorted(SETTINGS))
@pytest.mark.parametrize("graded", [False, True])
def test_cost_and_derivative_kernels_equal_the_numpy_reference(name: str, graded: bool) -> None:
    for seed in range(3):
        prob, X, U = _barrier_problem(seed=20 + seed, H=8)
        X[-2:, 3] = [1.5, 85.0]  # below v_thr and past the envelope grid
        X[2, 3] = 50.0  # past v_max = 45: the speed barrier continues as its Taylor tail
        if graded:
            prob = dataclasses.replace(prob, envelope=_graded_envelope())
        obj = _Objective(prob, SETTINGS[name])
        J, J_np = obj.cost(X, U), obj.cost_numpy(X, U)
        assert pytest.approx(J_np, rel=1e-12) == J
        D, D_np = obj.derivatives(X, U), obj.derivatives_numpy(X, U)
        for f in ("l_x", "l_xx", "l_u", "l_uu", "l_ux"):
            got, ref = getattr(D, f), getattr(D_np, f)
            np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-11 * np.max(np.abs(ref)))


# ---- backward pass and line search ------------------------------------------------------------
def _iteration_data(seed: int, H: int = 10):
    """One CiLQR iteration's inputs on an arc, from an offset start and perturbed inputs."""
    rng = np.random.default_rng(seed)
    x0 = np.array([0.0, rng.uniform(-1.5, 1.5), rng.uniform(-0.05, 0.05), 31.0, 0.2, 0.1])
    prob = reference_problem(
        x0, v=30.0, R=120.0, H=H, dt=0.05, envelope=flat_envelope(), u_prev=np.zeros(2)
    )
    U = prob.u_ref + rng.normal(0.0, [1.0, 0.01], (H, 2))
    model = SingleTrackModel(P, substeps=2)
    X = model.rollout(prob.x0, U, prob.dt)
    obj = _Objective(prob, CiLQRSettings())
    A, B = model.jacobians(X[:-1], U, prob.dt)
    return prob, model, obj, X, U, A, B, obj.derivatives(X, U)


@pytest.mark.parametrize("lam", [1e-6, 1e-3, 1.0])
def test_backward_kernel_equals_the_numpy_reference(lam: float) -> None:
    for seed in range(3):
        *_, A, B, D = _iteration_data(30 + seed)
        got, ref = _backward(A, B, D, lam), _backward_numpy(_stack(A, B, D), lam)
        assert got is not None and ref is not None
        for g, r in zip(got[:2], ref[:2], strict=True):
            np.testing.assert_allclose(g, r, rtol=1e-9, atol=1e-9 * np.max(np.abs(r)))
        assert got[2] == pytest.approx(ref[2], rel=1e-9)
        assert got[3] == pytest.approx(ref[3], rel=1e-9)


def test_backward_kernel_rejects_an_indefinite_Q_uu() -> None:
    *_, A, B, D = _iteration_data(33)
    D.l_uu[3] = -np.eye(2) * 1e6
    assert _backward(A, B, D, 1e-3) is None
    assert _backward_numpy(_stack(A, B, D), 1e-3) is None


@pytest.mark.parametrize("alpha", [1.0, 0.25])
def test_forward_kernel_equals_the_python_rollout(alpha: float) -> None:
    prob, model, obj, X, U, A, B, D = _iteration_data(34)
    back = _backward(A, B, D, 1e-3)
    assert back is not None
    K, d = back[0], back[1]
    X1, U1, J1 = _forward(model, obj, X, U, K, d, alpha, 1.0, prob.dt)
    X2, U2, J2 = _forward(_PlainModel(2), obj, X, U, K, d, alpha, 1.0, prob.dt)
    np.testing.assert_allclose(U1, U2, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(X1, X2, rtol=1e-10, atol=1e-8)
    assert pytest.approx(J2, rel=1e-10) == J1
    assert math.isinf(_forward(model, obj, X, U, K, d * 1e30, alpha, 1.0, prob.dt)[2])


def test_compiled_and_python_solvers_agree_in_closed_loop() -> None:
    """The same closed loop through the compiled single-track path and through a model the
    solver only knows as a DynamicsModel (numpy steps and Jacobians)."""
    st = CiLQRSettings(substeps=2)
    kw = {"v": 30.0, "R": 150.0, "seconds": 1.0, "dt": 0.05, "H": 20, "envelope": flat_envelope()}
    x0 = np.array([0.0, 1.0, 0.03, 29.0, 0.0, 0.0])
    fast = closed_loop(CiLQR(st), x0, **kw)
    slow = closed_loop(CiLQR(st, model=_PlainModel(2)), x0, **kw)
    np.testing.assert_allclose(np.array(fast["u"]), np.array(slow["u"]), rtol=1e-7, atol=1e-7)
    assert [s.iterations for s in fast["sol"]] == [s.iterations for s in slow["sol"]]


def test_solve_accepts_read_only_arrays() -> None:
    prob, _, _ = _barrier_problem(seed=40, H=8)
    arrays = {f: np.array(getattr(prob, f)) for f in ("x0", "x_ref", "u_ref", "road", "u_prev")}
    for a in arrays.values():
        a.setflags(write=False)
    ro = dataclasses.replace(prob, **arrays)
    a, b = CiLQR().solve(prob), CiLQR().solve(ro)
    np.testing.assert_array_equal(a.u, b.u)
    assert isinstance(ro, ControlProblem)
