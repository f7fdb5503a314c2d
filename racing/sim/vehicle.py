"""The simulator's car plant: a double-track (four-wheel) model of an A2RL-class single-seater.

Higher fidelity than the controller's single-track model (S6.1), so that the world model's
learned residual (S4) has something real to learn. Pure Python floats in the hot path (one
car, one core: a physics step costs a few tens of µs); numpy only at the edges.

State ``x`` (``N_X = 19``, all SI, temperatures in °C; layout as ``STATE_NAMES``)::

    x0  = X          world x of the CG [m]
    x1  = Y          world y of the CG [m]
    x2  = psi        heading, world +x to body +x, CCW, wrapped to (-pi, pi] [rad]
    x3  = vx         body longitudinal velocity [m/s]
    x4  = vy         body lateral velocity (left +) [m/s]
    x5  = r          yaw rate [rad/s]
    x6  = omega_fl   wheel spin rates, fl fr rl rr [rad/s]
    x7  = omega_fr
    x8  = omega_rl
    x9  = omega_rr
    x10 = delta      actual front road-wheel angle [rad]
    x11 = T_fl       tire temperatures, fl fr rl rr [°C]
    x12 = T_fr
    x13 = T_rl
    x14 = T_rr
    x15 = T_drive    lagged drive torque request, rear axle total [N m]
    x16 = T_brake    lagged brake torque request, four wheels total [N m]
    x17 = a_x_lt     lagged body a_x used for load transfer [m/s²]
    x18 = a_y_lt     lagged body a_y used for load transfer [m/s²]

Besides ``x`` the plant holds the actuation delay line: ``delay_steps`` pending commands
(``Vehicle.pending_commands``, shape ``(delay_steps, 2)``).

Input ``u = [a_x_cmd, delta_cmd]``: desired longitudinal acceleration [m/s²] (the controller's
``a_x`` of S6.1) and front road-wheel angle [rad]. The plant maps ``a_x_cmd`` to drive or brake
torque with a simple inverse (mass, estimated drag and rolling resistance); what that inverse
misses (wheel inertia, slip, power and brake limits, lag) is the residual the world model learns.

One :meth:`Vehicle.step` advances ``dt`` (default 1/400 s), in this order:
delay line -> steering lag and rate limit -> torque requests and their lags -> power limit ->
quasi-static loads (from the lagged accelerations) -> per-tire slips, combined-slip forces and
temperatures -> body (semi-implicit Euler) -> wheel spin (linearly implicit, brake and rolling
resistance as Coulomb friction that cannot reverse a wheel) -> load-transfer lags.
Equations and tuning: ``docs/simulator.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from racing.geometry import wrap_angle
from racing.vehicle.params import G, VehicleParams, Wheel4, wheel_loads
from racing.vehicle.tire import (
    combined_slip_forces,
    load_sensitive_mu,
    mf_B_from_peak,
)

__all__ = ["N_X", "STATE_NAMES", "Vehicle", "VehicleStepResult"]

STATE_NAMES: tuple[str, ...] = (
    "X",
    "Y",
    "psi",
    "vx",
    "vy",
    "r",
    "omega_fl",
    "omega_fr",
    "omega_rl",
    "omega_rr",
    "delta",
    "T_fl",
    "T_fr",
    "T_rl",
    "T_rr",
    "T_drive",
    "T_brake",
    "a_x_lt",
    "a_y_lt",
)
N_X = len(STATE_NAMES)


@dataclass(slots=True)
class VehicleStepResult:
    """What one physics step produced; per-wheel tuples are ordered fl, fr, rl, rr.

    Pose and velocities are at the end of the step (time ``t``); accelerations, slips, loads
    and forces are those that acted during the step. Tire forces are in the wheel frame
    (x along the wheel heading, y to its left). ``s_x`` and ``alpha`` are the inputs of
    ``eta_tire`` (S3.2, eq. supp_tire_limit_utilization). Treat as read-only (not frozen
    only because a frozen 26-field dataclass costs 4 µs more per physics step).
    """

    t: float  # [s] simulated time at the end of the step
    X: float  # [m] world x of the CG
    Y: float  # [m] world y of the CG
    psi: float  # [rad] heading, (-pi, pi]
    vx: float  # [m/s] body longitudinal velocity
    vy: float  # [m/s] body lateral velocity
    r: float  # [rad/s] yaw rate
    a_x: float  # [m/s²] true body longitudinal acceleration (vx_dot - vy r)
    a_y: float  # [m/s²] true body lateral acceleration (vy_dot + vx r)
    delta: float  # [rad] actual road-wheel angle
    a_x_cmd: float  # [m/s²] longitudinal command applied this step (after the delay)
    delta_cmd: float  # [rad] steering command applied this step (after delay and clip)
    omega: Wheel4  # [rad/s] wheel spin rates
    s_x: Wheel4  # [-] slip ratios
    alpha: Wheel4  # [rad] slip angles
    F_z: Wheel4  # [N] normal loads
    F_x: Wheel4  # [N] longitudinal tire forces (wheel frame)
    F_y: Wheel4  # [N] lateral tire forces (wheel frame)
    T_tire_c: Wheel4  # [°C] tire temperatures at the end of the step
    mu_tire: Wheel4  # [-] effective peak friction (road x temperature x load)
    T_drive: float  # [N m] drive torque applied at the rear axle (after power limit)
    T_brake: float  # [N m] brake torque applied, four wheels total
    F_drag: float  # [N] aerodynamic drag
    F_down: float  # [N] aerodynamic downforce


class Vehicle:
    """Double-track plant with combined-slip tires, wheel spin, aero, powertrain and thermals.

    Example::

        car = Vehicle(VehicleParams(), mu=1.0)
        car.reset(vx=30.0)
        res = car.step(a_x_cmd=2.0, delta_cmd=0.02)   # one dt = 1/400 s
        res.a_y, res.s_x, car.state  # (N_X,) array

    ``mu`` (road friction, scenario-set) may be changed between steps.
    """

    def __init__(self, params: VehicleParams | None = None, *, mu: float = 1.0) -> None:
        p = params or VehicleParams()
        self.params = p
        self.mu = mu
        dt = p.dt
        self._B_x = mf_B_from_peak(p.C_x, p.E_x, p.s_x_peak)
        self._B_y = mf_B_from_peak(p.C_y, p.E_y, p.alpha_peak)
        self._c_delta = 1.0 - math.exp(-dt / p.tau_delta)
        self._c_drive = 1.0 - math.exp(-dt / p.tau_drive)
        self._c_brake = 1.0 - math.exp(-dt / p.tau_brake)
        self._c_lt = 1.0 - math.exp(-dt / p.tau_lt)
        self._xw = (p.l_f, p.l_f, -p.l_r, -p.l_r)
        self._yw = (0.5 * p.t_f, -0.5 * p.t_f, 0.5 * p.t_r, -0.5 * p.t_r)
        self._Iw = (p.I_wf, p.I_wf, p.I_wr, p.I_wr)
        bf = p.brake_balance_f
        self._brake_share = (0.5 * bf, 0.5 * bf, 0.5 * (1.0 - bf), 0.5 * (1.0 - bf))
        self._n_delay = p.delay_steps
        # Low-speed stiffness of the regularised slips (per unit of the slip floor, at rest,
        # mu_road = 1): the floors grow with dt so that dt * lambda <= 1 (no oscillation at rest)
        lam_x = lam_lat = lam_yaw = 0.0
        for i, F_z in enumerate(wheel_loads(p, 0.0, 0.0, 0.0)):
            D_y = load_sensitive_mu(F_z, p.mu0, p.p_D2, p.F_z0) * F_z
            k_x = self._B_x * p.C_x * p.mu_x_ratio * D_y
            C_a = self._B_y * p.C_y * D_y
            lam_x += k_x / p.m
            lam_lat += C_a / p.m
            lam_yaw += (C_a * self._xw[i] ** 2 + k_x * self._yw[i] ** 2) / p.I_z
        self._lam_eps_x = dt * lam_x
        self._lam_eps_y = dt * max(lam_lat, lam_yaw)
        self._x: list[float] = [0.0] * N_X
        self._buf_a: list[float] = [0.0] * p.delay_steps
        self._buf_d: list[float] = [0.0] * p.delay_steps
        self._buf_i = 0
        self.t = 0.0
        self.reset()

    # ------------------------------------------------------------------ state
    @property
    def mu(self) -> float:
        """Road friction coefficient [-] (1.0 dry reference), multiplies every tire's grip."""
        return self._mu

    @mu.setter
    def mu(self, value: float) -> None:
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"mu must be finite and > 0, got {value}")
        self._mu = float(value)

    @property
    def dt(self) -> float:
        """Physics step [s]."""
        return self.params.dt

    @property
    def state(self) -> NDArray[np.float64]:
        """Copy of the state vector, shape ``(N_X,)``, layout ``STATE_NAMES``."""
        return np.array(self._x, dtype=np.float64)

    def set_state(self, x: ArrayLike) -> None:
        """Overwrite the state vector (shape ``(N_X,)``); the delay line is kept."""
        arr = np.asarray(x, dtype=np.float64).reshape(-1)
        if arr.shape != (N_X,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"state must be {N_X} finite values")
        self._x = [float(v) for v in arr]

    @property
    def pending_commands(self) -> NDArray[np.float64]:
        """Commands in the delay line, oldest (applied next) first, shape ``(delay_steps, 2)``."""
        n = self._n_delay
        order = [(self._buf_i + k) % n for k in range(n)] if n else []
        return np.array(
            [[self._buf_a[k], self._buf_d[k]] for k in order], dtype=np.float64
        ).reshape(n, 2)

    def reset(
        self,
        *,
        X: float = 0.0,
        Y: float = 0.0,
        psi: float = 0.0,
        vx: float = 0.0,
        vy: float = 0.0,
        r: float = 0.0,
        delta: float = 0.0,
        T_tire_c: float | Sequence[float] | None = None,
        t: float = 0.0,
    ) -> None:
        """Put the car at a pose and velocity with free-rolling wheels and settled actuators.

        Wheels spin at their free-rolling rate, the drive torque holds speed against
        resistances (zero at rest), loads are static, and the delay line holds
        ``(0, delta)``.

        Args:
            X, Y, psi: pose [m, m, rad].
            vx, vy, r: body velocities [m/s, m/s, rad/s].
            delta: road-wheel angle [rad] (also the pending steering command).
            T_tire_c: tire temperature(s) [°C], one value or four (fl, fr, rl, rr);
                ``params.T_init_c`` if None.
            t: simulated time [s].
        """
        p = self.params
        if T_tire_c is None:
            temps = [p.T_init_c] * 4
        elif isinstance(T_tire_c, int | float):
            temps = [float(T_tire_c)] * 4
        else:
            temps = [float(v) for v in T_tire_c]
            if len(temps) != 4:
                raise ValueError("T_tire_c needs one value or four (fl, fr, rl, rr)")
        cd, sd = math.cos(delta), math.sin(delta)
        omegas = []
        for i in range(4):
            vxi = vx - r * self._yw[i]
            vyi = vy + r * self._xw[i]
            vxw = vxi * cd + vyi * sd if i < 2 else vxi
            omegas.append(vxw / p.R_w)
        F_down = 0.5 * p.rho_air * p.C_lA * vx * vx
        F_drag = 0.5 * p.rho_air * p.C_dA * vx * abs(vx)
        fade = min(1.0, vx / p.v_stop) if vx > 0.0 else 0.0
        T_drive = (F_drag + p.C_rr * (p.m * G + F_down) * fade) * p.R_w
        T_drive = T_drive if p.ff_resistances and vx > 0.0 else 0.0
        self._x = [
            X,
            Y,
            wrap_angle(psi),
            vx,
            vy,
            r,
            *omegas,
            delta,
            *temps,
            min(T_drive, p.T_drive_max),
            0.0,
            0.0,
            0.0,
        ]
        self._x = [float(v) for v in self._x]
        self._buf_a = [0.0] * self._n_delay
        self._buf_d = [float(delta)] * self._n_delay
        self._buf_i = 0
        self._k_brake = [1.0, 1.0, 1.0, 1.0]  # ABS modulation per wheel
        self._k_drive = 1.0  # traction-control modulation of the rear-axle torque
        self.t = float(t)

    # ------------------------------------------------------------------ dynamics
    def step(self, a_x_cmd: float, delta_cmd: float) -> VehicleStepResult:
        """Advance one physics step ``dt`` with command ``u = [a_x_cmd, delta_cmd]``.

        Args:
            a_x_cmd: desired longitudinal acceleration [m/s²].
            delta_cmd: desired road-wheel angle [rad] (clipped to ``±delta_max``).

        Returns:
            The step's :class:`VehicleStepResult`.
        """
        if not (math.isfinite(a_x_cmd) and math.isfinite(delta_cmd)):
            raise ValueError(f"non-finite command ({a_x_cmd}, {delta_cmd})")
        p = self.params
        dt = p.dt
        atan = math.atan
        # 1. pure delay of `delay_steps` physics steps
        n = self._n_delay
        if n:
            i = self._buf_i
            a_c = self._buf_a[i]
            d_c = self._buf_d[i]
            self._buf_a[i] = float(a_x_cmd)
            self._buf_d[i] = float(delta_cmd)
            self._buf_i = i + 1 if i + 1 < n else 0
        else:
            a_c, d_c = float(a_x_cmd), float(delta_cmd)
        (X, Y, psi, vx, vy, r, w0, w1, w2, w3, delta, T0, T1, T2, T3, Td, Tb, ax_lt, ay_lt) = (
            self._x
        )
        # 2. steering: first-order lag, then rate limit
        dm = p.delta_max
        d_c = dm if d_c > dm else (-dm if d_c < -dm else d_c)
        dd = (d_c - delta) * self._c_delta
        dd_max = p.delta_rate_max * dt
        dd = dd_max if dd > dd_max else (-dd_max if dd < -dd_max else dd)
        delta = delta + dd
        # 3. aero
        q = 0.5 * p.rho_air * vx * vx
        F_down = q * p.C_lA
        F_drag = q * p.C_dA if vx >= 0.0 else -q * p.C_dA
        # 4. a_x -> torque inverse, actuator lags, power limit
        F_req = p.m * a_c
        if p.ff_resistances:
            fade = vx / p.v_stop
            fade = 1.0 if fade > 1.0 else (-1.0 if fade < -1.0 else fade)
            F_req += F_drag + p.C_rr * (p.m * G + F_down) * fade
        R = p.R_w
        Td_req = min(F_req * R, p.T_drive_max) if F_req > 0.0 else 0.0
        Tb_req = min(-F_req * R, p.T_brake_max) if F_req < 0.0 else 0.0
        Td += (Td_req - Td) * self._c_drive
        Tb += (Tb_req - Tb) * self._c_brake
        w_rear = 0.5 * (w2 + w3)
        P_wheel = p.eta_drive * p.P_max
        Td_app = P_wheel / w_rear if w_rear > 0.0 and Td * w_rear > P_wheel else Td
        Td_app *= self._k_drive
        T_lsd = p.k_lsd * (w3 - w2)
        T_wheel = (0.0, 0.0, 0.5 * Td_app + T_lsd, 0.5 * Td_app - T_lsd)
        # 5. quasi-static loads from the lagged accelerations
        L = p.l_f + p.l_r
        pitch = (p.m * ax_lt * p.h_cg + F_drag * p.h_drag) / L
        Fz_f = p.m * G * p.l_r / L + p.aero_balance_f * F_down - pitch
        Fz_r = p.m * G * p.l_f / L + (1.0 - p.aero_balance_f) * F_down + pitch
        dF_f = p.zeta_f * p.m * ay_lt * p.h_cg / p.t_f
        dF_r = (1.0 - p.zeta_f) * p.m * ay_lt * p.h_cg / p.t_r
        loads = (0.5 * Fz_f - dF_f, 0.5 * Fz_f + dF_f, 0.5 * Fz_r - dF_r, 0.5 * Fz_r + dF_r)
        # 6. per tire: slips, combined-slip forces, temperature
        cd, sd = math.cos(delta), math.sin(delta)
        omegas = (w0, w1, w2, w3)
        temps = (T0, T1, T2, T3)
        mu_road = self._mu
        v_eps = max(p.v_eps, self._lam_eps_x * mu_road)
        v_eps_a = max(p.v_eps_alpha, self._lam_eps_y * mu_road)
        B_x, C_x, E_x = self._B_x, p.C_x, p.E_x
        B_y, C_y, E_y = self._B_y, p.C_y, p.E_y
        s_pk, a_pk = p.s_x_peak, p.alpha_peak
        h_cool = p.h_th0 + p.h_th1 * abs(vx)
        k_th = dt / p.C_th
        T_opt, k_T, f_T_min, T_amb = p.T_opt_c, p.k_T, p.f_T_min, p.T_amb_c
        mu0, p_D2, F_z0, mu_x_ratio = p.mu0, p.p_D2, p.F_z0, p.mu_x_ratio
        q_slip, q_roll_rr = p.q_slip, p.q_roll * p.C_rr
        SFx = -F_drag
        SFy = 0.0
        SMz = 0.0
        wheel_in: list[tuple[float, float, float, float, float, float]] = []
        o_sx: list[float] = []
        o_al: list[float] = []
        o_fz: list[float] = []
        o_fx: list[float] = []
        o_fy: list[float] = []
        o_T: list[float] = []
        o_mu: list[float] = []
        xw, yw = self._xw, self._yw
        for i in range(4):
            xi = xw[i]
            yi = yw[i]
            vxi = vx - r * yi
            vyi = vy + r * xi
            if i < 2:
                vxw = vxi * cd + vyi * sd
                vyw = vyi * cd - vxi * sd
            else:
                vxw = vxi
                vyw = vyi
            avx = vxw if vxw >= 0.0 else -vxw
            den_x = avx if avx > v_eps else v_eps
            w = omegas[i]
            v_sx = w * R - vxw
            s_x = v_sx / den_x
            alpha = -atan(vyw / (avx if avx > v_eps_a else v_eps_a))
            F_z = loads[i]
            if F_z < 0.0:
                F_z = 0.0
            T_i = temps[i]
            # friction: road x temperature x load (tire.grip_temperature_factor and
            # tire.load_sensitive_mu, inlined for speed)
            f_T = 1.0 - k_T * (T_i - T_opt) * (T_i - T_opt)
            mu_load = mu0 * (1.0 + p_D2 * (F_z - F_z0) / F_z0)
            mu_i = (
                mu_road * (f_T if f_T > f_T_min else f_T_min) * (mu_load if mu_load > 0.0 else 0.0)
            )
            D_y = mu_i * F_z
            Fxw, Fyw, k_sec = combined_slip_forces(
                s_x, alpha, mu_x_ratio * D_y, D_y, B_x, C_x, E_x, B_y, C_y, E_y, s_pk, a_pk
            )
            if i < 2:
                Fxb = Fxw * cd - Fyw * sd
                Fyb = Fxw * sd + Fyw * cd
            else:
                Fxb = Fxw
                Fyb = Fyw
            SFx += Fxb
            SFy += Fyb
            SMz += xi * Fyb - yi * Fxb
            wheel_in.append((w, Fxw, k_sec, den_x, F_z, vxw))
            # tire temperature: slip-power heating, rolling heating, speed-dependent cooling
            P_slip = abs(Fxw * v_sx) + abs(Fyw * vyw)
            q_in = q_slip * P_slip + q_roll_rr * F_z * avx
            T_new = T_i + k_th * (q_in - h_cool * (T_i - T_amb))
            o_sx.append(s_x)
            if p.slip_ctrl:  # ABS: release a wheel's brake while it locks, give it back after
                kb = self._k_brake[i]
                if s_x < -p.abs_slip and vx > 3.0:
                    kb = max(kb - p.slip_ctrl_release * dt, 0.05)
                else:
                    kb = min(kb + p.slip_ctrl_recover * dt, 1.0)
                self._k_brake[i] = kb
            o_al.append(alpha)
            o_fz.append(F_z)
            o_fx.append(Fxw)
            o_fy.append(Fyw)
            o_T.append(T_new)
            o_mu.append(mu_i)
        if p.slip_ctrl:  # traction control on the driven rear axle
            if max(o_sx[2], o_sx[3]) > p.tc_slip and vx > 1.0:
                self._k_drive = max(self._k_drive - p.slip_ctrl_release * dt, 0.05)
            else:
                self._k_drive = min(self._k_drive + p.slip_ctrl_recover * dt, 1.0)
        # 7. body: semi-implicit Euler (velocities first, then pose with the new velocities)
        m = p.m
        a_x = SFx / m
        a_y = SFy / m
        vx_new = vx + dt * (a_x + vy * r)
        vy_new = vy + dt * (a_y - vx_new * r)
        r_new = r + dt * SMz / p.I_z
        psi_new = psi + dt * r_new
        cp, sp = math.cos(psi_new), math.sin(psi_new)
        X += dt * (vx_new * cp - vy_new * sp)
        Y += dt * (vx_new * sp + vy_new * cp)
        psi_new = wrap_angle(psi_new)
        # 8. wheel spin: linearly implicit in omega with the secant slip stiffness k and the
        #    wheel-centre speed at the end of the step; brake and rolling resistance act as
        #    Coulomb friction that can stop a wheel but never reverse it
        o_w: list[float] = []
        Iw, brake_share, rr_R = self._Iw, self._brake_share, p.C_rr * R
        for i in range(4):
            w, Fxw, k_sec, den_x, F_z, vxw = wheel_in[i]
            vxi = vx_new - r_new * yw[i]
            vxw_new = vxi * cd + (vy_new + r_new * xw[i]) * sd if i < 2 else vxi
            c_k = dt * R * k_sec / den_x
            I_eff = Iw[i] + c_k * R
            w_new = w + (dt * (T_wheel[i] - R * Fxw) + c_k * (vxw_new - vxw)) / I_eff
            dw_f = dt * (Tb * brake_share[i] * self._k_brake[i] + rr_R * F_z) / I_eff
            if w_new > dw_f:
                w_new -= dw_f
            elif w_new < -dw_f:
                w_new += dw_f
            else:
                w_new = 0.0
            o_w.append(w_new)
        # 9. load-transfer lags
        ax_lt += (a_x - ax_lt) * self._c_lt
        ay_lt += (a_y - ay_lt) * self._c_lt
        self._x = [
            X,
            Y,
            psi_new,
            vx_new,
            vy_new,
            r_new,
            o_w[0],
            o_w[1],
            o_w[2],
            o_w[3],
            delta,
            o_T[0],
            o_T[1],
            o_T[2],
            o_T[3],
            Td,
            Tb,
            ax_lt,
            ay_lt,
        ]
        self.t += dt
        return VehicleStepResult(
            t=self.t,
            X=X,
            Y=Y,
            psi=psi_new,
            vx=vx_new,
            vy=vy_new,
            r=r_new,
            a_x=a_x,
            a_y=a_y,
            delta=delta,
            a_x_cmd=a_c,
            delta_cmd=d_c,
            omega=(o_w[0], o_w[1], o_w[2], o_w[3]),
            s_x=(o_sx[0], o_sx[1], o_sx[2], o_sx[3]),
            alpha=(o_al[0], o_al[1], o_al[2], o_al[3]),
            F_z=(o_fz[0], o_fz[1], o_fz[2], o_fz[3]),
            F_x=(o_fx[0], o_fx[1], o_fx[2], o_fx[3]),
            F_y=(o_fy[0], o_fy[1], o_fy[2], o_fy[3]),
            T_tire_c=(o_T[0], o_T[1], o_T[2], o_T[3]),
            mu_tire=(o_mu[0], o_mu[1], o_mu[2], o_mu[3]),
            T_drive=Td_app,
            T_brake=Tb,
            F_drag=F_drag,
            F_down=F_down,
        )
