"""Quasi-steady g-g-v envelope of the simulator plant (what E0 is later compared against).

For each speed ``v`` and direction ``theta`` in the ``(a_x, a_y)`` plane (``theta`` from +a_x
towards +a_y, so ``theta = 0`` is traction, ``pi/2`` a left turn, ``pi`` braking) the largest
magnitude ``a`` is found by bisection such that ``(a cos theta, a sin theta)`` can be held at
steady state by the plant's force limits:

- normal loads from :func:`racing.vehicle.wheel_loads` (downforce, drag pitch, pitch and
  roll transfer at the target accelerations); a lifted wheel (``F_z < 0``) is infeasible;
- tire forces ``m a_x + F_drag`` longitudinally and ``m a_y`` laterally; the lateral force is
  split between axles for yaw balance (``l_r/L`` front, ``l_f/L`` rear), forces within an
  axle in proportion to load; each tire must stay inside its friction ellipse
  ``(F_x/D_x)² + (F_y/D_y)² <= 1`` with ``D = mu F_z`` (load- and temperature-sensitive, as
  the plant's tire, whose combined-slip forces reach exactly this ellipse);
- drive on the rear axle only, torque ``<= T_drive_max``, wheel power ``<= eta_drive P_max``;
  braking split front/rear by ``brake_balance_f``, total torque ``<= T_brake_max``; rolling
  resistance and the torque that spins the wheels up or down (``I_w a_x / R_w``) included.

It ignores the steering angle's projection, slip-dependent induced drag and transients, so it
is a slightly optimistic bound on what the plant reaches in open-loop manoeuvres (the measured
gap is in ``docs/simulator.md``).

The figure and the table: ``python -m benchmarks.ggv --out docs/img/ggv_sim.png
[--manoeuvres]`` (the flag also runs :func:`measure_plant_limits`, the open-loop manoeuvres
on the plant itself).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from racing.sim.vehicle import Vehicle
from racing.vehicle import VehicleParams, wheel_loads
from racing.vehicle.tire import grip_temperature_factor, load_sensitive_mu

__all__ = [
    "DEFAULT_SPEEDS",
    "GGVEnvelope",
    "PlantLimits",
    "ggv_envelope",
    "measure_plant_limits",
]

DEFAULT_SPEEDS: tuple[float, ...] = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0)  # [m/s]


@dataclass(frozen=True)
class GGVEnvelope:
    """Reachable acceleration envelope of the plant at several speeds.

    ``V`` speeds, ``A`` directions; ``ax[i, j], ay[i, j]`` is the boundary point at speed
    ``speeds[i]`` in direction ``angles[j]``. The three pure-direction limits are the
    super-ellipse parameters of the envelope (S3.2 eq. supp_eta_env_explicit); ``c`` is the
    least-squares super-ellipse exponent per speed.
    """

    speeds: NDArray[np.float64]  # (V,) [m/s]
    angles: NDArray[np.float64]  # (A,) [rad], from +a_x towards +a_y, in [0, 2 pi)
    ax: NDArray[np.float64]  # (V, A) [m/s²] boundary a_x
    ay: NDArray[np.float64]  # (V, A) [m/s²] boundary a_y
    a_x_acc_max: NDArray[np.float64]  # (V,) [m/s²] traction limit (theta = 0)
    a_x_dec_max: NDArray[np.float64]  # (V,) [m/s²] braking limit magnitude (theta = pi)
    a_y_max: NDArray[np.float64]  # (V,) [m/s²] lateral limit (theta = pi/2)
    c: NDArray[np.float64]  # (V,) [-] fitted super-ellipse exponent
    mu: float  # [-] road friction used
    T_tire_c: float  # [°C] tire temperature used


def _feasible(p: VehicleParams, v: float, a_x: float, a_y: float, mu: float, f_T: float) -> bool:
    """Whether the plant can hold body accelerations ``(a_x, a_y)`` at speed ``v``."""
    Fz = wheel_loads(p, v, a_x, a_y)
    if min(Fz) < 0.0:
        return False
    R = p.R_w
    L = p.l_f + p.l_r
    F_drag = 0.5 * p.rho_air * p.C_dA * v * v
    F_X = p.m * a_x + F_drag  # total longitudinal tire force [N]
    Fz_f = Fz[0] + Fz[1]
    Fz_r = Fz[2] + Fz[3]
    spin_f = 2.0 * p.I_wf * a_x / R  # torque to spin the front wheels up [N m]
    spin_r = 2.0 * p.I_wr * a_x / R
    # front wheels roll free under drive: road supplies rolling resistance and spin-up
    Fx_f_free = -(p.C_rr * Fz_f * R + spin_f) / R
    T_net = R * F_X + p.C_rr * (Fz_f + Fz_r) * R + spin_f + spin_r  # drive - brake [N m]
    if T_net >= 0.0:
        Fx_r = F_X - Fx_f_free
        T_drive = R * Fx_r + p.C_rr * Fz_r * R + spin_r
        if T_drive > p.T_drive_max or T_drive * max(v, 0.0) / R > p.eta_drive * p.P_max:
            return False
        Fx_f = Fx_f_free
    else:
        T_b = -T_net
        if T_b > p.T_brake_max:
            return False
        Fx_f = -(p.brake_balance_f * T_b + p.C_rr * Fz_f * R + spin_f) / R
        Fx_r = F_X - Fx_f
    Fy_f = p.m * a_y * p.l_r / L
    Fy_r = p.m * a_y * p.l_f / L
    for k in range(4):
        F_z = Fz[k]
        if F_z <= 0.0:
            return False
        axle_Fz, Fx_ax, Fy_ax = (Fz_f, Fx_f, Fy_f) if k < 2 else (Fz_r, Fx_r, Fy_r)
        share = F_z / axle_Fz
        D_y = mu * f_T * load_sensitive_mu(F_z, p.mu0, p.p_D2, p.F_z0) * F_z
        D_x = p.mu_x_ratio * D_y
        if D_y <= 0.0:
            return False
        ux = share * Fx_ax / D_x
        uy = share * Fy_ax / D_y
        if ux * ux + uy * uy > 1.0:
            return False
    return True


def _max_along(
    p: VehicleParams, v: float, theta: float, mu: float, f_T: float, a_hi: float = 60.0
) -> float:
    """Largest feasible acceleration magnitude [m/s²] along ``theta`` (bisection)."""
    c, s = math.cos(theta), math.sin(theta)
    if not _feasible(p, v, 0.0, 0.0, mu, f_T):
        return 0.0
    lo, hi = 0.0, a_hi
    for _ in range(34):
        mid = 0.5 * (lo + hi)
        if _feasible(p, v, mid * c, mid * s, mu, f_T):
            lo = mid
        else:
            hi = mid
    return lo


def _fit_c(
    angles: NDArray[np.float64], mag: NDArray[np.float64], acc: float, dec: float, lat: float
) -> float:
    """Super-ellipse exponent c in [1, 5] minimising the squared radial error of the fit."""
    if min(acc, dec, lat) <= 0.0:
        return float("nan")
    cs, sn = np.abs(np.cos(angles)), np.abs(np.sin(angles))
    ax_lim = np.where(np.cos(angles) >= 0.0, acc, dec)
    best_c, best_err = 2.0, math.inf
    for c in np.arange(1.0, 5.0001, 0.01):
        r_fit = ((cs / ax_lim) ** c + (sn / lat) ** c) ** (-1.0 / c)
        err = float(np.sum((r_fit - mag) ** 2))
        if err < best_err:
            best_c, best_err = float(c), err
    return best_c


def ggv_envelope(
    params: VehicleParams | None = None,
    *,
    speeds: Sequence[float] | NDArray[np.float64] = DEFAULT_SPEEDS,
    n_angles: int = 72,
    mu: float = 1.0,
    T_tire_c: float | None = None,
) -> GGVEnvelope:
    """Quasi-steady a_x-a_y envelope of the plant at each speed.

    Args:
        params: plant parameters (defaults if None).
        speeds: speeds [m/s], shape (V,).
        n_angles: number of directions A, evenly spaced in [0, 2 pi) starting at +a_x.
        mu: road friction coefficient [-].
        T_tire_c: tire temperature [°C] (all four); ``params.T_opt_c`` if None.

    Returns:
        :class:`GGVEnvelope` with ``ax, ay`` of shape (V, A).
    """
    p = params or VehicleParams()
    T = p.T_opt_c if T_tire_c is None else float(T_tire_c)
    f_T = grip_temperature_factor(T, p.T_opt_c, p.k_T, p.f_T_min)
    v_arr = np.asarray(speeds, dtype=np.float64).reshape(-1)
    angles = np.arange(n_angles, dtype=np.float64) * (2.0 * math.pi / n_angles)
    mag = np.zeros((v_arr.size, n_angles))
    acc = np.zeros(v_arr.size)
    dec = np.zeros(v_arr.size)
    lat = np.zeros(v_arr.size)
    c_fit = np.zeros(v_arr.size)
    for i, v in enumerate(v_arr):
        for j, th in enumerate(angles):
            mag[i, j] = _max_along(p, float(v), float(th), mu, f_T)
        acc[i] = _max_along(p, float(v), 0.0, mu, f_T)
        dec[i] = _max_along(p, float(v), math.pi, mu, f_T)
        lat[i] = _max_along(p, float(v), 0.5 * math.pi, mu, f_T)
        c_fit[i] = _fit_c(angles, mag[i], acc[i], dec[i], lat[i])
    return GGVEnvelope(
        speeds=v_arr,
        angles=angles,
        ax=mag * np.cos(angles)[None, :],
        ay=mag * np.sin(angles)[None, :],
        a_x_acc_max=acc,
        a_x_dec_max=dec,
        a_y_max=lat,
        c=c_fit,
        mu=float(mu),
        T_tire_c=T,
    )


@dataclass(frozen=True)
class PlantLimits:
    """Limits the plant reaches in open-loop manoeuvres (the numbers of docs/simulator.md).

    Top speed: 60 s at ``a_x_cmd = 12`` from rest, straight. Braking: ``a_x_cmd = -40`` from
    70 m/s with tires at ``T_tire_c``. Traction: peak ``a_x`` within 1 s of ``a_x_cmd = 12``
    from speed ``v``. Lateral: peak ``|a_y|`` of a slow steer ramp (``0.2 / v`` rad/s) at
    speed ``v`` held by a proportional speed loop.
    """

    top_speed: float  # [m/s]
    braking_peak: float  # [m/s²] peak deceleration magnitude
    braking_peak_speed: float  # [m/s] speed at which the peak occurred
    speeds: NDArray[np.float64]  # (V,) [m/s]
    a_x_acc_peak: NDArray[np.float64]  # (V,) [m/s²]
    a_y_peak: NDArray[np.float64]  # (V,) [m/s²]


def _steer_ramp_peak(car: Vehicle, v: float) -> float:
    rate = 0.2 / v
    delta_end = min(0.35, 0.03 + 81.0 * car.params.L / (v * v))
    peak = 0.0
    for k in range(round(delta_end / rate / car.dt)):
        res = car.step(2.0 * (v - car.state[3]), rate * k * car.dt)
        peak = max(peak, abs(res.a_y))
        if res.vx < 0.6 * v or abs(res.vy) > 0.3 * res.vx + 1.0:
            break
    return peak


def measure_plant_limits(
    params: VehicleParams | None = None,
    *,
    speeds: Sequence[float] = (20.0, 30.0, 40.0, 50.0, 60.0),
    mu: float = 1.0,
    T_tire_c: float | None = None,
) -> PlantLimits:
    """Run the open-loop manoeuvres of :class:`PlantLimits` on the plant (a few s of CPU).

    Args:
        params: plant parameters (defaults if None).
        speeds: speeds of the traction and steer-ramp manoeuvres [m/s], shape (V,).
        mu: road friction [-].
        T_tire_c: initial tire temperature [°C]; ``params.T_opt_c`` if None.
    """
    p = params or VehicleParams()
    T = p.T_opt_c if T_tire_c is None else float(T_tire_c)
    car = Vehicle(p, mu=mu)
    n_1s = round(1.0 / p.dt)
    car.reset(T_tire_c=T)
    for _ in range(60 * n_1s):
        res = car.step(12.0, 0.0)
    top = res.vx
    car.reset(vx=70.0, T_tire_c=T)
    brk, brk_v = 0.0, 70.0
    for _ in range(3 * n_1s):
        res = car.step(-40.0, 0.0)
        if -res.a_x > brk:
            brk, brk_v = -res.a_x, res.vx
    acc, lat = [], []
    for v in speeds:
        car.reset(vx=float(v), T_tire_c=T)
        acc.append(max(car.step(12.0, 0.0).a_x for _ in range(n_1s)))
        car.reset(vx=float(v), T_tire_c=T)
        lat.append(_steer_ramp_peak(car, float(v)))
    return PlantLimits(
        top_speed=top,
        braking_peak=brk,
        braking_peak_speed=brk_v,
        speeds=np.asarray(speeds, dtype=np.float64),
        a_x_acc_peak=np.array(acc),
        a_y_peak=np.array(lat),
    )
