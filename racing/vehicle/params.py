"""The car's parameters and its quasi-static wheel loads (A2RL-class single-seater).

:class:`VehicleParams` is the one description of the car: the simulator's plant
(:mod:`racing.sim.vehicle`) steps it, the single-track fit (:mod:`racing.vehicle.single_track`)
and θ_dyn (:mod:`racing.vehicle.fit`) are read from it. All SI units, temperatures in °C;
frames and signs per ``docs/conventions.md``; tuning and measured limits in
``docs/simulator.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from racing.vehicle.tire import mf_B_from_peak

__all__ = ["G", "VehicleParams", "Wheel4", "wheel_loads"]

G = 9.81  # [m/s²] gravitational acceleration

Wheel4 = tuple[float, float, float, float]


# fmt: off
_POSITIVE_FIELDS: tuple[str, ...] = (  # VehicleParams fields that must be > 0
    "m", "I_z", "l_f", "l_r", "h_cg", "t_f", "t_r", "tau_lt", "rho_air",
    "R_w", "I_wf", "I_wr", "mu0", "mu_x_ratio", "F_z0", "s_x_peak", "alpha_peak", "v_eps",
    "v_eps_alpha", "C_th", "P_max", "eta_drive", "T_drive_max", "tau_drive", "T_brake_max",
    "tau_brake", "v_stop",
    "delta_max", "delta_rate_max", "tau_delta", "dt",
)
# fmt: on


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Parameters of the plant; defaults are an A2RL-class single-seater (Dallara SF23-like).

    Tuned so that, at mu_road = 1 and optimum tire temperature: top speed ~70 m/s on flat
    ground, peak lateral ~26 m/s² at 60 m/s, ~1 g acceleration at mid speed and ~3 g braking
    at 70 m/s (paper, main text). Measured values are in ``docs/simulator.md``.
    """

    # --- mass and geometry ---
    m: float = 760.0  # [kg] total mass (≈690 kg car + autonomy kit and fluids)
    I_z: float = 1000.0  # [kg m²] yaw moment of inertia about the CG
    l_f: float = 1.65  # [m] CG to front axle (45 % static front weight)
    l_r: float = 1.35  # [m] CG to rear axle (wheelbase 3.0 m)
    h_cg: float = 0.30  # [m] CG height above ground
    t_f: float = 1.56  # [m] front track width
    t_r: float = 1.52  # [m] rear track width
    zeta_f: float = 0.55  # [-] front share of lateral load transfer (roll-stiffness split)
    tau_lt: float = 0.05  # [s] first-order lag of load transfer (pitch / roll response)
    # --- aerodynamics ---
    rho_air: float = 1.2  # [kg/m³] air density
    C_dA: float = 1.78  # [m²] drag area
    C_lA: float = 3.30  # [m²] downforce (negative lift) area
    aero_balance_f: float = 0.45  # [-] front share of downforce
    h_drag: float = 0.45  # [m] height of the drag centre of pressure above ground
    # --- wheels and tires ---
    R_w: float = 0.33  # [m] effective rolling radius, all four wheels
    I_wf: float = 1.2  # [kg m²] spin inertia of one front wheel and tire
    I_wr: float = 1.8  # [kg m²] spin inertia of one rear wheel, tire and driveline share
    C_rr: float = 0.012  # [-] rolling resistance, moment C_rr F_z R_w on each wheel
    mu0: float = 1.65  # [-] peak friction at F_z0, T_opt, mu_road = 1 (lateral)
    mu_x_ratio: float = 1.0  # [-] longitudinal / lateral peak friction
    F_z0: float = 3000.0  # [N] nominal tire load of the load sensitivity
    p_D2: float = -0.12  # [-] load sensitivity, mu = mu0 (1 + p_D2 (F_z - F_z0) / F_z0)
    s_x_peak: float = 0.10  # [-] slip ratio at the pure-slip peak of F_x
    alpha_peak: float = 0.10  # [rad] slip angle at the pure-slip peak of F_y (5.7°)
    C_x: float = 1.50  # [-] Magic Formula shape factor, longitudinal (slide/peak 0.71)
    E_x: float = 0.0  # [-] Magic Formula curvature factor, longitudinal
    C_y: float = 1.35  # [-] Magic Formula shape factor, lateral (slide/peak 0.85)
    E_y: float = -0.5  # [-] Magic Formula curvature factor, lateral
    v_eps: float = 1.0  # [m/s] floor of the slip-ratio denominator (standstill)
    v_eps_alpha: float = 2.0  # [m/s] floor of the slip-angle denominator (standstill)
    # --- tire temperature ---
    T_opt_c: float = 90.0  # [°C] optimum tire temperature (grip factor 1)
    k_T: float = 4.0e-5  # [1/°C²] grip loss, f_T = 1 - k_T (T - T_opt)²  (0.9 at 40 °C)
    f_T_min: float = 0.6  # [-] floor of the temperature grip factor
    T_amb_c: float = 25.0  # [°C] ambient (air and track) temperature
    T_init_c: float = 80.0  # [°C] tire temperature on reset (blankets)
    C_th: float = 4000.0  # [J/°C] lumped heat capacity of one tire's working layer
    q_slip: float = 0.35  # [-] share of the slip power F·v_slip that heats the tire
    q_roll: float = 0.5  # [-] share of the rolling-resistance power that heats the tire
    h_th0: float = 5.0  # [W/°C] convective cooling at standstill
    h_th1: float = 0.5  # [W/°C per m/s] growth of cooling with speed
    # --- powertrain and brakes ---
    P_max: float = 420e3  # [W] peak engine / motor power
    eta_drive: float = 0.92  # [-] driveline efficiency, wheel power = eta_drive P
    T_drive_max: float = 3000.0  # [N m] rear-axle torque cap (gear-free traction limit)
    tau_drive: float = 0.03  # [s] first-order lag of drive torque
    k_lsd: float = 50.0  # [N m s/rad] viscous limited-slip coupling of the rear wheels
    T_brake_max: float = 6450.0  # [N m] total brake torque, four wheels
    brake_balance_f: float = 0.60  # [-] front share of brake torque
    tau_brake: float = 0.04  # [s] first-order lag of brake torque
    ff_resistances: bool = True  # a_x -> torque map adds estimated drag + rolling resistance
    v_stop: float = 0.5  # [m/s] below this the resistance estimate fades to 0 (no creep)
    # --- steering and actuation ---
    delta_max: float = 0.35  # [rad] road-wheel angle limit
    delta_rate_max: float = 0.7  # [rad/s] road-wheel angle rate limit
    tau_delta: float = 0.05  # [s] first-order lag of the steering actuator
    delay_steps: int = 8  # [steps] pure delay on both commands (20 ms at 400 Hz)
    abs_slip: float = 0.12  # [-] brake slip above which a wheel's brake torque is released (ABS)
    tc_slip: float = 0.15  # [-] drive slip above which the drive torque is cut (traction control)
    slip_ctrl_release: float = 30.0  # [1/s] how fast ABS/TC cut torque while a wheel slips
    slip_ctrl_recover: float = 8.0  # [1/s] how fast they give it back
    slip_ctrl: bool = True  # brake-by-wire ABS and traction control on
    # --- integration ---
    dt: float = 0.0025  # [s] physics step (400 Hz)

    def __post_init__(self) -> None:
        for name in _POSITIVE_FIELDS:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"VehicleParams.{name} must be finite and > 0, got {value!r}")
        for name in ("zeta_f", "aero_balance_f", "brake_balance_f", "q_slip", "q_roll"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"VehicleParams.{name} must lie in [0, 1]")
        if not isinstance(self.delay_steps, int) or self.delay_steps < 0:
            raise ValueError("VehicleParams.delay_steps must be an int >= 0")
        if self.dt > 1.0 / 200.0:
            raise ValueError("VehicleParams.dt must be <= 1/200 s (physics >= 200 Hz)")
        mf_B_from_peak(self.C_x, self.E_x, self.s_x_peak)  # validates C, E
        mf_B_from_peak(self.C_y, self.E_y, self.alpha_peak)

    @property
    def L(self) -> float:
        """Wheelbase ``l_f + l_r`` [m]."""
        return self.l_f + self.l_r


