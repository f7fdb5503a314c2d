"""The constrained iLQR solver (S6.6, Algorithm alg:supp_cilqr_ggv): the warm-started outer
loop, the backward pass on the augmented state and the line-searched forward rollout."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from racing.control import kernels
from racing.control.base import ControlProblem, ControlSolution
from racing.control.cilqr.models import DynamicsModel, SingleTrackModel
from racing.control.cilqr.objective import _N, CostDerivatives, _Objective, envelope_grid
from racing.control.cilqr.settings import CiLQRSettings
from racing.vehicle.envelope import Envelope
from racing.vehicle.single_track import SingleTrackParams, euler_substeps

__all__ = ["CiLQR"]

FloatArray = npt.NDArray[np.float64]


class CiLQR:
    """Constrained iLQR tracking controller (name ``cilqr``), a ``TrackingController``.

    Args:
        settings: weights, limits, schedule (defaults if None).
        params: single-track parameters for the default model
            (``SingleTrackParams.from_vehicle()`` if None).
        model: a :class:`DynamicsModel` to use instead of the single-track model (then
            ``params`` and the substep settings are unused).
    """

    name = "cilqr"

    def __init__(
        self,
        settings: CiLQRSettings | None = None,
        *,
        params: SingleTrackParams | None = None,
        model: DynamicsModel | None = None,
    ) -> None:
        self.settings = settings or CiLQRSettings()
        self.params = params or SingleTrackParams.from_vehicle()
        self._model = model
        self._models: dict[int, SingleTrackModel] = {}
        self._env: tuple[Envelope, FloatArray] | None = None  # E_t and its envelope_grid
        self._warm: tuple[FloatArray, float] | None = None  # (U (H, 2), Δt)
        self.K: FloatArray | None = None  # (H, 2, 8) gains of the last backward pass
        self.d: FloatArray | None = None  # (H, 2) feedforward of the last backward pass
        kernels.warm_up()

    def reset(self) -> None:
        self._warm = None
        self.K = None
        self.d = None

    # ---- helpers used by tests and tools -----------------------------------------------------
    def model_for(self, problem: ControlProblem) -> DynamicsModel:
        """The injected model, or the single-track model with the substeps for this problem."""
        if self._model is not None:
            return self._model
        st = self.settings
        n = st.substeps
        if n == 0:
            v_low = min(float(problem.x0[3]), float(np.min(problem.x_ref[:, 3])))
            n = euler_substeps(
                self.params, v_low, problem.dt, gain=st.substep_gain, max_substeps=st.substeps_max
            )
        model = self._models.get(n)
        if model is None:
            model = self._models[n] = SingleTrackModel(self.params, substeps=n)
        return model

    def cost(self, problem: ControlProblem, X: FloatArray, U: FloatArray) -> float:
        """J of X (H+1, 6), U (H, 2) for ``problem``."""
        return _Objective(problem, self.settings).cost(_c(X), _c(U))

    def cost_derivatives(
        self, problem: ControlProblem, X: FloatArray, U: FloatArray
    ) -> CostDerivatives:
        """Stage-cost and barrier derivatives at X (H+1, 6), U (H, 2) for ``problem``."""
        return _Objective(problem, self.settings).derivatives(_c(X), _c(U))

    # ---- TrackingController ------------------------------------------------------------------
    def solve(self, problem: ControlProblem) -> ControlSolution:
        """Algorithm alg:supp_cilqr_ggv for one horizon; warm-starts from the previous call."""
        t0 = time.perf_counter()
        st = self.settings
        H, dt = problem.H, problem.dt
        for name in ("x0", "x_ref", "u_ref", "road", "u_prev"):
            if not kernels.all_finite(_c(getattr(problem, name))):
                raise ValueError(f"ControlProblem.{name} is not finite")
        model = self.model_for(problem)
        if self._env is None or self._env[0] is not problem.envelope:
            self._env = (problem.envelope, envelope_grid(problem.envelope))
        obj = _Objective(problem, st, self._env[1])
        x0 = _c(problem.x0)
        box_lo = np.array([st.a_min, -st.delta_max])
        box_hi = np.array([st.a_max, st.delta_max])

        # initial controls: u_ref, or the previous solution shifted by one step if cheaper
        candidates = [np.clip(_c(problem.u_ref), box_lo, box_hi)]
        if st.warm_start and self._warm is not None:
            U_w, dt_w = self._warm
            if U_w.shape == (H, 2) and dt_w == dt:
                candidates.append(np.concatenate([U_w[1:], U_w[-1:]], axis=0))
        best: tuple[float, FloatArray, FloatArray] | None = None
        for U0 in candidates:
            X0, J0 = _evaluate(model, obj, x0, U0, dt)
            if best is None or best[0] > J0:
                best = (J0, X0, U0)
        assert best is not None
        J, X, U = best
        if not math.isfinite(J):
            return self._finish(problem, model, obj, U, box_lo, box_hi, 0, False, "diverged", t0)

        lam = st.lambda_init
        alphas = 0.5 ** np.arange(st.line_search_steps, dtype=np.float64)
        converged, status, iterations = False, "max_iterations", 0
        for _ in range(st.max_iterations):
            iterations += 1
            A, B = model.jacobians(X[:-1], U, dt)
            A, B, D = _c(A), _c(B), obj.derivatives(X, U)
            back = None
            while back is None:
                back = _backward(A, B, D, lam)
                if back is None:
                    lam *= st.lambda_amp
                    if lam > st.lambda_max:
                        break
            if back is None:
                status = "backward pass failed (Q_uu + λI not positive definite)"
                break
            K, d, dJ1, dJ2 = back
            self.K, self.d = K, d
            if -(dJ1 + 0.5 * dJ2) <= st.tolerance * 1e-3 * max(abs(J), 1e-12):
                converged, status = True, "expected improvement below tolerance"
                break
            i, X_new, U_new, J_new = _line_search(model, obj, X, U, K, d, J, alphas, st.gamma, dt)
            if i >= 0:
                rel = (J - J_new) / max(abs(J), 1e-12)
                X, U, J = X_new, U_new, J_new
                lam = max(lam * st.lambda_decay, st.lambda_min)
                if rel < st.tolerance and i == 0:  # a short step (α < 1) is no convergence
                    converged, status = True, "relative improvement below tolerance"
                    break
            else:
                lam *= st.lambda_amp
                if lam > st.lambda_max:
                    status = "no descent (λ > λ_max)"
                    break
        return self._finish(
            problem, model, obj, U, box_lo, box_hi, iterations, converged, status, t0, (X, J)
        )

    def _finish(
        self,
        problem: ControlProblem,
        model: DynamicsModel,
        obj: _Objective,
        U: FloatArray,
        box_lo: FloatArray,
        box_hi: FloatArray,
        iterations: int,
        converged: bool,
        status: str,
        t0: float,
        XJ: tuple[FloatArray, float] | None = None,
    ) -> ControlSolution:
        """Hard clamp (S6.5), re-roll if it changed anything, store the warm start; ``XJ`` is
        the states and J of U if known."""
        U_c = np.clip(U, box_lo, box_hi)
        if XJ is None or not np.array_equal(U_c, U):
            X, J = _evaluate(model, obj, _c(problem.x0), U_c, problem.dt)
        else:
            X, J = XJ
        self._warm = (U_c.copy(), problem.dt) if math.isfinite(J) else None
        return ControlSolution(
            u=U_c,
            x=X,
            cost=J,
            iterations=iterations,
            converged=converged,
            solve_ms=1e3 * (time.perf_counter() - t0),
            status=status,
        )


# ---- the two passes --------------------------------------------------------------------------
def _c(a: npt.ArrayLike) -> FloatArray:
    """``a`` as a writable C-contiguous float64 array (what the kernels are compiled for)."""
    b = np.ascontiguousarray(a, dtype=np.float64)
    return b if b.flags.writeable else b.copy()


def _evaluate(
    model: DynamicsModel, obj: _Objective, x0: FloatArray, U: FloatArray, dt: float
) -> tuple[FloatArray, float]:
    """X (H+1, 6) rolled out from x0 under U (H, 2) and its J; J = inf for a diverging roll."""
    if isinstance(model, SingleTrackModel):  # compiled rollout and J
        n = model.substeps
        X, J = kernels.st_evaluate(x0, U, model.theta, dt / n, n, obj.packed)
        return X, float(J)
    with np.errstate(all="ignore"):
        try:
            roll = getattr(model, "rollout", None)
            if roll is not None:
                X = _c(roll(x0, U, dt))
            else:
                X = np.empty((U.shape[0] + 1, 6))
                X[0] = x0
                for k in range(U.shape[0]):
                    X[k + 1] = model.step(X[k], U[k], dt)
        except (ValueError, OverflowError):  # math.cos(inf) and friends
            return np.full((U.shape[0] + 1, 6), np.nan), math.inf
        if not np.all(np.isfinite(X)):
            return X, math.inf
        J = obj.cost(X, U)
    return X, J if math.isfinite(J) else math.inf


def _backward(
    A: FloatArray, B: FloatArray, D: CostDerivatives, lam: float
) -> tuple[FloatArray, FloatArray, float, float] | None:
    """Backward pass of S6.6 (compiled :func:`racing.control.kernels.backward`; the numpy
    reference with the equations is :func:`_backward_numpy`)."""
    ok, K, d, dJ1, dJ2 = kernels.backward(A, B, D.l_x, D.l_xx, D.l_u, D.l_uu, D.l_ux, lam)
    return (K, d, float(dJ1), float(dJ2)) if ok else None


def _stack(A: FloatArray, B: FloatArray, D: CostDerivatives) -> _Stacked:
    """Ã, B̃ and the stage derivatives stacked over z = [x̃, u] (10,) for :func:`_backward`."""
    H = A.shape[0]
    F = np.zeros((H, _N, _N + 2))  # [Ã_k, B̃_k]
    F[:, 0:6, 0:6] = A
    F[:, 0:6, _N:] = B
    F[:, 6, _N] = F[:, 7, _N + 1] = 1.0
    l_z = np.concatenate([D.l_x[:H], D.l_u], axis=1)
    l_zz = np.empty((H, _N + 2, _N + 2))
    l_zz[:, :_N, :_N] = D.l_xx[:H]
    l_zz[:, _N:, :_N] = D.l_ux
    l_zz[:, :_N, _N:] = np.swapaxes(D.l_ux, 1, 2)
    l_zz[:, _N:, _N:] = D.l_uu
    return _Stacked(
        F=F,
        Ft=np.ascontiguousarray(np.swapaxes(F, 1, 2)),
        l_z=l_z,
        l_zz=l_zz,
        V_x=D.l_x[H],
        V_xx=D.l_xx[H],
    )


@dataclass(frozen=True)
class _Stacked:
    F: FloatArray  # (H, 8, 10) [Ã_k, B̃_k]
    Ft: FloatArray  # (H, 10, 8) its transpose
    l_z: FloatArray  # (H, 10) [l_x, l_u]
    l_zz: FloatArray  # (H, 10, 10) [[l_xx, l_uxᵀ], [l_ux, l_uu]]
    V_x: FloatArray  # (8,) terminal l_x
    V_xx: FloatArray  # (8, 8) terminal l_xx


def _backward_numpy(S: _Stacked, lam: float) -> tuple[FloatArray, FloatArray, float, float] | None:
    """Backward pass of S6.6 on x̃ = [x, u_{k−1}] with Tikhonov λ on Q_uu (numpy reference).

    With z = [x̃, u] and F_k = [Ã_k, B̃_k]: ``Q_z = l_z + F_kᵀ V_x`` stacks Q_x, Q_u and
    ``Q_zz = l_zz + F_kᵀ V_xx F_k`` stacks Q_xx, Q_ux, Q_uu; d = −(Q_uu + λI)⁻¹ Q_u,
    K = −(Q_uu + λI)⁻¹ Q_ux; with T = [I; K] (10, 8) the value update
    V_xx = Q_xx + KᵀQ_ux + Q_uxᵀK + KᵀQ_uu K is ``Tᵀ Q_zz T`` and
    V_x = Q_x + KᵀQ_u + (Q_uxᵀ + KᵀQ_uu) d is ``Tᵀ (Q_z + Q_zz[:, u] d)``.

    Returns:
        K (H, 2, 8), d (H, 2) and the expected-change terms Σ dᵀQ_u, Σ dᵀQ_uu d, or None when
        Q_uu + λI is not positive definite at some k.
    """
    F, Ft, l_z, l_zz = S.F, S.Ft, S.l_z, S.l_zz
    H = F.shape[0]
    K = np.empty((H, 2, _N))
    d = np.empty((H, 2))
    T = np.zeros((_N + 2, _N))
    T[:_N] = np.eye(_N)
    Tt = T.T
    V_x, V_xx = S.V_x, S.V_xx
    dJ1 = dJ2 = 0.0
    for k in range(H - 1, -1, -1):
        Q_zz = l_zz[k] + Ft[k] @ (V_xx @ F[k])
        Q_z = l_z[k] + Ft[k] @ V_x
        # (Q_uu + λI)⁻¹ of the 2×2 block, by hand
        (q00, q01), (q10, q11) = Q_zz[8:, 8:].tolist()
        q01 = 0.5 * (q01 + q10)
        a, c = q00 + lam, q11 + lam
        det = a * c - q01 * q01
        if not (a > 0.0 and det > 0.0):
            return None
        g0, g1 = Q_z[8:].tolist()
        d0 = (q01 * g1 - c * g0) / det
        d1 = (q01 * g0 - a * g1) / det
        dJ1 += d0 * g0 + d1 * g1
        dJ2 += d0 * d0 * q00 + 2.0 * d0 * d1 * q01 + d1 * d1 * q11
        K_k = np.array(((-c / det, q01 / det), (q01 / det, -a / det))) @ Q_zz[8:, :8]
        K[k] = K_k
        T[_N:] = K_k
        d_k = np.array((d0, d1))
        d[k] = d_k
        V_xx = Tt @ (Q_zz @ T)
        V_x = Tt @ (Q_z + Q_zz[:, 8:] @ d_k)
    return K, d, float(dJ1), float(dJ2)


def _line_search(
    model: DynamicsModel,
    obj: _Objective,
    X: FloatArray,
    U: FloatArray,
    K: FloatArray,
    d: FloatArray,
    J: float,
    alphas: FloatArray,
    gamma: float,
    dt: float,
) -> tuple[int, FloatArray, FloatArray, float]:
    """:func:`_forward` for α = alphas[0], alphas[1], … until J⁺ < J.

    Returns the index of the accepted α (−1 when none was) with its X_new, U_new and J⁺.
    """
    if isinstance(model, SingleTrackModel):  # the same loop, compiled
        n = model.substeps
        i, X_new, U_new, J_new = kernels.st_line_search(
            X, U, K, d, J, alphas, gamma, model.theta, dt / n, n, obj.packed
        )
        return int(i), X_new, U_new, float(J_new)
    X_new, U_new, J_new = X, U, math.inf
    for i, alpha in enumerate(alphas.tolist()):
        X_new, U_new, J_new = _forward(model, obj, X, U, K, d, alpha, gamma, dt)
        if J_new < J:
            return i, X_new, U_new, J_new
    return -1, X_new, U_new, J_new


def _forward(
    model: DynamicsModel,
    obj: _Objective,
    X: FloatArray,
    U: FloatArray,
    K: FloatArray,
    d: FloatArray,
    alpha: float,
    gamma: float,
    dt: float,
) -> tuple[FloatArray, FloatArray, float]:
    """u_k^new = u_k + α d_k + γ K_k (x̃_k^new − x̃_k) (eq. supp_cilqr_update), rolled out.

    Returns X_new (H+1, 6), U_new (H, 2) and J⁺ (inf for a diverging trial).
    """
    if isinstance(model, SingleTrackModel):  # compiled rollout and J
        n = model.substeps
        X_new, U_new, J = kernels.st_forward(
            X, U, K, d, alpha, gamma, model.theta, dt / n, n, obj.packed
        )
        return X_new, U_new, float(J)
    H = U.shape[0]
    X_new = np.empty_like(X)
    U_new = np.empty_like(U)
    X_new[0] = X[0]
    ff = U + alpha * d
    gK = gamma * K
    with np.errstate(all="ignore"):
        try:
            x = X[0]
            dxa = np.zeros(_N)  # x̃_k^new − x̃_k
            for k in range(H):
                dxa[0:6] = x - X[k]
                u = ff[k] + gK[k] @ dxa
                U_new[k] = u
                dxa[6:8] = u - U[k]
                x = model.step(x, u, dt)
                X_new[k + 1] = x
        except (ValueError, OverflowError):  # a diverging trial (math.cos(inf), ...)
            return X_new, U_new, math.inf
        if not np.all(np.isfinite(X_new)):
            return X_new, U_new, math.inf
        J = obj.cost(X_new, U_new)
    return X_new, U_new, J if math.isfinite(J) else math.inf
