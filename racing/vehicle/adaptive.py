"""Online scaling of the envelope (S4.3): the adaptive factor ρ_a and E_t.

E_t = ρ_a(w_t) ρ_e ⊙ E0 (eq. supp_online_envelope) with the adaptive factor
ρ_a = (μ_t / μ_ref) ψ(T̄) exp(−λ_wm ε_ego^wm) (eq. supp_adaptive_factor):
:func:`adaptive_factor`, :func:`rho_a`, :func:`online_envelope`. :func:`car_envelope` is
E0 of the simulated car (:mod:`racing.vehicle.nominal`) as an unscaled E_t.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from racing.vehicle.envelope import Envelope, EnvelopeGrid
from racing.vehicle.nominal import NominalSettings, nominal_envelope

__all__ = [
    "CAR_C_RULE",
    "AdaptiveFactor",
    "TireTemperatureWindow",
    "adaptive_factor",
    "car_envelope",
    "online_envelope",
    "rho_a",
]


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
