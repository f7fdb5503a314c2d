"""Controllers (S6): CiLQR, the OSQP MPC alternative, the pure-pursuit baseline, the loop.

Public surface::

    ControlLoop, ControlLoopSettings, EgoSample     the fixed-rate tracking loop (loop)
    CiLQR, CiLQRSettings                            constrained iLQR, S6.3-S6.6 (cilqr)
    OsqpMPC, MPCSettings                            LTV MPC on OSQP (mpc_osqp)
    PurePursuit, PurePursuitSettings                geometric baseline (pure_pursuit)
    CONTROLLERS, make_controller                    variants by name (registry)
    line_points                                     a reference line as path points (reference)

The single-track model they share is :mod:`racing.vehicle`'s.
"""

from racing.control.cilqr import CiLQR, CiLQRSettings
from racing.control.loop import ControlLoop, ControlLoopSettings, EgoSample
from racing.control.mpc_osqp import MPCSettings, OsqpMPC
from racing.control.pure_pursuit import PurePursuit, PurePursuitSettings
from racing.control.reference import line_points
from racing.control.registry import CONTROLLERS, make_controller

__all__ = [
    "CONTROLLERS",
    "CiLQR",
    "CiLQRSettings",
    "ControlLoop",
    "ControlLoopSettings",
    "EgoSample",
    "MPCSettings",
    "OsqpMPC",
    "PurePursuit",
    "PurePursuitSettings",
    "line_points",
    "make_controller",
]
