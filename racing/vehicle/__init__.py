"""The car (S3, S4.3, S6.1): its parameters, the single-track model and the g-g-v envelope.

One description of the car that the simulator, the estimator, the controller, the planner
and the world model share (it imports only :mod:`racing.track`'s layer and ``schemas``).

Public surface::

    VehicleParams, wheel_loads, G                  the car's parameters, quasi-static loads
    SingleTrackParams, SingleTrackFit, single_track_fit, VX_MIN, f_c, step, rollout,
    jacobians, jacobians_batch, euler_substeps     single-track model S6.1/S6.2 (single_track)
    DynamicsParams, dynamics_params, plant_nominal θ_dyn (fit)
    Envelope, EnvelopeGrid, EnvelopeLimits, EnvelopeTable
                                                   E_t = ρ_a ρ_e ⊙ E0, its grid and table
    NominalSettings, NominalEnvelope, BoundaryPoints, nominal_envelope, DEFAULT_SPEEDS
                                                   E0 by Alg. alg_nominal_ggv (nominal)
    AdaptiveFactor, TireTemperatureWindow, adaptive_factor, rho_a, online_envelope,
    car_envelope, CAR_C_RULE                       ρ_a and E_t (adaptive)

The Magic Formula tire is :mod:`racing.vehicle.tire`; the compiled single-track kernels are
``racing.vehicle._kernels``.
"""

from __future__ import annotations

from racing.vehicle.adaptive import (
    CAR_C_RULE,
    AdaptiveFactor,
    TireTemperatureWindow,
    adaptive_factor,
    car_envelope,
    online_envelope,
    rho_a,
)
from racing.vehicle.envelope import Envelope, EnvelopeGrid, EnvelopeLimits, EnvelopeTable
from racing.vehicle.fit import DynamicsParams, dynamics_params, plant_nominal
from racing.vehicle.nominal import (
    DEFAULT_SPEEDS,
    BoundaryPoints,
    NominalEnvelope,
    NominalSettings,
    nominal_envelope,
)
from racing.vehicle.params import G, VehicleParams, wheel_loads
from racing.vehicle.single_track import (
    VX_MIN,
    SingleTrackFit,
    SingleTrackParams,
    euler_substeps,
    f_c,
    jacobians,
    jacobians_batch,
    rollout,
    single_track_fit,
    step,
)

__all__ = [
    "CAR_C_RULE",
    "DEFAULT_SPEEDS",
    "VX_MIN",
    "AdaptiveFactor",
    "BoundaryPoints",
    "DynamicsParams",
    "Envelope",
    "EnvelopeGrid",
    "EnvelopeLimits",
    "EnvelopeTable",
    "G",
    "NominalEnvelope",
    "NominalSettings",
    "SingleTrackFit",
    "SingleTrackParams",
    "TireTemperatureWindow",
    "VehicleParams",
    "adaptive_factor",
    "car_envelope",
    "dynamics_params",
    "euler_substeps",
    "f_c",
    "jacobians",
    "jacobians_batch",
    "nominal_envelope",
    "online_envelope",
    "plant_nominal",
    "rho_a",
    "rollout",
    "single_track_fit",
    "step",
    "wheel_loads",
]
