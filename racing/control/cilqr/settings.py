"""Settings of the constrained iLQR (S6.3–S6.6): weights, limits, barrier and solver
schedule; the names of the barrier families."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["BARRIER_NAMES", "CiLQRSettings"]

BARRIER_NAMES: tuple[str, ...] = ("accel", "steer", "speed", "vy", "yaw", "road", "envelope")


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
