"""Controllers by name (STYLE 7): ``cilqr`` | ``osqp_mpc``.

The solvers' own defaults are generic; :data:`CAR_TUNING` holds the settings tuned for the
simulated A2RL car on its racing line (docs/control.md, "Lap results"), which the
controller service uses.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from racing.vehicle.single_track import SingleTrackParams

from .base import TrackingController

__all__ = ["CAR_TUNING", "CONTROLLERS", "make_controller"]

#: name → "module:factory"; each factory takes the single-track parameters
CONTROLLERS: dict[str, str] = {
    "cilqr": "racing.control.cilqr:CiLQR",
    "osqp_mpc": "racing.control.mpc_osqp:OsqpMPC",
}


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
    target = CONTROLLERS.get(name)
    if target is None:
        raise ValueError(f"unknown controller {name!r}; known: {sorted(CONTROLLERS)}")
    module_name, _, attr = target.partition(":")
    module = importlib.import_module(module_name)
    factory: Callable[..., TrackingController] = getattr(module, attr)
    overrides = CAR_TUNING.get(name, {}) if tuned else {}
    if not overrides:
        return factory(params=params)
    settings_cls = {"cilqr": "CiLQRSettings", "osqp_mpc": "MPCSettings"}[name]
    return factory(params=params, settings=getattr(module, settings_cls)(**overrides))
