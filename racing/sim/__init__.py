"""The racing simulator (S8.3): car plant, opponents, scenarios, sensors and the referee.

Public surface::

    Simulator, SimSettings, OutcomeSettings      one scenario at a time (racing.sim.simulator)
    Scenario, ScenarioSettings, generate_scenario, practice   seeded scenarios, free practice
    Opponents, OpponentSettings, POLICIES         virtual opponents and their policies
    SensorSuite, SensorSettings, TruthFrame       simulated sensors with faults

    Vehicle, VehicleParams, VehicleStepResult   the plant (racing.sim.vehicle)
    SingleTrackFit, single_track_fit             matching S6.1 single-track parameters
    GGVEnvelope, ggv_envelope                     quasi-steady a_x-a_y envelope by speed
    STATE_NAMES, N_X                              plant state layout
    wheel_loads                                   quasi-static normal loads (fl, fr, rl, rr)

Also ``racing.sim.ggv.measure_plant_limits`` (open-loop manoeuvres) and ``racing.sim.tire``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from racing.sim.opponents import POLICIES, Opponents, OpponentSettings
from racing.sim.scenario import Scenario, ScenarioSettings, generate_scenario, practice
from racing.sim.sensors import SensorSettings, SensorSuite, TruthFrame
from racing.sim.simulator import OutcomeSettings, SimSettings, Simulator
from racing.sim.vehicle import (
    N_X,
    STATE_NAMES,
    SingleTrackFit,
    Vehicle,
    VehicleParams,
    VehicleStepResult,
    single_track_fit,
    wheel_loads,
)

if TYPE_CHECKING:
    from racing.sim.ggv import GGVEnvelope, ggv_envelope

_LAZY = ("GGVEnvelope", "ggv_envelope")


def __getattr__(name: str) -> Any:
    # racing.sim.ggv is imported on first use so that `python -m racing.sim.ggv` runs cleanly
    if name in _LAZY:
        from racing.sim import ggv

        return getattr(ggv, name)
    raise AttributeError(f"module 'racing.sim' has no attribute {name!r}")


__all__ = [
    "N_X",
    "POLICIES",
    "STATE_NAMES",
    "GGVEnvelope",
    "OpponentSettings",
    "Opponents",
    "OutcomeSettings",
    "Scenario",
    "ScenarioSettings",
    "SensorSettings",
    "SensorSuite",
    "SimSettings",
    "Simulator",
    "SingleTrackFit",
    "TruthFrame",
    "Vehicle",
    "VehicleParams",
    "VehicleStepResult",
    "generate_scenario",
    "ggv_envelope",
    "practice",
    "single_track_fit",
    "wheel_loads",
]
