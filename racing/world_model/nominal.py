"""The nominal physical-limit envelope E0(θ_dyn) and its online scaling (S4.3).

Algorithm alg_nominal_ggv, for each speed v_x of the grid::

    a_drag    = f_drag(v_x)                          drag's share of a_x (≤ 0)
    a_x^eng   = Engine(v_x)                          torque/power-limited a_x
    for each direction θ (from +a_x towards +a_y):
        R = 0, ΔR, 2ΔR, ...  while R < R_max:
            a_x, a_y = R cos θ, R sin θ
            F_x, F_y, F_z per wheel = VehicleDynamics(a_x − a_drag, a_y; θ_dyn)
            if TireLimit(F_x, F_y, F_z; μ_ref) > 0 on any wheel:
                record P_feasible (the previous R) in P_lim, stop this direction
            P_feasible = [min(a_x, a_x^eng), a_y, v_x]

then the limits a_x,max^acc, a_x,max^dec, a_y,max are the recorded points on the axes
(θ = 0, π, ±π/2) and the exponent c(v_x) comes from the exponent search over the points
(:class:`NominalSettings` ``c_rule``). Readings of the pseudo-code's ambiguities (where the
``break`` goes, which points set the limits, how the per-point exponents are combined, the
brake-torque clip added beside the engine clip) are written out in ``docs/envelope.md``.

Online, E_t = ρ_a(w_t) ρ_e ⊙ E0 (eq. supp_online_envelope) with the adaptive factor
ρ_a = (μ_t / μ_ref) ψ(T̄) exp(−λ_wm ε_ego^wm) (eq. supp_adaptive_factor):
:func:`adaptive_factor`, :func:`rho_a`, :func:`online_envelope`.

Command line: ``python -m racing.world_model.nominal --plot docs/img/envelope_e0.png``
draws E0 against the plant's quasi-steady envelope (``racing.sim.ggv``) and prints the
comparison table.
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from racing.world_model.envelope import Envelope, EnvelopeGrid

if TYPE_CHECKING:
    from racing.sim.ggv import GGVEnvelope
    from racing.sim.vehicle import VehicleParams

__all__ = [
    "C_RULES",
    "DEFAULT_SPEEDS",
    "AdaptiveFactor",
    "BoundaryPoints",
    "DynamicsParams",
    "NominalEnvelope",
    "NominalSettings",
    "TireForces",
    "TireTemperatureWindow",
    "adaptive_factor",
    "brake_limit",
    "dynamics_params",
    "engine_limit",
    "f_drag",
    "main",
    "nominal_envelope",
    "online_envelope",
    "rho_a",
    "tire_limit",
    "vehicle_dynamics",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

DEFAULT_SPEEDS: tuple[float, ...] = tuple(5.0 * k for k in range(15))  # [m/s] 0, 5, ..., 70


# ---------------------------------------------------------------------------------------------
# θ_dyn: the identified dynamics parameters
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DynamicsParams:
    """θ_dyn: the quasi-static vehicle parameters the nominal envelope is made from.

    Today :func:`dynamics_params` copies them from the simulator's ``VehicleParams``; later
    the learned world model supplies identified values. Tire friction is the peak friction
    at the reference road (μ_road = 1) and the optimum tire temperature; the road and the
    temperature enter E0 through ``mu_ref`` and online through ρ_a.
    """

    m: float  # [kg] total mass
    l_f: float  # [m] CG to front axle
    l_r: float  # [m] CG to rear axle
    h_cg: float  # [m] CG height (0: no load transfer)
    t_f: float  # [m] front track width
    t_r: float  # [m] rear track width
    zeta_f: float  # [-] front share of lateral load transfer
    rho_air: float  # [kg/m³] air density
    C_dA: float  # [m²] drag area
    C_lA: float  # [m²] downforce area
    aero_balance_f: float  # [-] front share of downforce
    h_drag: float  # [m] height of the drag centre of pressure
    R_w: float  # [m] wheel rolling radius
    I_wf: float  # [kg m²] spin inertia of one front wheel
    I_wr: float  # [kg m²] spin inertia of one rear wheel (with driveline share)
    C_rr: float  # [-] rolling-resistance coefficient (moment C_rr F_z R_w per wheel)
    mu0: float  # [-] peak lateral friction at F_z0
    mu_x_ratio: float  # [-] longitudinal / lateral peak friction
    F_z0: float  # [N] nominal load of the load sensitivity
    p_D2: float  # [-] load sensitivity, μ = μ0 (1 + p_D2 (F_z − F_z0) / F_z0)
    P_max: float  # [W] peak power (inf: no power limit)
    eta_drive: float  # [-] driveline efficiency
    T_drive_max: float  # [N m] drive torque cap, all driven wheels (inf: none)
    T_brake_max: float  # [N m] brake torque cap, four wheels (inf: none)
    brake_balance_f: float  # [-] front share of brake torque
    drive_share_f: float = 0.0  # [-] front share of drive torque (0: rear-wheel drive)
    g: float = 9.81  # [m/s²] gravitational acceleration

    def __post_init__(self) -> None:
        for name in ("m", "l_f", "l_r", "t_f", "t_r", "R_w", "mu0", "mu_x_ratio", "F_z0"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"DynamicsParams.{name} must be finite and > 0, got {v!r}")
        for name in ("h_cg", "rho_air", "C_dA", "C_lA", "h_drag", "I_wf", "I_wr", "C_rr"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"DynamicsParams.{name} must be finite and >= 0, got {v!r}")
        for name in ("P_max", "eta_drive", "T_drive_max", "T_brake_max", "g"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"DynamicsParams.{name} must be > 0")
        for name in ("zeta_f", "aero_balance_f", "brake_balance_f", "drive_share_f"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"DynamicsParams.{name} must lie in [0, 1]")

    @property
    def L(self) -> float:
        """Wheelbase ``l_f + l_r`` [m]."""
        return self.l_f + self.l_r

    @property
    def m_rot(self) -> float:
        """Equivalent mass of the four spinning wheels, ``2 (I_wf + I_wr) / R_w²`` [kg]."""
        return 2.0 * (self.I_wf + self.I_wr) / (self.R_w * self.R_w)


def dynamics_params(params: VehicleParams | None = None) -> DynamicsParams:
    """θ_dyn of the simulator plant (``racing.sim.vehicle.VehicleParams``; defaults if None)."""
    if params is None:
        from racing.sim.vehicle import VehicleParams

        params = VehicleParams()
    p = params
    return DynamicsParams(
        m=p.m,
        l_f=p.l_f,
        l_r=p.l_r,
        h_cg=p.h_cg,
        t_f=p.t_f,
        t_r=p.t_r,
        zeta_f=p.zeta_f,
        rho_air=p.rho_air,
        C_dA=p.C_dA,
        C_lA=p.C_lA,
        aero_balance_f=p.aero_balance_f,
        h_drag=p.h_drag,
        R_w=p.R_w,
        I_wf=p.I_wf,
        I_wr=p.I_wr,
        C_rr=p.C_rr,
        mu0=p.mu0,
        mu_x_ratio=p.mu_x_ratio,
        F_z0=p.F_z0,
        p_D2=p.p_D2,
        P_max=p.P_max,
        eta_drive=p.eta_drive,
        T_drive_max=p.T_drive_max,
        T_brake_max=p.T_brake_max,
        brake_balance_f=p.brake_balance_f,
        drive_share_f=0.0,  # the plant drives the rear axle only
    )


# ---------------------------------------------------------------------------------------------
# The blocks of Algorithm alg_nominal_ggv
# ---------------------------------------------------------------------------------------------
def _aero(v_x: FloatArray, th: DynamicsParams) -> tuple[FloatArray, FloatArray]:
    """(F_drag, F_down) [N] at speed v_x [m/s]; drag signed with v_x."""
    q = 0.5 * th.rho_air * v_x * v_x
    return q * th.C_dA * np.sign(v_x), q * th.C_lA


def f_drag(v_x: npt.ArrayLike, theta: DynamicsParams) -> FloatArray:
    """a_drag = f_drag(v_x) = −F_drag / m [m/s²]: aerodynamic drag's share of a_x (≤ 0 forward).

    So ``a_x − a_drag`` is the acceleration the tires must produce. Rolling resistance is a
    moment at the wheels, not a contact force, and enters the torque limits instead.
    """
    v = np.asarray(v_x, dtype=np.float64)
    F_drag, _ = _aero(v, theta)
    return -F_drag / theta.m


def _driveline(v: FloatArray, th: DynamicsParams) -> tuple[FloatArray, FloatArray]:
    """(resisting force F_drag + C_rr F_z,tot [N], effective mass m + m_rot [kg])."""
    F_drag, F_down = _aero(v, th)
    return F_drag + th.C_rr * (th.m * th.g + F_down), np.full_like(v, th.m + th.m_rot)


def engine_limit(v_x: npt.ArrayLike, theta: DynamicsParams) -> FloatArray:
    """a_x,max^eng = Engine(v_x) [m/s²]: the a_x the drive torque and power can hold.

    ``T_d = min(T_drive_max, η P_max R_w / v_x)`` at the driven wheels against drag,
    rolling resistance and the wheels' spin inertia::

        a_x^eng = (T_d / R_w − F_drag − C_rr (m g + F_down)) / (m + m_rot)

    Negative beyond the top speed. Shape of ``v_x``.
    """
    v = np.asarray(v_x, dtype=np.float64)
    th = theta
    with np.errstate(divide="ignore"):
        F_power = np.where(v > 0.0, th.eta_drive * th.P_max / np.abs(v), np.inf)
    F_d = np.minimum(th.T_drive_max / th.R_w, F_power)
    F_res, m_eff = _driveline(v, th)
    return np.asarray((F_d - F_res) / m_eff, dtype=np.float64)


def brake_limit(v_x: npt.ArrayLike, theta: DynamicsParams) -> FloatArray:
    """a_x,max^brk(v_x) [m/s²], positive: the deceleration the brake torque cap allows.

    ``(T_brake_max / R_w + F_drag + C_rr (m g + F_down)) / (m + m_rot)``; the braking
    counterpart of :func:`engine_limit` (not in the paper's pseudo-code; see the module
    docstring). Shape of ``v_x``; inf without a cap.
    """
    v = np.asarray(v_x, dtype=np.float64)
    F_res, m_eff = _driveline(v, theta)
    return np.asarray((theta.T_brake_max / theta.R_w + F_res) / m_eff, dtype=np.float64)


@dataclass(frozen=True)
class TireForces:
    """Per-wheel contact forces, shape ``(..., 4)`` in the order fl, fr, rl, rr [N]."""

    F_x: FloatArray  # (..., 4) [N] longitudinal, wheel frame (≈ body frame, δ ≈ 0)
    F_y: FloatArray  # (..., 4) [N] lateral, left positive
    F_z: FloatArray  # (..., 4) [N] normal load, not clamped (< 0: wheel lifted)


def vehicle_dynamics(
    a_x_t: npt.ArrayLike, a_y: npt.ArrayLike, v_x: npt.ArrayLike, theta: DynamicsParams
) -> TireForces:
    """VehicleDynamics(a_x − a_drag, a_y; θ_dyn): quasi-static tire forces for a steady state.

    Args:
        a_x_t: tire-force acceleration ``a_x − a_drag`` [m/s²] (total longitudinal tire
            force over m), any shape broadcasting with ``a_y`` and ``v_x``.
        a_y: body lateral acceleration [m/s²], left positive.
        v_x: speed [m/s] (for downforce and drag).
        theta: θ_dyn.

    Loads (as the plant's ``wheel_loads``, with body ``a_x = a_x_t + a_drag``)::

        F_z,f = m g l_r/L + b_f F_down − (m a_x h_cg + F_drag h_drag)/L,  F_z,r likewise
        ΔF_f = ζ_f m a_y h_cg / t_f,  ΔF_r = (1 − ζ_f) m a_y h_cg / t_r   (a_y > 0 loads right)

    Forces: total F_X = m a_x_t, F_Y = m a_y. Laterally each axle takes its yaw-equilibrium
    share (front l_r/L, rear l_f/L). Longitudinally the net wheel torque
    ``T = R_w F_X + C_rr F_z,tot R_w + 2 (I_wf + I_wr) a_x / R_w`` is drive (T ≥ 0, front
    share ``drive_share_f``) or brake (T < 0, front share ``brake_balance_f``); the front
    axle's contact force is its torque less its rolling resistance and spin-up torque, the
    rear takes the rest. Within an axle forces split in proportion to the wheel loads.

    Returns:
        :class:`TireForces` with arrays of shape ``broadcast(a_x_t, a_y, v_x) + (4,)``.
    """
    th = theta
    ax_t = np.asarray(a_x_t, dtype=np.float64)
    ay = np.asarray(a_y, dtype=np.float64)
    v = np.asarray(v_x, dtype=np.float64)
    shape = np.broadcast_shapes(ax_t.shape, ay.shape, v.shape)
    ax_t, ay = np.broadcast_to(ax_t, shape), np.broadcast_to(ay, shape)
    L, m, R = th.L, th.m, th.R_w
    F_drag, F_down = _aero(v, th)  # shape of v: aero is cheap to keep unbroadcast
    a_x = ax_t - F_drag / m  # body acceleration
    pitch = (m * a_x * th.h_cg + F_drag * th.h_drag) / L
    Fz_f = m * th.g * th.l_r / L + th.aero_balance_f * F_down - pitch
    Fz_r = m * th.g * th.l_f / L + (1.0 - th.aero_balance_f) * F_down + pitch
    dF_f = th.zeta_f * m * ay * th.h_cg / th.t_f
    dF_r = (1.0 - th.zeta_f) * m * ay * th.h_cg / th.t_r
    F_z = np.stack((0.5 * Fz_f - dF_f, 0.5 * Fz_f + dF_f, 0.5 * Fz_r - dF_r, 0.5 * Fz_r + dF_r), -1)
    F_X = m * ax_t
    spin_f = 2.0 * th.I_wf * a_x / R
    spin_r = 2.0 * th.I_wr * a_x / R
    rr_f = th.C_rr * Fz_f * R
    rr_r = th.C_rr * Fz_r * R
    T_net = R * F_X + rr_f + rr_r + spin_f + spin_r  # drive − brake, all wheels [N m]
    share_f = np.where(T_net >= 0.0, th.drive_share_f, th.brake_balance_f)
    Fx_f = (share_f * T_net - rr_f - spin_f) / R
    Fx_r = F_X - Fx_f
    Fy_f = m * ay * th.l_r / L
    Fy_r = m * ay * th.l_f / L
    with np.errstate(divide="ignore", invalid="ignore"):
        s_f = F_z[..., :2] / Fz_f[..., None]
        s_r = F_z[..., 2:] / Fz_r[..., None]
    F_x = np.concatenate((s_f * Fx_f[..., None], s_r * Fx_r[..., None]), -1)
    F_y = np.concatenate((s_f * Fy_f[..., None], s_r * Fy_r[..., None]), -1)
    return TireForces(F_x=F_x, F_y=F_y, F_z=F_z)


def tire_limit(forces: TireForces, theta: DynamicsParams, mu_ref: float = 1.0) -> FloatArray:
    """TireLimit(F_x, F_y, F_z; μ_ref) per wheel, shape ``(..., 4)``; > 0 outside the ellipse.

    ``(F_x / D_x)² + (F_y / D_y)² − 1`` with ``D_y = μ_ref μ0 max(0, 1 + p_D2 (F_z − F_z0)
    / F_z0) F_z`` and ``D_x = mu_x_ratio D_y`` (the plant tire's combined-slip forces reach
    exactly this ellipse). A wheel without load or grip (``D_y ≤ 0``) gives +inf.
    """
    th = theta
    Fz = forces.F_z
    mu_y = mu_ref * th.mu0 * np.maximum(0.0, 1.0 + th.p_D2 * (Fz - th.F_z0) / th.F_z0)
    D_y = mu_y * Fz
    ok = (Fz > 0.0) & (D_y > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (forces.F_x / (th.mu_x_ratio * D_y)) ** 2 + (forces.F_y / D_y) ** 2 - 1.0
    return np.where(ok, u, np.inf)


# ---------------------------------------------------------------------------------------------
# Algorithm alg_nominal_ggv
# ---------------------------------------------------------------------------------------------
def _c_enclose(c_i: FloatArray) -> float:
    return float(np.max(c_i))


def _c_inscribe(c_i: FloatArray) -> float:
    return float(np.min(c_i))


def _c_median(c_i: FloatArray) -> float:
    return float(np.median(c_i))


C_RULES: dict[str, Callable[[FloatArray], float]] = {
    "enclose": _c_enclose,  # c(v) = max_i c_i − Δc: the super-ellipse reaches every point
    "inscribe": _c_inscribe,  # c(v) = min_i c_i − Δc: the super-ellipse stays inside them
    "median": _c_median,  # c(v) = median_i c_i − Δc: a typical point (not in the paper)
}


@dataclass(frozen=True)
class NominalSettings:
    """Settings of Algorithm alg_nominal_ggv beyond the speed and direction grids."""

    R_max: float = 60.0  # [m/s²] end of the radial search (R < R_max)
    c_min: float = 1.0  # [-] first exponent tried
    c_max: float = 5.0  # [-] last exponent tried
    dc: float = 0.05  # [-] exponent step Δc
    c_rule: str = "enclose"  # how the per-point exponents c_i make c(v): enclose|inscribe
    brake_clip: bool = True  # clip braking points at the brake-torque limit (beside Engine)
    a_min: float = 0.05  # [m/s²] floor on every limit (beyond top speed Engine(v) ≤ 0)

    def __post_init__(self) -> None:
        if self.c_rule not in C_RULES:
            raise ValueError(f"unknown c_rule {self.c_rule!r}; choose one of {sorted(C_RULES)}")
        if not (1.0 <= self.c_min < self.c_max and self.dc > 0.0):
            raise ValueError("need 1 <= c_min < c_max and dc > 0")
        if not (self.R_max > 0.0 and self.a_min > 0.0):
            raise ValueError("R_max and a_min must be > 0")


@dataclass(frozen=True)
class BoundaryPoints:
    """P_lim of Algorithm alg_nominal_ggv on the speed × direction grid ``(V, A)``.

    ``a_x, a_y`` are the recorded P_feasible (engine- and brake-clipped a_x); ``R`` the
    last radius that passed the tire check; ``recorded`` is False where a direction reached
    R_max without a tire limit (nothing recorded, values NaN). ``clipped`` marks points
    whose a_x the Engine or brake limit cut. ``c_i`` is the exponent the point asks for
    (the first grid c with the point strictly inside, minus Δc); NaN where none in
    [c_min, c_max] does (points on or outside the limits' rectangle).
    """

    speeds: FloatArray  # (V,) [m/s]
    theta: FloatArray  # (A,) [rad] direction, from +a_x towards +a_y, in [0, 2π)
    a_x: FloatArray  # (V, A) [m/s²]
    a_y: FloatArray  # (V, A) [m/s²]
    R: FloatArray  # (V, A) [m/s²]
    recorded: BoolArray  # (V, A)
    clipped: BoolArray  # (V, A)
    c_i: FloatArray  # (V, A) [-]

    @property
    def P_lim(self) -> FloatArray:
        """The recorded states as rows ``[a_x, a_y, v_x]``, shape (P, 3)."""
        v = np.broadcast_to(self.speeds[:, None], self.a_x.shape)
        k = self.recorded
        return np.stack((self.a_x[k], self.a_y[k], v[k]), -1)


@dataclass(frozen=True)
class NominalEnvelope:
    """Result of :func:`nominal_envelope`: E0 and what it was made from."""

    E0: EnvelopeGrid  # the nominal envelope on the speed grid
    points: BoundaryPoints  # P_lim
    a_drag: FloatArray  # (V,) [m/s²] f_drag(v_x)
    a_x_max_eng: FloatArray  # (V,) [m/s²] Engine(v_x)
    a_x_max_brk: FloatArray  # (V,) [m/s²] brake-torque limit (inf when not clipped)
    theta_dyn: DynamicsParams
    settings: NominalSettings = field(default_factory=NominalSettings)


def _radial_search(
    v: float,
    cos_t: FloatArray,
    sin_t: FloatArray,
    R: FloatArray,
    a_drag: float,
    theta: DynamicsParams,
    mu_ref: float,
) -> tuple[FloatArray, BoolArray]:
    """Last feasible radius per direction (A,) and whether a tire limit was met (A,)."""
    a_x = cos_t[:, None] * R[None, :]  # (A, N_R)
    a_y = sin_t[:, None] * R[None, :]
    forces = vehicle_dynamics(a_x - a_drag, a_y, v, theta)
    exceeded = np.any(tire_limit(forces, theta, mu_ref) > 0.0, axis=-1)  # (A, N_R)
    first = np.argmax(exceeded, axis=1)
    met = exceeded[np.arange(first.size), first] & (first > 0)
    R_last = np.where(met, R[np.maximum(first - 1, 0)], np.nan)
    return R_last, met


def nominal_envelope(
    theta: DynamicsParams | None = None,
    *,
    speeds: Sequence[float] | npt.ArrayLike = DEFAULT_SPEEDS,
    n_dir: int = 72,
    dR: float = 0.02,
    mu_ref: float = 1.0,
    settings: NominalSettings | None = None,
) -> NominalEnvelope:
    """E0(θ_dyn) by Algorithm alg_nominal_ggv (S4.3).

    Args:
        theta: θ_dyn (the plant's, :func:`dynamics_params`, if None).
        speeds: speed grid v_x [m/s], shape (V,), increasing, V ≥ 2.
        n_dir: number of directions A, evenly spaced from θ = 0; a multiple of 4 so that
            the axes (θ = 0, π/2, π, 3π/2) are among them.
        dR: radial step ΔR [m/s²]; limits come out at most ΔR below the tire limit.
        mu_ref: reference road friction μ_ref [-] the envelope is made for.
        settings: the rest (:class:`NominalSettings`).

    Returns:
        :class:`NominalEnvelope` with ``E0`` (an :class:`EnvelopeGrid` with ``mu_ref``) and
        the boundary points P_lim.

    Raises:
        ValueError: for bad arguments, or when an axis direction meets no tire limit below
            R_max (raise R_max).
    """
    th = theta if theta is not None else dynamics_params()
    st = settings or NominalSettings()
    v_grid = np.asarray(speeds, dtype=np.float64).reshape(-1)
    if n_dir < 4 or n_dir % 4:
        raise ValueError(f"n_dir must be a positive multiple of 4, got {n_dir}")
    if not (dR > 0.0 and dR < st.R_max):
        raise ValueError(f"need 0 < dR < R_max, got dR={dR}")
    if not (math.isfinite(mu_ref) and mu_ref > 0.0):
        raise ValueError(f"mu_ref must be finite and > 0, got {mu_ref}")
    if v_grid.size < 2 or np.any(np.diff(v_grid) <= 0) or np.any(v_grid < 0):
        raise ValueError("speeds must be >= 0, increasing, at least two")

    ang = np.arange(n_dir, dtype=np.float64) * (2.0 * math.pi / n_dir)
    cos_t, sin_t = np.cos(ang), np.sin(ang)
    cos_t[np.abs(cos_t) < 1e-12] = 0.0
    sin_t[np.abs(sin_t) < 1e-12] = 0.0
    R_grid = dR * np.arange(math.ceil(st.R_max / dR) + 1, dtype=np.float64)
    R_grid = R_grid[R_grid < st.R_max]  # R = 0, ΔR, ... while R < R_max
    i_acc, i_lat, i_dec, i_rgt = 0, n_dir // 4, n_dir // 2, 3 * n_dir // 4

    V, A = v_grid.size, n_dir
    a_drag = f_drag(v_grid, th)
    a_eng = engine_limit(v_grid, th)
    a_brk = brake_limit(v_grid, th) if st.brake_clip else np.full(V, np.inf)
    P_ax, P_ay, P_R = (np.full((V, A), np.nan) for _ in range(3))
    recorded = np.zeros((V, A), dtype=bool)
    clipped = np.zeros((V, A), dtype=bool)
    acc, dec, lat = np.zeros(V), np.zeros(V), np.zeros(V)
    for i, v in enumerate(v_grid):
        R_last, met = _radial_search(float(v), cos_t, sin_t, R_grid, float(a_drag[i]), th, mu_ref)
        ax_raw = R_last * cos_t
        ax = np.clip(ax_raw, -a_brk[i], a_eng[i])  # P_feasible = [min(a_x, a_eng), a_y, v]
        P_ax[i], P_ay[i], P_R[i] = ax, R_last * sin_t, R_last
        recorded[i] = met
        clipped[i] = met & (ax != ax_raw)
        if not (met[i_acc] and met[i_dec] and met[i_lat] and met[i_rgt]):
            raise ValueError(
                f"no tire limit below R_max={st.R_max} on an axis at v={v} m/s; raise R_max"
            )
        # the limits are the recorded points on the axes (the super-ellipse's intercepts)
        acc[i] = max(P_ax[i, i_acc], st.a_min)
        dec[i] = max(-P_ax[i, i_dec], st.a_min)
        lat[i] = max(min(P_ay[i, i_lat], -P_ay[i, i_rgt]), st.a_min)

    c_i, c = _fit_exponent(P_ax, P_ay, recorded, acc, dec, lat, st)
    E0 = EnvelopeGrid(
        speeds=v_grid, a_x_max_acc=acc, a_x_max_dec=dec, a_y_max=lat, c=c, mu_ref=float(mu_ref)
    )
    points = BoundaryPoints(
        speeds=v_grid,
        theta=ang,
        a_x=P_ax,
        a_y=P_ay,
        R=P_R,
        recorded=recorded,
        clipped=clipped,
        c_i=c_i,
    )
    return NominalEnvelope(
        E0=E0,
        points=points,
        a_drag=a_drag,
        a_x_max_eng=a_eng,
        a_x_max_brk=a_brk,
        theta_dyn=th,
        settings=st,
    )


def _fit_exponent(
    a_x: FloatArray,
    a_y: FloatArray,
    recorded: BoolArray,
    acc: FloatArray,
    dec: FloatArray,
    lat: FloatArray,
    st: NominalSettings,
) -> tuple[FloatArray, FloatArray]:
    """The exponent loop of Algorithm alg_nominal_ggv: per-point c_i (V, A) and c(v) (V,).

    For each point, c runs c_min, c_min + Δc, ... ≤ c_max; at the first c with
    ``(|a_x| / a_x,max)^c + (|a_y| / a_y,max)^c < 1`` the point's value is c_i = c − Δc
    (the last exponent whose super-ellipse does not yet hold the point strictly inside).
    Points that no c in the range puts inside (on the axes, on a clipped flat, outside the
    limits' rectangle) leave c(v) alone, as in the pseudo-code. ``c_rule`` combines the
    c_i of one speed; the result is clipped to [c_min, c_max] (c_max if no point sets it).
    """
    n_c = math.floor((st.c_max - st.c_min) / st.dc + 1e-9) + 1
    c_grid = st.c_min + st.dc * np.arange(n_c)  # (C,)
    ax_max = np.where(a_x >= 0.0, acc[:, None], dec[:, None])
    with np.errstate(invalid="ignore"):
        rx = np.abs(a_x) / ax_max
        ry = np.abs(a_y) / lat[:, None]
    s = rx[..., None] ** c_grid + ry[..., None] ** c_grid  # (V, A, C)
    inside = (s < 1.0) & recorded[..., None]
    any_in: BoolArray = np.asarray(inside.any(axis=-1))
    c_i = np.where(any_in, c_grid[np.argmax(inside, axis=-1)] - st.dc, np.nan)
    rule = C_RULES[st.c_rule]
    c = np.empty(a_x.shape[0])
    for i in range(c.size):
        vals = c_i[i][any_in[i]]
        c[i] = rule(vals) if vals.size else st.c_max
    return c_i, np.clip(c, st.c_min, st.c_max)


# ---------------------------------------------------------------------------------------------
# Online scaling: ρ_a (eq. supp_adaptive_factor) and E_t (eq. supp_online_envelope)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TireTemperatureWindow:
    """ψ(T̄), the world model's tire-temperature attenuation of eq. supp_adaptive_factor.

    ``ψ(T̄) = max(psi_min, 1 − k_psi d²)`` with ``d`` the distance of T̄ from the optimum
    window ``[T_lo_c, T_hi_c]`` (0 inside it): 1 in the window, falling quadratically on
    both sides to a floor. Defaults follow the plant's ``grip_temperature_factor``
    (T_opt = 90 °C, ``1 − 4e-5 (T − 90)²``, floor 0.6) with a ±5 °C flat top: from 40 to
    140 °C ψ lies between 0.0013 below and 0.005 above the plant's factor.
    """

    T_lo_c: float = 85.0  # [°C] lower edge of the optimum window
    T_hi_c: float = 95.0  # [°C] upper edge of the optimum window
    k_psi: float = 5.0e-5  # [1/°C²] curvature outside the window
    psi_min: float = 0.6  # [-] floor (a very cold or very hot tire keeps this much grip)

    def __post_init__(self) -> None:
        if not (self.T_lo_c <= self.T_hi_c and self.k_psi >= 0.0 and 0.0 < self.psi_min <= 1.0):
            raise ValueError("need T_lo_c <= T_hi_c, k_psi >= 0 and 0 < psi_min <= 1")

    def __call__(self, T_bar_c: float) -> float:
        """ψ at the mean tire temperature ``T_bar_c`` [°C]."""
        d = max(self.T_lo_c - T_bar_c, 0.0, T_bar_c - self.T_hi_c)
        return max(self.psi_min, 1.0 - self.k_psi * d * d)


@dataclass(frozen=True)
class AdaptiveFactor:
    """ρ_a(w_t) of eq. supp_adaptive_factor and its three parts (their product is rho_a)."""

    rho_a: float  # [-] (μ_t / μ_ref) ψ(T̄) exp(−λ_wm ε)
    mu_ratio: float  # [-] μ_t / μ_ref
    psi: float  # [-] ψ(T̄)
    wm_factor: float  # [-] exp(−λ_wm ε_ego^wm)
    mu: float  # [-] μ_t
    T_bar_c: float  # [°C] mean tire temperature
    eps_wm: float  # [-] ε_ego^wm


def adaptive_factor(
    mu: float,
    mu_ref: float,
    tire_temps_c: npt.ArrayLike,
    eps_wm: float,
    *,
    lambda_wm: float,
    psi: Callable[[float], float] | None = None,
) -> AdaptiveFactor:
    """ρ_a(w_t) = (μ_t / μ_ref) ψ((T_fl + T_fr + T_rl + T_rr) / 4) exp(−λ_wm ε_ego^wm).

    Args:
        mu: friction estimate μ_t [-], > 0.
        mu_ref: reference friction μ_ref of E0 [-], > 0.
        tire_temps_c: tire temperatures (4,) fl, fr, rl, rr [°C].
        eps_wm: ego world-model prediction error ε_ego^wm (≥ 0, the unit λ_wm expects).
        lambda_wm: sensitivity λ_wm to that error (≥ 0, 1 / unit of ε).
        psi: ψ(T̄) (:class:`TireTemperatureWindow` defaults if None).
    """
    T = np.asarray(tire_temps_c, dtype=np.float64).reshape(-1)
    if T.shape != (4,) or not np.all(np.isfinite(T)):
        raise ValueError(f"tire_temps_c must be four finite temperatures, got shape {T.shape}")
    for name, val in (("mu", mu), ("mu_ref", mu_ref)):
        if not (math.isfinite(val) and val > 0.0):
            raise ValueError(f"{name} must be finite and > 0, got {val}")
    if not (math.isfinite(eps_wm) and eps_wm >= 0.0 and math.isfinite(lambda_wm)):
        raise ValueError("eps_wm must be finite and >= 0, lambda_wm finite")
    if lambda_wm < 0.0:
        raise ValueError("lambda_wm must be >= 0")
    T_bar = float(np.mean(T))
    psi_T = float((psi or TireTemperatureWindow())(T_bar))
    mu_ratio = float(mu) / float(mu_ref)
    wm = math.exp(-float(lambda_wm) * float(eps_wm))
    return AdaptiveFactor(
        rho_a=mu_ratio * psi_T * wm,
        mu_ratio=mu_ratio,
        psi=psi_T,
        wm_factor=wm,
        mu=float(mu),
        T_bar_c=T_bar,
        eps_wm=float(eps_wm),
    )


def rho_a(
    mu: float,
    mu_ref: float,
    tire_temps_c: npt.ArrayLike,
    eps_wm: float,
    *,
    lambda_wm: float,
    psi: Callable[[float], float] | None = None,
) -> float:
    """ρ_a of eq. supp_adaptive_factor as a number; see :func:`adaptive_factor`."""
    return adaptive_factor(mu, mu_ref, tire_temps_c, eps_wm, lambda_wm=lambda_wm, psi=psi).rho_a


def online_envelope(
    E0: EnvelopeGrid,
    factor: AdaptiveFactor | None = None,
    *,
    rho_e: tuple[float, float, float] = (1.0, 1.0, 1.0),
    mode_scale: float = 1.0,
) -> Envelope:
    """E_t = ρ_a(w_t) ρ_e ⊙ E0 (eq. supp_online_envelope) as an :class:`Envelope`.

    ρ_a (all factors 1 if ``factor`` is None) scales the three limits, ρ_e = (dec, acc,
    lateral) each its own (eq. supp_exploration_action order), ``mode_scale`` is the
    Degradation contraction (S9.4); the exponent c is not scaled. The informative fields
    (μ_t, ψ, T̄, ε) are filled from ``factor``.
    """
    if factor is None:
        return Envelope(E0, rho_e=rho_e, mode_scale=mode_scale, mu=E0.mu_ref)
    return Envelope(
        E0,
        rho_a=factor.rho_a,
        rho_e=rho_e,
        mode_scale=mode_scale,
        mu=factor.mu,
        psi_temp=factor.psi,
        tire_temp_c=factor.T_bar_c,
        eps_wm=factor.eps_wm,
    )


#: the exponent rule the planner and the controller use (docs/envelope.md: the paper's
#: ``enclose`` reading jumps between speeds and over-reaches in trail braking on this car)
CAR_C_RULE = "median"


@functools.lru_cache(maxsize=8)
def car_envelope(mu_ref: float = 1.0, c_rule: str = CAR_C_RULE) -> Envelope:
    """E0 of the simulated A2RL car (θ_dyn from its parameters), cached per process.

    What the planner, controller and world-model server use until a learned θ_dyn exists.
    """
    nom = nominal_envelope(mu_ref=mu_ref, settings=NominalSettings(c_rule=c_rule))
    return online_envelope(nom.E0)


# ---------------------------------------------------------------------------------------------
# Command line: E0 against the plant
# ---------------------------------------------------------------------------------------------
def _super_ellipse_radius(env: Envelope, v: float, phi: FloatArray) -> FloatArray:
    """Radius [m/s²] of E_t's boundary at speed v in directions phi (from +a_x to +a_y)."""
    a_acc, a_dec, a_y, c = env.limits_at(v)
    cs, sn = np.abs(np.cos(phi)), np.abs(np.sin(phi))
    ax_lim = np.where(np.cos(phi) >= 0.0, a_acc, a_dec)
    return np.asarray(((cs / ax_lim) ** c + (sn / a_y) ** c) ** (-1.0 / c), dtype=np.float64)


def _rule_c(nom: NominalEnvelope) -> dict[str, FloatArray]:
    """c(v) of every exponent rule on the same boundary points."""
    P, g = nom.points, nom.E0
    out = {}
    for rule in C_RULES:
        st = replace(nom.settings, c_rule=rule)
        out[rule] = _fit_exponent(
            P.a_x, P.a_y, P.recorded, g.a_x_max_acc, g.a_x_max_dec, g.a_y_max, st
        )[1]
    return out


def _comparison_tables(nom: NominalEnvelope, plant: GGVEnvelope) -> str:
    """Markdown: E0 vs the plant per speed; c and radial reach per exponent rule."""
    g = nom.E0
    rows = [
        "| v [m/s] | a_x,max^acc E0 / plant | a_x,max^dec E0 / plant | a_y,max E0 / plant "
        f"| c E0 ({nom.settings.c_rule}) / plant least squares |",
        "|---|---|---|---|---|",
    ]
    idx = [int(np.argmin(np.abs(g.speeds - v))) for v in plant.speeds]
    for j, (v, i) in enumerate(zip(plant.speeds, idx, strict=True)):
        rows.append(
            f"| {v:.0f} | {g.a_x_max_acc[i]:.2f} / {plant.a_x_acc_max[j]:.2f} "
            f"| {g.a_x_max_dec[i]:.2f} / {plant.a_x_dec_max[j]:.2f} "
            f"| {g.a_y_max[i]:.2f} / {plant.a_y_max[j]:.2f} "
            f"| {g.c[i]:.2f} / {plant.c[j]:.2f} |"
        )
    rules = _rule_c(nom)
    rows += [
        "",
        "| v [m/s] | "
        + " | ".join(f"{r}: c, reach min–max" for r in rules)
        + " | plant least-squares c |",
        "|---|" + "---|" * (len(rules) + 1),
    ]
    r_plant = np.hypot(plant.ax, plant.ay)
    for j, (v, i) in enumerate(zip(plant.speeds, idx, strict=True)):
        cells = []
        for c in rules.values():
            env = Envelope(EnvelopeGrid(g.speeds, g.a_x_max_acc, g.a_x_max_dec, g.a_y_max, c))
            q = _super_ellipse_radius(env, float(v), plant.angles) / r_plant[j]
            cells.append(f"{c[i]:.2f}, {q.min():.2f}–{q.max():.2f}")
        rows.append(f"| {v:.0f} | " + " | ".join(cells) + f" | {plant.c[j]:.2f} |")
    return "\n".join(rows)


def _plot(nom: NominalEnvelope, plant: GGVEnvelope, out: str, show: Sequence[float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = nom.E0
    env = Envelope(g)
    fig, (ax0, ax1, ax2) = plt.subplots(
        1, 3, figsize=(15, 6.0), gridspec_kw={"width_ratios": [1.25, 1.0, 0.75]}
    )
    cmap = plt.get_cmap("viridis")
    phi = np.linspace(0.0, 2.0 * math.pi, 721)
    for k, v in enumerate(show):
        col = cmap(0.9 * k / max(len(show) - 1, 1))
        r = _super_ellipse_radius(env, v, phi)
        c = float(env.limits(v).c)
        ax0.plot(
            r * np.sin(phi), r * np.cos(phi), color=col, lw=2.0, label=f"E0 {v:.0f} m/s, c={c:.2f}"
        )
        j = int(np.argmin(np.abs(plant.speeds - v)))
        if abs(plant.speeds[j] - v) < 1e-6:
            ax0.plot(
                np.append(plant.ay[j], plant.ay[j, 0]),
                np.append(plant.ax[j], plant.ax[j, 0]),
                color=col,
                ls="--",
                lw=1.0,
            )
        i = int(np.argmin(np.abs(nom.points.speeds - v)))
        rec = nom.points.recorded[i]
        ax0.plot(nom.points.a_y[i, rec], nom.points.a_x[i, rec], "o", color=col, ms=2.5, zorder=5)
    ax0.plot([], [], "k--", lw=1.0, label="plant ggv_envelope")
    ax0.plot([], [], "ko", ms=2.5, label="P_lim (Alg. alg_nominal_ggv)")
    ax0.set_xlabel("a_y [m/s²] (left +)")
    ax0.set_ylabel("a_x [m/s²]")
    ax0.set_aspect("equal")
    ax0.grid(True, alpha=0.3)
    ax0.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    ax0.set_title(f"E0 ({nom.settings.c_rule}) vs plant, μ_ref={g.mu_ref:g}, T_opt")
    for y0, yp, lab, mk in (
        (g.a_y_max, plant.a_y_max, "a_y,max", "o"),
        (g.a_x_max_dec, plant.a_x_dec_max, "a_x,max^dec", "s"),
        (g.a_x_max_acc, plant.a_x_acc_max, "a_x,max^acc", "^"),
    ):
        (line,) = ax1.plot(g.speeds, y0, "-", lw=2.0, label=f"E0 {lab}")
        ax1.plot(plant.speeds, yp, mk, color=line.get_color(), mfc="none", label=f"plant {lab}")
    ax1.plot(g.speeds, nom.a_x_max_eng, ":", color="grey", lw=1.2, label="Engine(v)")
    ax1.plot(g.speeds, nom.a_x_max_brk, "-.", color="grey", lw=1.0, label="brake-torque limit")
    ax1.set_ylim(0.0, 1.12 * float(np.max(g.a_x_max_dec)))
    ax1.set_xlabel("speed v_x [m/s]")
    ax1.set_ylabel("[m/s²]")
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3)
    ax1.set_title("pure-direction limits vs speed")
    for rule, c_v in _rule_c(nom).items():
        ax2.plot(g.speeds, c_v, "-", lw=2.0 if rule == nom.settings.c_rule else 1.2, label=rule)
    ax2.plot(plant.speeds, plant.c, "ko", mfc="none", label="plant least squares")
    ax2.set_xlabel("speed v_x [m/s]")
    ax2.set_ylabel("super-ellipse exponent c [-]")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    ax2.set_title("exponent c(v) by rule")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m racing.world_model.nominal [--plot PNG] [--c-rule enclose|inscribe]``."""
    ap = argparse.ArgumentParser(prog="python -m racing.world_model.nominal", description=__doc__)
    ap.add_argument("--plot", default=None, help="write the E0-vs-plant figure here (png)")
    ap.add_argument("--c-rule", default="enclose", choices=sorted(C_RULES), help="exponent rule")
    ap.add_argument("--mu-ref", type=float, default=1.0, help="reference friction [-]")
    args = ap.parse_args(argv)
    from racing.sim.ggv import ggv_envelope

    nom = nominal_envelope(mu_ref=args.mu_ref, settings=NominalSettings(c_rule=args.c_rule))
    plant = ggv_envelope(speeds=np.arange(10.0, 71.0, 10.0), mu=args.mu_ref)
    lines = [_comparison_tables(nom, plant)]
    if args.plot:
        _plot(nom, plant, args.plot, (10.0, 30.0, 50.0, 70.0))
        lines.append(f"wrote {args.plot}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
