"""Physical-limit indicators of S3.2: η_env, η_tire, η_control, η_stability and η_lim.

All functions broadcast numpy arrays (a leading batch or time axis, per-tire quantities on
a last axis of length 4 in the order fl, fr, rl, rr) and return float64 arrays::

    η_env       = g_E(a_x, a_y, v_x, μ; E_t)                        eq. supp_eta_env(_explicit)
    η_tire      = min(¼ Σ_i max(|s_x,i| / s_x^th, |s_y,i| / s_y^th), 2)
                                                        eq. supp_tire_limit_utilization
    η_control   = min(max(|e_y^trk| / e_y^th, |e_v^trk| / e_v^th), 2)
                                                  eq. supp_controller_limit_utilization
    r^des       = (v_x / L) tan(δ_fb) / (1 + K v_x²)                eq. supp_desired_yaw_rate
    η_stability = min(|r − r^des| / r^th, 2)             eq. supp_stability_limit_utilization
    η_lim       = max(η_tire, η_control, η_stability)     eq. supp_hybrid_limit_utilization

η_env is not part of η_lim (the paper uses it as the envelope-based stand-in for η_lim).
Slip ratio and slip angle follow ``docs/conventions.md``; thresholds, L and K are in
:class:`LimitSettings`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from racing.vehicle.envelope import Envelope

__all__ = [
    "LimitSettings",
    "LimitUtilization",
    "eta_control",
    "eta_env",
    "eta_lim",
    "eta_stability",
    "eta_tire",
    "limit_utilization",
    "r_des",
    "stability_factor",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class LimitSettings:
    """Thresholds and vehicle constants of the S3.2 indicators (not given by the paper).

    The tire thresholds are the plant tire's pure-slip peaks (``VehicleParams.s_x_peak``,
    ``alpha_peak``), so η_tire = 1 is a tire at its peak; ``L`` and ``K`` are the plant's
    wheelbase and the stability factor of its single-track fit at 40 m/s
    (:func:`stability_factor`). The tracking and yaw thresholds are engineering choices.
    """

    s_x_th: float = 0.10  # [-] slip-ratio threshold s_x^th
    s_y_th: float = 0.10  # [rad] slip-angle threshold s_y^th
    e_y_th: float = 0.5  # [m] lateral tracking-error threshold e_y^th
    e_v_th: float = 2.0  # [m/s] speed tracking-error threshold e_v^th
    r_th: float = 0.1  # [rad/s] yaw-rate discrepancy threshold r^th
    L: float = 3.0  # [m] wheelbase of eq. supp_desired_yaw_rate
    K: float = 3.73e-5  # [s²/m²] yaw-rate gain coefficient (stability factor; > 0 understeer)
    eta_clip: float = 2.0  # [-] clip of η_tire, η_control, η_stability (the paper's 2)
    v_active: float = 5.0  # [m/s] below this, predicted slip angles and η_stability fade out

    def __post_init__(self) -> None:
        for name in ("s_x_th", "s_y_th", "e_y_th", "e_v_th", "r_th", "L", "eta_clip", "v_active"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"LimitSettings.{name} must be finite and > 0, got {v!r}")
        if not math.isfinite(self.K):
            raise ValueError("LimitSettings.K must be finite")


def stability_factor(m: float, l_f: float, l_r: float, C_f: float, C_r: float) -> float:
    """Stability factor K [s²/m²] of the linear single-track model.

    From the steady-state yaw gain ``r / δ = (v_x / L) / (1 + K v_x²)`` with
    ``K = m (l_r / C_f − l_f / C_r) / L²`` (``C_f, C_r`` axle cornering stiffnesses [N/rad],
    m [kg], l_f, l_r [m]); positive for an understeering car.
    """
    L = l_f + l_r
    return m * (l_r / C_f - l_f / C_r) / (L * L)


def _f(x: npt.ArrayLike) -> FloatArray:
    return np.asarray(x, dtype=np.float64)


def eta_env(
    envelope: Envelope, a_x: npt.ArrayLike, a_y: npt.ArrayLike, v_x: npt.ArrayLike
) -> FloatArray:
    """η_env of eq. supp_eta_env_explicit for E_t (``Envelope.eta``); ≤ 1 inside E_t.

    Args:
        envelope: E_t (it carries μ_t through ρ_a).
        a_x, a_y: body accelerations [m/s²], broadcast shapes.
        v_x: speed [m/s], broadcast with them.
    """
    return envelope.eta(a_x, a_y, v_x)


def eta_tire(
    s_x: npt.ArrayLike, s_y: npt.ArrayLike, settings: LimitSettings | None = None
) -> FloatArray:
    """η_tire of eq. supp_tire_limit_utilization.

    Args:
        s_x: slip ratios [-], shape (..., 4) fl, fr, rl, rr.
        s_y: slip angles [rad], shape (..., 4).
        settings: thresholds s_x^th, s_y^th and the clip.

    Returns:
        Shape ``broadcast(s_x, s_y)[:-1]``: the mean over the four tires of the larger
        normalised slip, clipped at ``eta_clip``.
    """
    st = settings or LimitSettings()
    sx, sy = _f(s_x), _f(s_y)
    per_tire = np.maximum(np.abs(sx) / st.s_x_th, np.abs(sy) / st.s_y_th)
    if per_tire.shape[-1:] != (4,):
        raise ValueError(f"slips need a last axis of 4 tires, got shape {per_tire.shape}")
    return np.minimum(np.mean(per_tire, axis=-1), st.eta_clip)


def eta_control(
    e_y: npt.ArrayLike, e_v: npt.ArrayLike, settings: LimitSettings | None = None
) -> FloatArray:
    """η_control of eq. supp_controller_limit_utilization.

    Args:
        e_y: lateral tracking error e_y^trk [m].
        e_v: speed tracking error e_v^trk [m/s] (broadcast with ``e_y``).
        settings: thresholds e_y^th, e_v^th and the clip.
    """
    st = settings or LimitSettings()
    u = np.maximum(np.abs(_f(e_y)) / st.e_y_th, np.abs(_f(e_v)) / st.e_v_th)
    return np.minimum(u, st.eta_clip)


def r_des(
    v_x: npt.ArrayLike, delta_fb: npt.ArrayLike, settings: LimitSettings | None = None
) -> FloatArray:
    """Desired yaw rate r^des [rad/s] of eq. supp_desired_yaw_rate.

    Args:
        v_x: longitudinal speed [m/s].
        delta_fb: steering feedback angle δ_fb [rad] (front road-wheel angle, left +).
        settings: wheelbase L and gain coefficient K.
    """
    st = settings or LimitSettings()
    v = _f(v_x)
    return np.asarray(v / st.L * np.tan(_f(delta_fb)) / (1.0 + st.K * v * v), dtype=np.float64)


def eta_stability(
    r: npt.ArrayLike,
    v_x: npt.ArrayLike,
    delta_fb: npt.ArrayLike,
    settings: LimitSettings | None = None,
) -> FloatArray:
    """η_stability of eq. supp_stability_limit_utilization: ``min(|r − r^des| / r^th, 2)``.

    Args:
        r: measured yaw rate [rad/s].
        v_x: speed [m/s].
        delta_fb: steering feedback angle [rad] (all three broadcast).
        settings: r^th, L, K and the clip.
    """
    st = settings or LimitSettings()
    return np.minimum(np.abs(_f(r) - r_des(v_x, delta_fb, st)) / st.r_th, st.eta_clip)


def eta_lim(
    eta_tire: npt.ArrayLike, eta_control: npt.ArrayLike, eta_stability: npt.ArrayLike
) -> FloatArray:
    """η_lim = max(η_tire, η_control, η_stability) (eq. supp_hybrid_limit_utilization)."""
    return np.maximum(np.maximum(_f(eta_tire), _f(eta_control)), _f(eta_stability))


@dataclass(frozen=True)
class LimitUtilization:
    """All S3.2 indicators for one state or a batch (arrays of the batch shape)."""

    eta_tire: FloatArray  # [-] eq. supp_tire_limit_utilization
    eta_control: FloatArray  # [-] eq. supp_controller_limit_utilization
    eta_stability: FloatArray  # [-] eq. supp_stability_limit_utilization
    eta_lim: FloatArray  # [-] eq. supp_hybrid_limit_utilization
    r_des: FloatArray  # [rad/s] eq. supp_desired_yaw_rate
    eta_env: FloatArray | None = None  # [-] eq. supp_eta_env_explicit, if an envelope was given


def limit_utilization(
    *,
    s_x: npt.ArrayLike,
    s_y: npt.ArrayLike,
    e_y: npt.ArrayLike,
    e_v: npt.ArrayLike,
    r: npt.ArrayLike,
    v_x: npt.ArrayLike,
    delta_fb: npt.ArrayLike,
    settings: LimitSettings | None = None,
    envelope: Envelope | None = None,
    a_x: npt.ArrayLike | None = None,
    a_y: npt.ArrayLike | None = None,
) -> LimitUtilization:
    """Every S3.2 indicator at once.

    Args:
        s_x, s_y: slip ratios [-] and slip angles [rad], shape (..., 4).
        e_y, e_v: tracking errors [m], [m/s], shape (...).
        r, v_x, delta_fb: yaw rate [rad/s], speed [m/s], steering feedback angle [rad].
        settings: :class:`LimitSettings`.
        envelope, a_x, a_y: E_t and the body accelerations [m/s²] for η_env (all three or
            none).
    """
    st = settings or LimitSettings()
    e_tire = eta_tire(s_x, s_y, st)
    e_ctrl = eta_control(e_y, e_v, st)
    r_d = r_des(v_x, delta_fb, st)
    e_stab = np.minimum(np.abs(_f(r) - r_d) / st.r_th, st.eta_clip)
    env = None
    if envelope is not None or a_x is not None or a_y is not None:
        if envelope is None or a_x is None or a_y is None:
            raise ValueError("eta_env needs envelope, a_x and a_y together")
        env = eta_env(envelope, a_x, a_y, v_x)
    return LimitUtilization(
        eta_tire=e_tire,
        eta_control=e_ctrl,
        eta_stability=e_stab,
        eta_lim=eta_lim(e_tire, e_ctrl, e_stab),
        r_des=r_d,
        eta_env=env,
    )
