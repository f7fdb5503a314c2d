"""Settings of the OSQP LTV MPC (``osqp_mpc``, S6): weights, limits, slack penalties and
OSQP's options; the table with units is in ``docs/mpc_osqp.md``."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = ["MPCSettings"]


@dataclass(frozen=True)
class MPCSettings:
    """Weights, limits and solver options of :class:`OsqpMPC` (``docs/mpc_osqp.md``)."""

    # --- tracking weights, per step (eq. supp_tracking_cost's Q) ---
    q_lat: float = 20.0  # [1/m²] lateral error n̂·(p − p_ref)
    q_lon: float = 0.05  # [1/m²] longitudinal error t̂·(p − p_ref), much smaller than q_lat
    q_psi: float = 50.0  # [1/rad²] heading error ψ − ψ_ref
    q_v: float = 0.5  # [s²/m²] speed error v_x − v_ref
    q_vy: float = 0.0  # [s²/m²] lateral-velocity error (x_ref's v_y is often just 0)
    q_r: float = 0.0  # [s²/rad²] yaw-rate error
    terminal_scale: float = 3.0  # [-] multiplies the state weights at k = H
    # --- input and input-rate weights (R and P) ---
    r_a_x: float = 0.1  # [s⁴/m²] (a_x − a_x,ref)²
    r_delta: float = 1.0  # [1/rad²] (δ − δ_ref)²
    p_a_x: float = 0.1  # [s⁴/m²] Δa_x² per step (jerk smoothing)
    p_delta: float = 100.0  # [1/rad²] Δδ² per step
    # --- soft-constraint penalties ρ1 s + ρ2 s² ---
    rho_road_l1: float = 1.0e4  # [1/m] road-bound slack, linear (exact-penalty) part
    rho_road_l2: float = 1.0e4  # [1/m²] road-bound slack, quadratic part
    rho_v_l1: float = 1.0e3  # [s/m] speed-bound slack, linear
    rho_v_l2: float = 1.0e3  # [s²/m²] speed-bound slack, quadratic
    rho_env_l1: float = 1.0e4  # [-] envelope slack (per unit of a side's distance from 0)
    rho_env_l2: float = 1.0e5  # [-] envelope slack, quadratic
    # --- limits (Table supp_box_constraints) ---
    a_min: float = -30.0  # [m/s²] braking command limit (as CiLQR)
    a_max: float = 10.0  # [m/s²] accelerating command limit (as CiLQR)
    delta_max: float = 0.35  # [rad] road-wheel angle limit
    delta_rate_max: float = 0.7  # [rad/s] road-wheel angle rate limit
    v_min: float = 0.0  # [m/s] speed lower bound (soft)
    v_max: float = 90.0  # [m/s] speed upper bound (soft); the problem's v_max if lower
    road_first_step: int = 2  # [-] first k with road bounds (p_1 hardly depends on u_0)
    # --- envelope linearisation ---
    env_sides: int = 16  # [-] sides M of the inscribed polygon of the super-ellipse
    env_v_thr: float = 2.0  # [m/s] below this v̄_x the envelope rows are off (S6.5)
    env_screen_eta: float = 0.5  # [-] a step's rows are on only if η_env(nominal or ref) ≥ this
    # --- prediction model ---
    substeps: int = 0  # [-] Euler substeps per Δt; 0 = the fewest with h λ(v) ≤ 1 (≤ 8)
    sqp_iterations: int = 1  # [-] QPs per cycle, each re-linearised at the last solution
    # --- OSQP ---
    eps_abs: float = 1.0e-3  # [-] absolute tolerance
    eps_rel: float = 1.0e-3  # [-] relative tolerance
    max_iter: int = 1000  # [-] ADMM iteration cap (the last iterate is used if reached)
    rho: float = 1.0  # [-] initial ADMM step (faster than OSQP's 0.1 on these QPs)
    adaptive_rho: bool = True  # let OSQP rescale ρ from the residual ratio
    adaptive_rho_interval: int = 25  # [-] fixed (not time-based) so runs are reproducible
    polishing: bool = False  # active-set polish step (off: costs a factorisation)
    scaling: int = 10  # [-] Ruiz equilibration passes
    check_dualgap: bool = False  # also require a small duality gap (slow with penalty slacks)
    warm_starting: bool = True  # start ADMM from the shifted previous primal and dual
    time_limit_s: float = 0.0  # [s] OSQP wall-time cap, 0 = none (a cap is not reproducible)

    def __post_init__(self) -> None:
        nonneg = (
            "q_lat",
            "q_lon",
            "q_psi",
            "q_v",
            "q_vy",
            "q_r",
            "terminal_scale",
            "r_a_x",
            "r_delta",
            "p_a_x",
            "p_delta",
            "rho_road_l1",
            "rho_road_l2",
            "rho_v_l1",
            "rho_v_l2",
            "rho_env_l1",
            "rho_env_l2",
            "env_v_thr",
            "time_limit_s",
        )
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"MPCSettings.{f.name} must be finite, got {v}")
        for name in nonneg:
            if getattr(self, name) < 0.0:
                raise ValueError(f"MPCSettings.{name} must be >= 0, got {getattr(self, name)}")
        if not self.a_min < 0.0 < self.a_max:
            raise ValueError("need a_min < 0 < a_max")
        if not (self.delta_max > 0.0 and self.delta_rate_max > 0.0):
            raise ValueError("delta_max and delta_rate_max must be > 0")
        if not 0.0 <= self.v_min < self.v_max:
            raise ValueError("need 0 <= v_min < v_max")
        if self.env_sides < 4:
            raise ValueError("env_sides must be >= 4 (the polygon must surround the origin)")
        if self.road_first_step < 1:
            raise ValueError("road_first_step must be >= 1")
        if self.substeps < 0:
            raise ValueError("substeps must be >= 0 (0 = automatic)")
        if self.sqp_iterations < 1 or self.max_iter < 1 or self.adaptive_rho_interval < 1:
            raise ValueError("sqp_iterations, max_iter and adaptive_rho_interval must be >= 1")
        if not (self.eps_abs > 0.0 and self.eps_rel >= 0.0 and self.rho > 0.0):
            raise ValueError("need eps_abs > 0, eps_rel >= 0 and rho > 0")
