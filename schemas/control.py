"""Controller messages (S6): the command u = [a_x, δ] and diagnostics."""

from __future__ import annotations

from enum import StrEnum

from pydantic import Field

from .base import Message

__all__ = ["ControlCommand", "ControlDiagnostics", "ControlStatus"]


class ControlStatus(StrEnum):
    tracking = "tracking"
    degraded = "degraded"
    emergency_stop = "emergency_stop"
    stale_inputs = "stale_inputs"


class ControlCommand(Message):
    """u_t of eq. supp_control_input. ``header.stamp`` is the cycle's time t."""

    SCHEMA_VERSION = (1, 1)

    a_x: float  # [m/s²] commanded longitudinal acceleration
    delta: float  # [rad] front steering angle, left positive
    status: ControlStatus = ControlStatus.tracking
    # [s] stamp of the ego state u_t was computed from (0: none): the simulator's lag of the
    # whole loop, sensors → localizer → controller → actuators, is its time minus this
    state_stamp: float = 0.0


class ControlDiagnostics(Message):
    """One controller cycle: solver figures and limit utilisations (S3.2, S6.6)."""

    controller: str  # cilqr | osqp_mpc | emergency
    solve_ms: float  # [ms]
    iterations: int
    cost: float
    converged: bool
    e_y: float  # [m] lateral tracking error
    e_v: float  # [m/s] speed tracking error
    yaw_rate_err: float  # [rad/s] r − r_des, eq. supp_desired_yaw_rate
    eta_env: float  # [-] eq. supp_eta_env
    eta_tire: float = 0.0  # [-] eq. supp_tire_limit_utilization
    eta_control: float = 0.0  # [-] eq. supp_controller_limit_utilization
    eta_stability: float = 0.0  # [-] eq. supp_stability_limit_utilization
    eta_lim: float = 0.0  # [-] eq. supp_hybrid_limit_utilization
    status: ControlStatus = ControlStatus.tracking
    stale: list[str] = Field(default_factory=list)  # inputs that were stale this cycle
