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

θ_dyn comes from :mod:`racing.vehicle.fit`; the online scaling E_t = ρ_a ρ_e ⊙ E0 is
:mod:`racing.vehicle.adaptive`. ``python -m benchmarks.envelope --plot
docs/img/envelope_e0.png`` draws E0 against the plant's quasi-steady envelope
(``racing.sim.ggv``) and prints the comparison table.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from racing.vehicle.envelope import EnvelopeGrid
from racing.vehicle.fit import DynamicsParams, dynamics_params

__all__ = [
    "C_RULES",
    "DEFAULT_SPEEDS",
    "BoundaryPoints",
    "NominalEnvelope",
    "NominalSettings",
    "TireForces",
    "brake_limit",
    "engine_limit",
    "f_drag",
    "fit_exponent",
    "nominal_envelope",
    "tire_limit",
    "vehicle_dynamics",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

DEFAULT_SPEEDS: tuple[float, ...] = tuple(5.0 * k for k in range(15))  # [m/s] 0, 5, ..., 70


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

    c_i, c = fit_exponent(P_ax, P_ay, recorded, acc, dec, lat, st)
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


def fit_exponent(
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
