"""The world model (S4): physical-limit envelope; ego dynamics and interaction come later.

Public surface::

    Envelope, EnvelopeGrid, EnvelopeLimits       E_t = ρ_a ρ_e ⊙ E0 and its grid (envelope)
    LimitSettings, LimitUtilization, limit_utilization, eta_env, eta_tire, eta_control,
    eta_stability, eta_lim, r_des, stability_factor          S3.2 indicators (limits)
    DynamicsParams, dynamics_params, NominalSettings, NominalEnvelope, BoundaryPoints,
    nominal_envelope                                          E0 by Alg. alg_nominal_ggv
    AdaptiveFactor, TireTemperatureWindow, adaptive_factor, rho_a, online_envelope
                                                              ρ_a and E_t (nominal)
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from racing.world_model.envelope import Envelope, EnvelopeGrid, EnvelopeLimits
from racing.world_model.limits import (
    LimitSettings,
    LimitUtilization,
    eta_control,
    eta_env,
    eta_lim,
    eta_stability,
    eta_tire,
    limit_utilization,
    r_des,
    stability_factor,
)

if TYPE_CHECKING:
    from racing.world_model.nominal import (
        AdaptiveFactor,
        BoundaryPoints,
        DynamicsParams,
        NominalEnvelope,
        NominalSettings,
        TireTemperatureWindow,
        adaptive_factor,
        car_envelope,
        dynamics_params,
        nominal_envelope,
        online_envelope,
        rho_a,
    )

_LAZY = (
    "AdaptiveFactor",
    "BoundaryPoints",
    "DynamicsParams",
    "NominalEnvelope",
    "NominalSettings",
    "TireTemperatureWindow",
    "adaptive_factor",
    "car_envelope",
    "dynamics_params",
    "nominal_envelope",
    "online_envelope",
    "rho_a",
)


def __getattr__(name: str) -> Any:
    # racing.world_model.nominal is imported on first use so that
    # `python -m racing.world_model.nominal` runs cleanly
    if name in _LAZY:
        from racing.world_model import nominal

        return getattr(nominal, name)
    raise AttributeError(f"module 'racing.world_model' has no attribute {name!r}")


__all__ = [
    "AdaptiveFactor",
    "BoundaryPoints",
    "DynamicsParams",
    "Envelope",
    "EnvelopeGrid",
    "EnvelopeLimits",
    "LimitSettings",
    "LimitUtilization",
    "NominalEnvelope",
    "NominalSettings",
    "TireTemperatureWindow",
    "adaptive_factor",
    "car_envelope",
    "dynamics_params",
    "eta_control",
    "eta_env",
    "eta_lim",
    "eta_stability",
    "eta_tire",
    "limit_utilization",
    "nominal_envelope",
    "online_envelope",
    "r_des",
    "rho_a",
    "stability_factor",
]
