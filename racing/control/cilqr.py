"""Constrained iLQR with the physical-limit envelope (S6.3–S6.6, Algorithm alg:supp_cilqr_ggv).

State x = [X, Y, ψ, v_x, v_y, r] (6,), input u = [a_x, δ] (2,), per
:mod:`racing.vehicle.single_track`; frames and signs per docs/conventions.md.

**Objective** J = J_track + J_barrier (eq. supp_control_cost_decomp) over H steps::

    J_track   = Σ_{k=1..H} ‖x_k − x_k^ref‖²_{Q_k}                       (ψ error wrapped)
              + Σ_{k=0..H−1} ‖u_k − u_k^ref‖²_R + ‖u_k − u_{k−1}‖²_P       (u_{−1} = u_prev)
    J_barrier = Σ_{k,i} q1^(i) exp(q2^(i) c_i)                              (eq. supp_barrier_cost)

Departures from eq. supp_tracking_cost, all documented in docs/control.md: the state sum runs
over the states the inputs move (x_1 … x_H; x_0 is fixed) with Q_H = ``Q_terminal_scale`` Q;
R weighs the deviation from the reference's feed-forward input (‖u‖_R would fight the steady
cornering steer); with ``tracking = "path"`` the position block of Q_k is
``q_lat n̂ n̂ᵀ + q_lon t̂ t̂ᵀ`` (lateral / longitudinal error on the reference's normal n̂ and
tangent t̂ = (n_y, −n_x)) instead of diagonal X, Y weights.

**Constraints** (c ≤ 0 satisfied): Table supp_box_constraints (a_x, δ on u_k; v_x and the
lateral road distance d_k = n̂_k · (p_k − p_k^ref) on x_k) plus |v_y| ≤ v_y,max and
|r| ≤ r_max on x_k, k = 1..H; and the envelope (S6.4) on (x_k, u_{k−1}), k = 1..H, the
pairing c_i(x_k, u_{k−1}) of eq. supp_barrier_cost::

    c_lim = |a_x / a_x,max|^p + |a_y / a_y,max|^p − 1,   a_y ≈ v_x r
    (p = 2: eq. supp_limit_constraint_quad)

a_x,max is the traction or braking limit by the sign of a_x, the limits are E_t at v_x,k
(their speed dependence is not differentiated, as in the paper), and c_lim = −1 with zero
derivatives for |v_x| < v_thr (S6.5). Each barrier's gradient is q2 B ∇c (eq.
supp_barrier_grad) and its Gauss–Newton Hessian q2² B ∇c ∇cᵀ (eq. supp_barrier_hess; for the
envelope eqs. supp_lu_limit, supp_luu_limit, supp_lx_limit, supp_lxx_limit and the cross block
of the same outer product). ``envelope_hessian = "composite"`` (default) adds the PSD part of
q2 B ∇²c_lim, ``q2 B (h_ax ∇a_x ∇a_xᵀ + h_ay ∇a_y ∇a_yᵀ)``: without it the model has no
curvature in a_x near a_x = 0 while B is large, and from an infeasible start the line search
crawls (α ≈ 1/16 for tens of iterations); with it full steps are accepted (docs/control.md).
Overflow guard: beyond ``q2 c = barrier_z_max`` a barrier continues as its second-order Taylor
polynomial (C²), so exp never overflows and Newton steps from far outside are not limited to
Δc = 1/q2.

**Δu and the augmented state.** ‖u_k − u_{k−1}‖_P couples neighbouring inputs; it is handled
exactly by running the backward pass on x̃_k = [x_k, u_{k−1}] (8,) with
``Ã_k = [[A_k, 0], [0, 0]]`` (8, 8), ``B̃_k = [[B_k], [I]]`` (8, 2). Cost derivatives are
therefore l_x (H+1, 8), l_xx (H+1, 8, 8), l_u (H, 2), l_uu (H, 2, 2), l_ux (H, 2, 8) and the
gains K (H, 2, 8); the envelope's a_x derivatives sit in the u_{k−1} block of l_x, l_xx.

**Solver** (S6.6): backward pass Q_x = l_x + Ãᵀ V_x, Q_u = l_u + B̃ᵀ V_x,
Q_xx = l_xx + Ãᵀ V_xx Ã, Q_uu = l_uu + B̃ᵀ V_xx B̃, Q_ux = l_ux + B̃ᵀ V_xx Ã;
d = −(Q_uu + λI)⁻¹ Q_u (eq. supp_feedforward), K = −(Q_uu + λI)⁻¹ Q_ux (eq.
supp_feedback_gain); forward rollout u_new = u + α d + γ K (x̃_new − x̃) (eq. supp_cilqr_update)
with α ∈ {1, ½, ¼, …}; accept on J⁺ < J and λ ← max(λ λ_decay, λ_min), else λ ← λ λ_amp
(stop past λ_max); stop when the relative improvement is below ``tolerance``; warm start from
the previous solution shifted by one step (or u_ref, whichever rolls out cheaper); the final
inputs are hard-clamped to the box and re-rolled.

**Implementation.** The rollouts, Jacobians, J and its derivatives, the backward pass and the
line-search rollout run as compiled loops (:mod:`racing.control.kernels`, numba): at 6 states
and H ≈ 25 numpy's per-call overhead was most of the solve. The numpy forms stay as the
readable references they are tested against (``_Objective.cost_numpy``,
``_Objective.derivatives_numpy``, :func:`_backward_numpy`, ``dynamics.jacobians_batch``).

**Model.** By default the single-track model with linear tires (S6.1) with automatic Euler
substeps (:func:`racing.vehicle.single_track.euler_substeps` at the horizon's lowest speed), so
that the prediction stays stable at the dt given; any :class:`DynamicsModel` can be injected
(the LQR tests inject :class:`LinearModel`).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from racing.control import kernels
from racing.control.base import ControlProblem, ControlSolution
from racing.vehicle.envelope import Envelope
from racing.vehicle.single_track import SingleTrackParams, euler_substeps, step, theta

__all__ = [
    "BARRIER_NAMES",
    "CiLQR",
    "CiLQRSettings",
    "CostDerivatives",
    "DynamicsModel",
    "LinearModel",
    "SingleTrackModel",
    "exp_barrier",
]

FloatArray = npt.NDArray[np.float64]

BARRIER_NAMES: tuple[str, ...] = ("accel", "steer", "speed", "vy", "yaw", "road", "envelope")
_N = 8  # augmented state size: x (6) and u_{k−1} (2)


# ---- settings --------------------------------------------------------------------------------
@dataclass(frozen=True)
class CiLQRSettings:
    """Weights, limits and schedule of :class:`CiLQR`; the horizon H and Δt come with the problem.

    Barrier pairs are (q1 [-], q2 [1 / unit of c]) of eq. supp_barrier_cost; q1 = 0 turns one
    barrier off, ``barriers = False`` all of them (plain iLQR).
    """

    # --- tracking cost, eq. supp_tracking_cost ---
    tracking: str = "path"  # "path": lateral/longitudinal position error; "xy": Q on X, Y
    Q: tuple[float, float, float, float, float, float] = (1.0, 1.0, 20.0, 0.5, 0.0, 0.0)
    # ^ diag over [X, Y, ψ, v_x, v_y, r] [1/m², 1/m², 1/rad², s²/m², s²/m², s²/rad²]; X, Y
    #   are used only with tracking = "xy"
    q_lat: float = 4.0  # [1/m²] lateral error weight (tracking = "path")
    q_lon: float = 0.05  # [1/m²] longitudinal (along-track) error weight (tracking = "path")
    Q_terminal_scale: float = 4.0  # [-] Q_H = scale · Q_k
    R: tuple[float, float] = (0.002, 1.0)  # diag on u − u_ref [s⁴/m², 1/rad²]
    P: tuple[float, float] = (0.01, 200.0)  # diag on Δu = u_k − u_{k−1} [s⁴/m², 1/rad²]
    # --- box limits, Table supp_box_constraints (v_max comes with the problem) ---
    a_min: float = -30.0  # [m/s²] braking command limit
    a_max: float = 10.0  # [m/s²] acceleration command limit
    delta_max: float = 0.35  # [rad] steering limit
    v_min: float = 0.0  # [m/s] lower speed bound
    vy_max: float = 4.0  # [m/s] |v_y| bound
    r_max: float = 2.0  # [rad/s] |r| bound
    # --- barriers, eq. supp_barrier_cost ---
    barriers: bool = True  # [-] False: no barrier at all (unconstrained iLQR)
    barrier_accel: tuple[float, float] = (1.0, 2.0)  # q1 [-], q2 [s²/m]
    barrier_steer: tuple[float, float] = (1.0, 50.0)  # q1 [-], q2 [1/rad]
    barrier_speed: tuple[float, float] = (1.0, 2.0)  # q1 [-], q2 [s/m]
    barrier_vy: tuple[float, float] = (1.0, 4.0)  # q1 [-], q2 [s/m]
    barrier_yaw: tuple[float, float] = (1.0, 10.0)  # q1 [-], q2 [s/rad]
    barrier_road: tuple[float, float] = (1.0, 4.0)  # q1 [-], q2 [1/m]
    barrier_envelope: tuple[float, float] = (1.0, 40.0)  # q1 [-], q2 [-] (c_lim is unitless)
    barrier_z_max: float = 5.0  # [-] q2 c past which a barrier continues quadratically (S6.5)
    envelope_exponent: float | None = 2.0  # [-] p of c_lim; None: the envelope's own c(v)
    envelope_hessian: str = "composite"  # "gauss_newton" (eq. supp_barrier_hess) | "composite"
    # ^ "composite" adds the PSD part of q2 B ∇²c_lim (curvature in a_x and a_y), see docs
    v_thr: float = 2.0  # [m/s] envelope barrier off for |v_x| < v_thr (S6.5)
    # --- prediction model ---
    substeps: int = 0  # [-] Euler substeps per Δt; 0: automatic (euler_substeps)
    substep_gain: float = 1.0  # [-] automatic: h λ ≤ gain
    substeps_max: int = 8  # [-] automatic: at most this many
    # --- schedule, Algorithm alg:supp_cilqr_ggv ---
    lambda_init: float = 1e-3  # [-] λ_init, Tikhonov term on Q_uu
    lambda_decay: float = 0.5  # [-] λ ← λ λ_decay after an accepted step
    lambda_amp: float = 10.0  # [-] λ ← λ λ_amp after a rejected line search
    lambda_min: float = 1e-8  # [-] floor of λ
    lambda_max: float = 1e6  # [-] stop when λ exceeds it
    gamma: float = 1.0  # [-] γ, scale of the feedback term
    line_search_steps: int = 8  # [-] α ∈ {1, ½, …, 2^−(n−1)}
    max_iterations: int = 8  # [-] outer iterations
    tolerance: float = 1e-3  # [-] stop when (J − J⁺)/J < tolerance
    warm_start: bool = True  # [-] start from the previous solution shifted by one step

    def __post_init__(self) -> None:
        if self.tracking not in ("path", "xy"):
            raise ValueError(f"tracking must be 'path' or 'xy', got {self.tracking!r}")
        if len(self.Q) != 6 or len(self.R) != 2 or len(self.P) != 2:
            raise ValueError("Q needs 6 entries, R and P 2 each")
        weights = (*self.Q, *self.R, *self.P, self.q_lat, self.q_lon, self.Q_terminal_scale)
        if not all(math.isfinite(w) and w >= 0.0 for w in weights):
            raise ValueError("cost weights must be finite and >= 0")
        for name in BARRIER_NAMES:
            pair = getattr(self, f"barrier_{name}")
            if len(pair) != 2 or not all(math.isfinite(q) and q >= 0.0 for q in pair):
                raise ValueError(f"barrier_{name} must be two finite numbers >= 0 (q1, q2)")
        if not self.a_min < 0.0 < self.a_max:
            raise ValueError("need a_min < 0 < a_max")
        for name in ("delta_max", "vy_max", "r_max", "barrier_z_max", "substep_gain"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0")
        if self.envelope_hessian not in ("gauss_newton", "composite"):
            raise ValueError("envelope_hessian must be 'gauss_newton' or 'composite'")
        if self.envelope_exponent is not None and not self.envelope_exponent >= 1.0:
            raise ValueError("envelope_exponent must be >= 1 (or None)")
        if not (0.0 < self.lambda_decay < 1.0 < self.lambda_amp):
            raise ValueError("need 0 < lambda_decay < 1 < lambda_amp")
        if not (0.0 <= self.lambda_min <= self.lambda_init <= self.lambda_max):
            raise ValueError("need 0 <= lambda_min <= lambda_init <= lambda_max")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError("gamma must lie in [0, 1]")
        for name in ("line_search_steps", "max_iterations", "substeps_max"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"{name} must be an int >= 1")
        if not (isinstance(self.substeps, int) and self.substeps >= 0):
            raise ValueError("substeps must be an int >= 0")
        if not self.tolerance >= 0.0:
            raise ValueError("tolerance must be >= 0")


# ---- models ----------------------------------------------------------------------------------
class DynamicsModel(Protocol):
    """A discrete model x_{k+1} = F(x_k, u_k; Δt) on the 6-state / 2-input layout.

    A model may also offer ``rollout(x0 (6,), U (H, 2), dt) -> X (H+1, 6)``; it is used for the
    initial and final rollouts when present.
    """

    def step(self, x: FloatArray, u: FloatArray, dt: float) -> FloatArray:
        """x_{k+1} (6,) from x_k (6,), u_k (2,)."""
        ...

    def jacobians(self, X: FloatArray, U: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
        """A (H, 6, 6) = ∂F/∂x, B (H, 6, 2) = ∂F/∂u at X (H, 6), U (H, 2)."""
        ...


@dataclass(frozen=True)
class SingleTrackModel:
    """The S6.1 single-track model, Euler with ``substeps`` per Δt (:mod:`.dynamics`)."""

    p: SingleTrackParams
    substeps: int = 1  # [-] Euler substeps per Δt
    theta: FloatArray = field(init=False, repr=False, compare=False)  # (6,) kernels' θ of p

    def __post_init__(self) -> None:
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"substeps must be an int >= 1, got {self.substeps!r}")
        object.__setattr__(self, "theta", theta(self.p))

    def step(self, x: FloatArray, u: FloatArray, dt: float) -> FloatArray:
        return step(x, u, self.p, dt, substeps=self.substeps)

    def rollout(self, x0: FloatArray, U: FloatArray, dt: float) -> FloatArray:
        """X (H+1, 6) from x0 (6,) under U (H, 2) (compiled ``dynamics.rollout``)."""
        n = self.substeps
        return kernels.st_rollout(x0, U, self.theta, dt / n, n)

    def jacobians(self, X: FloatArray, U: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
        """A (H, 6, 6), B (H, 6, 2) at X (H, 6), U (H, 2) (compiled ``jacobians_batch``)."""
        n = self.substeps
        return kernels.st_jacobians(X, U, self.theta, dt / n, n)


@dataclass(frozen=True)
class LinearModel:
    """x_{k+1} = A x_k + B u_k + c with constant A (6, 6), B (6, 2), c (6,); Δt is ignored."""

    A: FloatArray
    B: FloatArray
    c: FloatArray = field(default_factory=lambda: np.zeros(6))

    def step(self, x: FloatArray, u: FloatArray, dt: float) -> FloatArray:
        return np.asarray(self.A @ x + self.B @ u + self.c, dtype=np.float64)

    def jacobians(self, X: FloatArray, U: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
        H = X.shape[0]
        return np.broadcast_to(self.A, (H, 6, 6)), np.broadcast_to(self.B, (H, 6, 2))


# ---- barriers --------------------------------------------------------------------------------
def exp_barrier(
    c: FloatArray, q1: FloatArray | float, q2: FloatArray | float, z_max: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """B = q1 exp(q2 c) (eq. supp_barrier_cost) with its slope and Gauss–Newton curvature.

    Returns (B, ∂B/∂c, ∂²B/∂c²), shapes of c; for ``z = q2 c ≤ z_max`` these are
    (B, q2 B, q2² B) (eqs. supp_barrier_grad, supp_barrier_hess). Overflow guard (S6.5): past
    z_max the barrier continues as its second-order Taylor polynomial,
    ``q1 e^{z_max} (1 + Δz + Δz²/2)`` with Δz = z − z_max (C², no overflow), so a Newton step
    from deep inside the violated region lands near the boundary in one step instead of the
    fixed 1/q2 steps of the exponential.
    """
    z = q2 * c
    e = q1 * np.exp(np.minimum(z, z_max))
    dz = np.maximum(z - z_max, 0.0)
    return e * (1.0 + dz * (1.0 + 0.5 * dz)), q2 * e * (1.0 + dz), q2 * q2 * e


def envelope_grid(envelope: Envelope) -> FloatArray:
    """E_t at its grid speeds, (V, 5) columns v, a_x,acc, a_x,dec, a_y, c, for the kernels.

    ``Envelope.limits`` interpolates its grid linearly and holds it past the ends, so the
    scaled limits at the grid speeds interpolate to ``limits(v)`` at any v.
    """
    v = np.asarray(envelope.E0.speeds, dtype=np.float64)
    lim = envelope.limits(v)
    return np.column_stack((v, lim.a_x_acc, lim.a_x_dec, lim.a_y, lim.c))


@dataclass(frozen=True)
class CostDerivatives:
    """Stage-cost derivatives along a trajectory on the augmented state x̃_k = [x_k, u_{k−1}].

    Index k of ``l_x``/``l_xx`` is x̃_k (k = 0..H; k = H is the terminal cost), of
    ``l_u``/``l_uu``/``l_ux`` the input u_k (k = 0..H−1).
    """

    l_x: FloatArray  # (H+1, 8)
    l_xx: FloatArray  # (H+1, 8, 8)
    l_u: FloatArray  # (H, 2)
    l_uu: FloatArray  # (H, 2, 2)
    l_ux: FloatArray  # (H, 2, 8) (the Δu coupling −2P on the u_{k−1} block)


@dataclass(frozen=True)
class _EnvelopeTerms:
    """c_lim and its derivatives on x̃_k, k = 1..H; every field (H,)."""

    c: FloatArray  # c_lim [-]
    c_ax: FloatArray  # ∂c/∂a_x [s²/m]
    c_vx: FloatArray  # ∂c/∂v_x [s/m]
    c_r: FloatArray  # ∂c/∂r [s/rad]
    h_ax: FloatArray  # ∂²c/∂a_x² [s⁴/m²]
    h_ay: FloatArray  # ∂²c/∂a_y² [s⁴/m²] (∂²c = h_ay ∇a_y ∇a_yᵀ + indefinite part, dropped)
    vx: FloatArray  # [m/s]
    r: FloatArray  # [rad/s]


@dataclass(frozen=True)
class _Constants:
    """The arrays of J that depend on the settings and H only (:func:`_constants`)."""

    w: FloatArray  # (H, 6) diag of Q_k (Q_H = scale Q), 0 on X, Y
    W_xy: FloatArray  # (H, 2, 2) position block for tracking = "xy"
    R: FloatArray  # (2,)
    P: FloatArray  # (2,)
    qx1: FloatArray  # (8,) state-bound barriers [v_x, v_y, r, road] × [up, low]
    qx2: FloatArray  # (8,)
    qu1: FloatArray  # (4,) input-bound barriers [a_x, δ] × [up, low]
    qu2: FloatArray  # (4,)
    u_lim: FloatArray  # (4,) c = ±u − lim of the input bounds


@functools.lru_cache(maxsize=32)
def _constants(st: CiLQRSettings, H: int) -> _Constants:
    """Built once per (settings, H): the solver calls it every cycle with the same pair."""
    w = np.tile(np.asarray(st.Q, dtype=np.float64), (H, 1))
    w[-1] *= st.Q_terminal_scale
    W_xy = np.zeros((H, 2, 2))
    W_xy[:, 0, 0], W_xy[:, 1, 1] = w[:, 0], w[:, 1]
    w[:, 0:2] = 0.0
    qx = [st.barrier_speed, st.barrier_vy, st.barrier_yaw, st.barrier_road]
    qs = np.repeat(np.asarray(qx, dtype=np.float64), 2, axis=0)  # (8, 2)
    qu = np.repeat(np.asarray([st.barrier_accel, st.barrier_steer], dtype=np.float64), 2, axis=0)
    out = _Constants(
        w=w,
        W_xy=W_xy,
        R=np.asarray(st.R, dtype=np.float64),
        P=np.asarray(st.P, dtype=np.float64),
        qx1=np.ascontiguousarray(qs[:, 0]),
        qx2=np.ascontiguousarray(qs[:, 1]),
        qu1=np.ascontiguousarray(qu[:, 0]),
        qu2=np.ascontiguousarray(qu[:, 1]),
        u_lim=np.array([st.a_max, -st.a_min, st.delta_max, st.delta_max]),
    )
    return out  # shared between problems: not to be written to


class _Objective:
    """J of one :class:`ControlProblem` (per-problem constants precomputed).

    :meth:`cost` and :meth:`derivatives` run the compiled kernels
    (:func:`racing.control.kernels.cost`, :func:`~racing.control.kernels.derivatives`) on
    :attr:`packed`; :meth:`cost_numpy` and :meth:`derivatives_numpy` are the same formulas
    vectorised over k in numpy, the readable reference the kernels are tested against.
    """

    def __init__(
        self, problem: ControlProblem, st: CiLQRSettings, env_grid: FloatArray | None = None
    ) -> None:
        self.problem = problem
        self.st = st
        H = problem.H
        self.H = H
        c = _constants(st, H)
        # copies: the kernels are compiled for writable C-contiguous arrays
        road = np.array(problem.road[1:], dtype=np.float64)
        n = np.ascontiguousarray(road[:, 0:2])  # (H, 2) unit left normals
        self.n = n
        self.d_max = np.ascontiguousarray(road[:, 2])
        self.d_min = np.ascontiguousarray(road[:, 3])
        self.x_ref = np.array(problem.x_ref[1:], dtype=np.float64)  # (H, 6)
        self.p_ref = self.x_ref[:, 0:2]
        self.u_ref = np.array(problem.u_ref, dtype=np.float64)
        self.u_prev = np.array(problem.u_prev, dtype=np.float64)
        # tracking weights of x_1 … x_H: position block W (H, 2, 2) and diag w (H, 6)
        if st.tracking == "path":  # q_lat n̂ n̂ᵀ + q_lon t̂ t̂ᵀ with t̂ = (n_y, −n_x)
            W = kernels.path_weights(n, float(st.q_lat), float(st.q_lon))
            W[-1] *= st.Q_terminal_scale
        else:
            W = c.W_xy
        self.W, self.w = W, c.w
        self.R, self.P = c.R, c.P
        self.on = st.barriers
        self.qx1, self.qx2, self.qu1, self.qu2 = c.qx1, c.qx2, c.qu1, c.qu2
        # c = sign · x[idx] − lim for the six speed / v_y / r bounds and the four input bounds
        self._box_lim = np.array(
            [problem.v_max, -st.v_min, st.vy_max, st.vy_max, st.r_max, st.r_max]
        )
        self._u_lim = c.u_lim
        self.q_env = st.barrier_envelope
        self.env = problem.envelope
        p_env = st.envelope_exponent
        self.packed = kernels.Objective(
            x_ref=self.x_ref,
            w=c.w,
            W=W,
            u_ref=self.u_ref,
            n=n,
            d_max=self.d_max,
            d_min=self.d_min,
            R=c.R,
            P=c.P,
            u_prev=self.u_prev,
            qx1=c.qx1,
            qx2=c.qx2,
            x_lim=self._box_lim,
            qu1=c.qu1,
            qu2=c.qu2,
            u_lim=c.u_lim,
            env=envelope_grid(problem.envelope) if env_grid is None else env_grid,
            z_max=float(st.barrier_z_max),
            q1_env=float(self.q_env[0]),
            q2_env=float(self.q_env[1]),
            v_thr=float(st.v_thr),
            p_env=0.0 if p_env is None else float(p_env),
            composite=st.envelope_hessian == "composite",
            barriers=bool(st.barriers),
        )

    # box constraints on x_1..x_H, columns [v_x up, v_x low, v_y up, v_y low, r up, r low,
    # road up, road low], and on u_0..u_{H−1}, columns [a_x up, a_x low, δ up, δ low]
    _box_idx = np.array([3, 3, 4, 4, 5, 5])
    _box_sign = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    _u_idx = np.array([0, 0, 1, 1])
    _u_sign = _box_sign[:4]

    def cost(self, X: FloatArray, U: FloatArray) -> float:
        """J (eq. supp_control_cost_decomp) of X (H+1, 6), U (H, 2) (compiled)."""
        return float(kernels.cost(X, U, self.packed))

    def derivatives(self, X: FloatArray, U: FloatArray) -> CostDerivatives:
        """l_x, l_xx, l_u, l_uu, l_ux of :class:`CostDerivatives` at X (H+1, 6), U (H, 2)
        (compiled)."""
        l_x, l_xx, l_u, l_uu, l_ux = kernels.derivatives(X, U, self.packed)
        return CostDerivatives(l_x=l_x, l_xx=l_xx, l_u=l_u, l_uu=l_uu, l_ux=l_ux)

    # ---- pieces ------------------------------------------------------------------------------
    def _errors(self, X: FloatArray) -> FloatArray:
        e = X[1:] - self.x_ref
        e[:, 2] = (e[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
        return e

    def _state_constraints(self, X: FloatArray) -> FloatArray:
        """c (H, 8) of x_1..x_H: v_x up/low, v_y up/low, r up/low, road up/low."""
        x = X[1:]
        d = np.sum(self.n * (x[:, 0:2] - self.p_ref), axis=1)
        c = np.empty((self.H, 8))
        c[:, 0:6] = x[:, self._box_idx] * self._box_sign - self._box_lim
        c[:, 6] = d - self.d_max
        c[:, 7] = self.d_min - d
        return c

    def _input_constraints(self, U: FloatArray) -> FloatArray:
        """c (H, 4) of u_0..u_{H−1}: a_x up/low, δ up/low."""
        return U[:, self._u_idx] * self._u_sign - self._u_lim

    def envelope_value(self, X: FloatArray, U: FloatArray) -> FloatArray:
        """c_lim (H,) of :meth:`envelope_constraint` without derivatives (the cost path)."""
        vx, r, a_x = X[1:, 3], X[1:, 5], U[:, 0]
        lim = self.env.limits(vx)
        s_x = a_x / np.where(a_x >= 0.0, lim.a_x_acc, lim.a_x_dec)
        s_y = vx * r / lim.a_y
        p_e = self.st.envelope_exponent
        if p_e == 2.0:
            c = s_x * s_x + s_y * s_y - 1.0
        else:
            pe = lim.c if p_e is None else p_e
            c = np.abs(s_x) ** pe + np.abs(s_y) ** pe - 1.0
        return np.where(np.abs(vx) < self.st.v_thr, -1.0, c)

    def envelope_constraint(self, X: FloatArray, U: FloatArray) -> _EnvelopeTerms:
        """c_lim (eq. supp_limit_constraint_quad) on (x_k, u_{k−1}), k = 1..H, with its first
        derivatives and the PSD part of its second derivatives (:class:`_EnvelopeTerms`).

        a_x = u_{k−1,0}, a_y ≈ v_x r at x_k; a_x,max by the sign of a_x; limits of E_t at v_x,k,
        held fixed for differentiation; c = −1 and zero derivatives where |v_x| < v_thr (S6.5).
        """
        vx, r, a_x = X[1:, 3], X[1:, 5], U[:, 0]
        lim = self.env.limits(vx)
        ax_max = np.where(a_x >= 0.0, lim.a_x_acc, lim.a_x_dec)
        ay_max = lim.a_y
        a_y = vx * r
        p_e = self.st.envelope_exponent
        if p_e == 2.0:
            sx, sy = a_x / ax_max, a_y / ay_max
            c = sx * sx + sy * sy - 1.0
            g_ax = 2.0 * sx / ax_max
            g_ay = 2.0 * sy / ay_max
            h_ax = 2.0 / (ax_max * ax_max)
            h_ay = 2.0 / (ay_max * ay_max)
        else:
            pe = lim.c if p_e is None else np.full_like(vx, p_e)
            sx, sy = np.abs(a_x) / ax_max, np.abs(a_y) / ay_max
            c = sx**pe + sy**pe - 1.0
            g_ax = pe * sx ** (pe - 1.0) * np.sign(a_x) / ax_max
            g_ay = pe * sy ** (pe - 1.0) * np.sign(a_y) / ay_max
            # p (p−1) s^(p−2) / a_max², s floored so that p < 2 stays finite at s = 0
            h_ax = pe * (pe - 1.0) * np.maximum(sx, 1e-3) ** (pe - 2.0) / (ax_max * ax_max)
            h_ay = pe * (pe - 1.0) * np.maximum(sy, 1e-3) ** (pe - 2.0) / (ay_max * ay_max)
        h_ax = np.broadcast_to(h_ax, c.shape)
        h_ay = np.broadcast_to(h_ay, c.shape)
        off = np.abs(vx) < self.st.v_thr
        if np.any(off):
            c = np.where(off, -1.0, c)
            g_ax, g_ay = np.where(off, 0.0, g_ax), np.where(off, 0.0, g_ay)
            h_ax, h_ay = np.where(off, 0.0, h_ax), np.where(off, 0.0, h_ay)
        return _EnvelopeTerms(
            c=c, c_ax=g_ax, c_vx=g_ay * r, c_r=g_ay * vx, h_ax=h_ax, h_ay=h_ay, vx=vx, r=r
        )

    # ---- J and its derivatives, numpy reference -----------------------------------------------
    def cost_numpy(self, X: FloatArray, U: FloatArray) -> float:
        """:meth:`cost` vectorised in numpy (the reference)."""
        e = self._errors(X)
        ep = e[:, 0:2]
        J = float(np.einsum("ki,kij,kj->", ep, self.W, ep) + np.sum(self.w * e * e))
        du_ref = U - self.u_ref
        du = np.diff(U, axis=0, prepend=self.u_prev[None])
        J += float(np.sum(self.R * du_ref * du_ref) + np.sum(self.P * du * du))
        if self.on:
            z = self.st.barrier_z_max
            cx = self._state_constraints(X)
            J += float(np.sum(exp_barrier(cx, self.qx1, self.qx2, z)[0]))
            J += float(np.sum(exp_barrier(self._input_constraints(U), self.qu1, self.qu2, z)[0]))
            c_env = self.envelope_value(X, U)
            J += float(np.sum(exp_barrier(c_env, self.q_env[0], self.q_env[1], z)[0]))
        return J

    def derivatives_numpy(self, X: FloatArray, U: FloatArray) -> CostDerivatives:
        """:meth:`derivatives` vectorised in numpy (the reference)."""
        H, W, w, P = self.H, self.W, self.w, self.P
        e = self._errors(X)
        l_x = np.zeros((H + 1, _N))
        l_x[1:, 0:2] = 2.0 * np.einsum("kij,kj->ki", W, e[:, 0:2])
        l_x[1:, 2:6] = 2.0 * w[:, 2:6] * e[:, 2:6]
        du = np.diff(U, axis=0, prepend=self.u_prev[None])
        l_u = 2.0 * self.R * (U - self.u_ref) + 2.0 * self.P * du
        l_x[0:H, 6:8] -= 2.0 * self.P * du
        # constant Hessian blocks of the tracking and smoothness terms
        l_xx = np.zeros((H + 1, _N, _N))
        l_xx[1:, 0:2, 0:2] = 2.0 * W
        l_xx[1:, 2:6, 2:6] = 2.0 * np.einsum("ki,ij->kij", w[:, 2:6], np.eye(4))
        l_xx[0:H, 6:8, 6:8] += np.diag(2.0 * P)
        l_uu = np.broadcast_to(np.diag(2.0 * (self.R + P)), (H, 2, 2)).copy()
        l_ux = np.zeros((H, 2, _N))
        l_ux[:, :, 6:8] = -np.diag(2.0 * P)
        if self.on:
            z = self.st.barrier_z_max
            # state boxes on x_1..x_H: v_x, v_y, r pairs and the road pair (∂c/∂p = ±n̂)
            cx = self._state_constraints(X)
            _, b1, b2 = exp_barrier(cx, self.qx1, self.qx2, z)
            for j, i in enumerate((3, 4, 5)):
                l_x[1:, i] += b1[:, 2 * j] - b1[:, 2 * j + 1]
                l_xx[1:, i, i] += b2[:, 2 * j] + b2[:, 2 * j + 1]
            n = self.n
            l_x[1:, 0:2] += (b1[:, 6] - b1[:, 7])[:, None] * n
            l_xx[1:, 0:2, 0:2] += (b2[:, 6] + b2[:, 7])[:, None, None] * (
                n[:, :, None] * n[:, None, :]
            )
            # input boxes on u_k
            _, b1, b2 = exp_barrier(self._input_constraints(U), self.qu1, self.qu2, z)
            l_u[:, 0] += b1[:, 0] - b1[:, 1]
            l_u[:, 1] += b1[:, 2] - b1[:, 3]
            l_uu[:, 0, 0] += b2[:, 0] + b2[:, 1]
            l_uu[:, 1, 1] += b2[:, 2] + b2[:, 3]
            # envelope on x̃_k = [x_k, u_{k−1}], k = 1..H: eqs. supp_lu_limit, supp_luu_limit
            # (a_x = x̃_k[6]), supp_lx_limit, supp_lxx_limit and their cross block
            E = self.envelope_constraint(X, U)
            _, s1, s2 = exp_barrier(E.c, self.q_env[0], self.q_env[1], z)
            g = np.stack([E.c_vx, E.c_r, E.c_ax], axis=1)  # ∇c over (v_x, r, a_x), (H, 3)
            Hc = s2[:, None, None] * (g[:, :, None] * g[:, None, :])  # Gauss–Newton
            if self.st.envelope_hessian == "composite":
                w = np.stack([E.r, E.vx], axis=1)  # ∂a_y/∂(v_x, r)
                Hc[:, 0:2, 0:2] += (s1 * E.h_ay)[:, None, None] * (w[:, :, None] * w[:, None, :])
                Hc[:, 2, 2] += s1 * E.h_ax
            idx = np.array([3, 5, 6])
            l_x[1:, idx] += s1[:, None] * g
            l_xx[1:, idx[:, None], idx[None, :]] += Hc
        return CostDerivatives(l_x=l_x, l_xx=l_xx, l_u=l_u, l_uu=l_uu, l_ux=l_ux)


# ---- solver ----------------------------------------------------------------------------------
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
