"""Controllers by name (STYLE 7): :data:`CONTROLLERS`, the one list (``cilqr``, ``osqp_mpc``).

The solvers' own defaults are generic; :data:`CAR_TUNING` holds the settings tuned for the
simulated A2RL car on its racing line (docs/control.md, "Lap results"), which the
controller service uses.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from racing.vehicle.single_track import SingleTrackParams

from .base import TrackingController

__all__ = [
    "CAR_TUNING",
    "CONTROLLERS",
    "CONTROLLER_NAMES",
    "ControllerEntry",
    "check_controller",
    "make_controller",
]


@dataclass(frozen=True)
class ControllerEntry:
    """Where a controller lives: ``module:factory`` and its settings class in that module."""

    target: str  # "module:factory"; the factory takes the single-track parameters
    settings: str  # name of the factory's settings class in the same module


#: name → entry: the one list of the controllers (settings, services and benchmarks read it)
CONTROLLERS: dict[str, ControllerEntry] = {
    "cilqr": ControllerEntry("racing.control.cilqr:CiLQR", "CiLQRSettings"),
    "osqp_mpc": ControllerEntry("racing.control.mpc_osqp:OsqpMPC", "MPCSettings"),
}

#: the controller names, in registry order (``--controller`` choices)
CONTROLLER_NAMES: tuple[str, ...] = tuple(CONTROLLERS)


def check_controller(name: str) -> str:
    """``name`` if it is registered; otherwise a ValueError that lists the known names."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(CONTROLLER_NAMES)}")
    return name


#: name → settings overrides for the car (field → value of CiLQRSettings / MPCSettings)
CAR_TUNING: dict[str, dict[str, Any]] = {
    # a stiffer lateral weight and a sharper road barrier: the racing line runs 0.5 m from
    # the edges, where the generic (1, 4) barrier pulls the car 5 cm off the line
    "cilqr": {"q_lat": 20.0, "barrier_road": (1.0, 10.0)},
    "osqp_mpc": {},
}


def make_controller(
    name: str, params: SingleTrackParams, *, tuned: bool = True
) -> TrackingController:
    """The controller registered under ``name`` (with the car's tuning unless ``tuned`` is
    False); unknown names list the known ones."""
    entry = CONTROLLERS[check_controller(name)]
    module_name, _, attr = entry.target.partition(":")
    module = importlib.import_module(module_name)
    factory: Callable[..., TrackingController] = getattr(module, attr)
    overrides = CAR_TUNING.get(name, {}) if tuned else {}
    if not overrides:
        return factory(params=params)
    return factory(params=params, settings=getattr(module, entry.settings)(**overrides))
