"""The racing simulator (S8.3): car plant, opponents, scenarios, sensors and the referee.

Public surface::

    Simulator, SimSettings, OutcomeSettings      one scenario at a time (racing.sim.simulator)
    Scenario, ScenarioSettings, generate_scenario, practice   seeded scenarios, free practice
    Opponents, OpponentSettings, POLICIES         virtual opponents and their policies
    SensorSuite, SensorSettings, TruthFrame       simulated sensors with faults

    Vehicle, VehicleStepResult                    the double-track plant (racing.sim.vehicle)
    STATE_NAMES, N_X                              plant state layout
    GGVEnvelope, ggv_envelope, measure_plant_limits
                                                  the plant's quasi-steady a_x-a_y envelope by
                                                  speed and its open-loop manoeuvres (ggv)
    Box, boxes_overlap                            the referee's oriented boxes (simulator)

The car's parameters, wheel loads and tire (``VehicleParams``, ``wheel_loads``,
``racing.vehicle.tire``) are :mod:`racing.vehicle`'s; the plant steps them.
"""

from __future__ import annotations

from racing.sim.ggv import GGVEnvelope, ggv_envelope, measure_plant_limits
from racing.sim.opponents import POLICIES, Opponents, OpponentSettings
from racing.sim.scenario import Scenario, ScenarioSettings, generate_scenario, practice
from racing.sim.sensors import SensorSettings, SensorSuite, TruthFrame
from racing.sim.simulator import Box, OutcomeSettings, SimSettings, Simulator, boxes_overlap
from racing.sim.vehicle import N_X, STATE_NAMES, Vehicle, VehicleStepResult

__all__ = [
    "N_X",
    "POLICIES",
    "STATE_NAMES",
    "Box",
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
    "TruthFrame",
    "Vehicle",
    "VehicleStepResult",
    "boxes_overlap",
    "generate_scenario",
    "ggv_envelope",
    "measure_plant_limits",
    "practice",
]