def wheel_loads(p: VehicleParams, vx: float, a_x: float, a_y: float) -> Wheel4:
    """Quasi-static normal loads ``(F_z_fl, F_z_fr, F_z_rl, F_z_rr)`` [N], not clamped at 0.

    Static weight split, downforce ``0.5 rho C_lA vx²`` split by ``aero_balance_f``, pitch
    transfer ``(m a_x h_cg + F_drag h_drag) / L`` and roll transfer split by ``zeta_f``::

        F_z,f = m g l_r/L + b_f F_down - (m a_x h_cg + F_drag h_drag)/L
        F_z,r = m g l_f/L + (1-b_f) F_down + (m a_x h_cg + F_drag h_drag)/L
        dF_f = zeta_f m a_y h_cg / t_f,   dF_r = (1-zeta_f) m a_y h_cg / t_r
        F_z,fl = F_z,f/2 - dF_f,  F_z,fr = F_z,f/2 + dF_f   (a_y > 0 loads the right side)

    Args:
        p: parameters.
        vx: body longitudinal speed [m/s].
        a_x, a_y: body accelerations [m/s²] (``a_x = vx_dot - vy r``, ``a_y = vy_dot + vx r``).
    """
    L = p.l_f + p.l_r
    q = 0.5 * p.rho_air * vx * vx
    F_down = q * p.C_lA
    F_drag = q * p.C_dA * (1.0 if vx >= 0.0 else -1.0)
    pitch = (p.m * a_x * p.h_cg + F_drag * p.h_drag) / L
    Fz_f = p.m * G * p.l_r / L + p.aero_balance_f * F_down - pitch
    Fz_r = p.m * G * p.l_f / L + (1.0 - p.aero_balance_f) * F_down + pitch
    dF_f = p.zeta_f * p.m * a_y * p.h_cg / p.t_f
    dF_r = (1.0 - p.zeta_f) * p.m * a_y * p.h_cg / p.t_r
    return (0.5 * Fz_f - dF_f, 0.5 * Fz_f + dF_f, 0.5 * Fz_r - dF_r, 0.5 * Fz_r + dF_r)
