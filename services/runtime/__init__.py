"""The runtime: nodes hosted on a deterministic LocalBus or on Zenoh (DESIGN §3)."""

from .bus import Bus
from .local import LocalBus, TraceEntry
from .node import Node, Publisher, Queryable, Subscription, Timer, package_version
from .rate import RateGovernor, RateGovernorSettings
from .run import add_fleet_args, run_node, setup_logging
from .zenoh_bus import (
    ScaledWallClock,
    SimClock,
    ZenohBus,
    ZenohSettings,
    ingress_limits,
    zenoh_config,
)

__all__ = [
    "Bus",
    "LocalBus",
    "Node",
    "Publisher",
    "Queryable",
    "RateGovernor",
    "RateGovernorSettings",
    "ScaledWallClock",
    "SimClock",
    "Subscription",
    "Timer",
    "TraceEntry",
    "ZenohBus",
    "ZenohSettings",
    "add_fleet_args",
    "ingress_limits",
    "package_version",
    "run_node",
    "setup_logging",
    "zenoh_config",
]
