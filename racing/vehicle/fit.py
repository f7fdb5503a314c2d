"""θ_dyn: the car's identified dynamics parameters, as the envelope and the world model use them.

Two readings of the same car (:class:`racing.vehicle.VehicleParams`):

* :class:`DynamicsParams` / :func:`dynamics_params`: the quasi-static parameters that
  Algorithm alg_nominal_ggv (S4.3, :mod:`racing.vehicle.nominal`) makes E0 from.
* :func:`plant_nominal`: the nominal θ_dyn of the learned ego model's single-track backbone
  (S4.1, :mod:`racing.world_model.dynamics`): the single-track fit at v_x = 0, its axle peak
  forces, and the load growth with speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from racing.vehicle.params import VehicleParams
from racing.vehicle.single_track import SingleTrackParams, single_track_fit

__all__ = ["DynamicsParams", "dynamics_params", "plant_nominal"]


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
    """θ_dyn of the car (:class:`racing.vehicle.VehicleParams`; defaults if None)."""
    p = params if params is not None else VehicleParams()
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


def plant_nominal(
    vx: float, vehicle: VehicleParams | None = None
) -> tuple[SingleTrackParams, tuple[float, float], tuple[float, float]]:
    """Nominal θ_dyn from the plant: the single-track fit at v_x = 0, its peak forces
    ``(F_yf_max, F_yr_max)`` [N], and the load growth ``(k_f, k_r)``,
    k_i = (C_i(vx) / C_i(0) − 1) / vx² [s²/m²], of the fit at ``vx`` [m/s]."""
    f0 = single_track_fit(vehicle, vx=0.0)
    f1 = single_track_fit(vehicle, vx=vx)
    nominal = SingleTrackParams(m=f0.m, I_z=f0.I_z, l_f=f0.l_f, l_r=f0.l_r, C_f=f0.C_f, C_r=f0.C_r)
    aero = ((f1.C_f / f0.C_f - 1.0) / vx**2, (f1.C_r / f0.C_r - 1.0) / vx**2)
    return nominal, (f0.F_yf_max, f0.F_yr_max), aero
