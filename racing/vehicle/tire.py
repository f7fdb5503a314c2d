"""Tire model of the simulator plant: Magic Formula, combined slip, load and temperature.

Pure functions over floats (the single-car step calls them per tire, so they avoid numpy).
Sign conventions follow ``docs/conventions.md``: slip ratio ``s_x`` > 0 drives, slip angle
``alpha`` > 0 gives a leftward force ``F_y`` > 0 in the wheel frame.

Pure slip (Pacejka, *Tire and Vehicle Dynamics*, 3rd ed., eq. 4.49, shifts omitted)::

    f(x) = sin(C atan(B x - E (B x - atan(B x))))        # normalised, peak 1
    F_x0 = D_x f_x(s_x),   F_y0 = D_y f_y(alpha)

Combined slip by normalised slip (the friction-ellipse "similarity" method, Pacejka §4.3.2)::

    sigma_x = s_x / s_x_peak,  sigma_y = alpha / alpha_peak,  rho = hypot(sigma_x, sigma_y)
    F_x = D_x f_x(rho s_x_peak) sigma_x / rho,  F_y = D_y f_y(rho alpha_peak) sigma_y / rho

so each tire's force stays inside the ellipse (F_x/D_x)^2 + (F_y/D_y)^2 <= 1, reaches it at
rho = 1 (both slips at their peak fraction), and reduces to pure slip when one slip is zero.

Peak force ``D = mu F_z`` with the load-sensitive, temperature- and road-scaled friction::

    mu = mu_road * f_T(T) * mu0 * (1 + p_D2 (F_z - F_z0) / F_z0)
    f_T(T) = max(f_T_min, 1 - k_T (T - T_opt)^2)
"""

from __future__ import annotations

import math

__all__ = [
    "combined_slip_forces",
    "grip_temperature_factor",
    "load_sensitive_mu",
    "magic_formula",
    "mf_B_from_peak",
]


def magic_formula(x: float, B: float, C: float, E: float) -> float:
    """Normalised pure-slip Magic Formula ``sin(C atan(B x - E (B x - atan(B x))))``.

    Args:
        x: slip (slip ratio [-] or slip angle [rad]).
        B, C, E: stiffness, shape and curvature factors [-].

    Returns:
        Force divided by the peak force D, in [-1, 1].
    """
    Bx = B * x
    return math.sin(C * math.atan(Bx - E * (Bx - math.atan(Bx))))


def mf_B_from_peak(C: float, E: float, slip_peak: float) -> float:
    """Stiffness factor B that puts the Magic Formula peak at ``slip_peak``.

    The peak is where ``C atan(phi) = pi/2``, i.e. ``phi* = tan(pi / (2 C))`` with
    ``phi = z - E (z - atan z)``, ``z = B x``; solved for z by Newton's method.

    Args:
        C: shape factor, 1 < C < 2.
        E: curvature factor, E < 1.
        slip_peak: slip at the peak force (> 0).

    Returns:
        B [1/slip unit].
    """
    if not 1.0 < C < 2.0:
        raise ValueError(f"shape factor C must lie in (1, 2), got {C}")
    if not E < 1.0:
        raise ValueError(f"curvature factor E must be < 1, got {E}")
    if not slip_peak > 0.0:
        raise ValueError(f"slip_peak must be > 0, got {slip_peak}")
    phi_star = math.tan(math.pi / (2.0 * C))
    z = phi_star
    for _ in range(50):
        g = z - E * (z - math.atan(z)) - phi_star
        dg = 1.0 - E + E / (1.0 + z * z)
        z_new = z - g / dg
        if abs(z_new - z) < 1e-13 * max(1.0, abs(z)):
            z = z_new
            break
        z = z_new
    return z / slip_peak


def load_sensitive_mu(F_z: float, mu0: float, p_D2: float, F_z0: float) -> float:
    """Peak friction coefficient with load sensitivity, ``mu0 (1 + p_D2 dfz)``, floored at 0.

    Args:
        F_z: normal load [N].
        mu0: peak friction coefficient at the nominal load [-].
        p_D2: load-sensitivity slope [-] (negative: friction falls with load).
        F_z0: nominal load [N].
    """
    return max(0.0, mu0 * (1.0 + p_D2 * (F_z - F_z0) / F_z0))


def grip_temperature_factor(T_c: float, T_opt_c: float, k_T: float, f_T_min: float) -> float:
    """Friction factor of tire temperature, ``max(f_T_min, 1 - k_T (T - T_opt)^2)``.

    Args:
        T_c: tire temperature [°C].
        T_opt_c: optimum temperature [°C] (factor 1 there).
        k_T: curvature [1/°C²].
        f_T_min: floor of the factor [-].
    """
    dT = T_c - T_opt_c
    return max(f_T_min, 1.0 - k_T * dT * dT)


def combined_slip_forces(
    s_x: float,
    alpha: float,
    D_x: float,
    D_y: float,
    B_x: float,
    C_x: float,
    E_x: float,
    B_y: float,
    C_y: float,
    E_y: float,
    s_x_peak: float,
    alpha_peak: float,
) -> tuple[float, float, float]:
    """Combined-slip tire forces in the wheel frame (normalised-slip friction ellipse).

    Args:
        s_x: slip ratio [-].
        alpha: slip angle [rad].
        D_x, D_y: peak longitudinal / lateral force [N] (``mu F_z``).
        B_x, C_x, E_x: longitudinal Magic Formula factors (B from :func:`mf_B_from_peak`).
        B_y, C_y, E_y: lateral Magic Formula factors.
        s_x_peak: slip ratio at the pure-slip peak [-].
        alpha_peak: slip angle at the pure-slip peak [rad].

    Returns:
        ``(F_x, F_y, k_x)``: forces [N] and the secant longitudinal slip stiffness
        ``F_x / s_x`` [N] (equal to the initial stiffness ``B_x C_x D_x`` at zero slip); the
        plant uses ``k_x`` in its linearly implicit wheel-spin update.
    """
    sig_x = s_x / s_x_peak
    sig_y = alpha / alpha_peak
    rho = math.hypot(sig_x, sig_y)
    if rho < 1e-12:
        k_x0 = B_x * C_x * D_x
        return k_x0 * s_x, B_y * C_y * D_y * alpha, k_x0
    kx = rho * s_x_peak
    ay = rho * alpha_peak
    Bk = B_x * kx
    f_x = math.sin(C_x * math.atan(Bk - E_x * (Bk - math.atan(Bk))))
    Ba = B_y * ay
    f_y = math.sin(C_y * math.atan(Ba - E_y * (Ba - math.atan(Ba))))
    k_sec = D_x * f_x / kx
    return k_sec * s_x, D_y * f_y * sig_y / rho, k_sec
