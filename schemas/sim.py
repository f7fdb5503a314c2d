"""Simulator messages: clock, ground truth, episode, track, control (S8.3)."""

from __future__ import annotations

from enum import StrEnum
from typing import Literal, get_args

from pydantic import Field

from .base import Message, NDArray, Struct

__all__ = [
    "SENSOR_NAMES",
    "Clock",
    "Episode",
    "EpisodeStatus",
    "GroundTruth",
    "SensorFault",
    "SensorName",
    "SimCommand",
    "SimControlReply",
    "SimControlRequest",
    "TrackGeometry",
    "TrackRequest",
    "VehicleTruth",
]


class Clock(Message):
    """Simulated time (``header.stamp``) and how fast it runs (DESIGN §3)."""

    rate: float = 1.0  # [-] simulated seconds per wall second; 0 while paused
    running: bool = True  # False while paused or stopped


class VehicleTruth(Struct):
    """True state of one car. ``id`` 0 is the ego car."""

    id: int
    x: float  # [m] world frame, centre of gravity
    y: float  # [m]
    psi: float  # [rad]
    vx: float  # [m/s] body frame
    vy: float  # [m/s]
    r: float  # [rad/s]
    a_x: float = 0.0  # [m/s²] body frame
    a_y: float = 0.0  # [m/s²]
    delta: float = 0.0  # [rad] actual front steering angle
    s: float = 0.0  # [m] track progress, [0, L)
    l: float = 0.0  # [m] lateral offset, left positive  # noqa: E741
    length: float = 5.0  # [m] bounding box
    width: float = 1.9  # [m]
    behaviour: str = ""  # opponents: hold_line | defend | yield | compete


class GroundTruth(Message):
    """All cars' true states (S8.3), for evaluation and the ground-truth perception mode."""

    ego: VehicleTruth
    opponents: list[VehicleTruth] = Field(default_factory=list)
    mu: float = 1.0  # [-] road friction coefficient of the scenario
    tire_temp_c: NDArray | None = Field(
        default=None, description="(4,) true tire temperatures [°C]"
    )


class EpisodeStatus(StrEnum):
    idle = "idle"
    running = "running"
    success = "success"
    collision = "collision"
    boundary = "boundary"
    instability = "instability"
    stopped = "stopped"


class Episode(Message):
    """State and outcome of the current scenario or practice session (S8.3, S8.5)."""

    episode_id: int
    seed: int
    kind: Literal["scenario", "practice"] = "scenario"
    track: str
    status: EpisodeStatus
    t: float  # [s] time since the episode started
    horizon_s: float = 20.0  # [s] scenario length
    n_opponents: int = 0
    mu: float = 1.0  # [-]
    reason: str = ""  # why it ended, in words
    metrics: dict[str, float] = Field(
        default_factory=dict,
        description="per-trial metrics: safe_distance_m, v_avg_mps, v_max_mps, overtakes, ...",
    )


class TrackGeometry(Message):
    """A closed track, sampled along the centerline (reply to ``sim/track``)."""

    name: str
    length: float  # [m]
    s: NDArray = Field(description="(N,) arc length [m]")
    x: NDArray = Field(description="(N,) centerline x [m]")
    y: NDArray = Field(description="(N,) centerline y [m]")
    psi: NDArray = Field(description="(N,) centerline heading [rad]")
    kappa: NDArray = Field(description="(N,) signed curvature [1/m], left positive")
    w_left: NDArray = Field(description="(N,) distance to the left edge [m]")
    w_right: NDArray = Field(description="(N,) distance to the right edge [m]")
    raceline: NDArray | None = Field(
        default=None, description="(M, 7) optional racing line: s, x, y, psi, kappa, v, a_x"
    )


class TrackRequest(Message):
    """Query payload for ``sim/track`` (empty: the current track)."""

    name: str = ""  # empty for the track being driven


SensorName = Literal[
    "imu",
    "gnss",
    "gnss_heading",
    "lidar_pose",
    "lidar",
    "radar",
    "wheels",
    "optical_speed",
    "tires",
]
"""The sensors of the car; each publishes on ``sensors/{name}``."""

SENSOR_NAMES: tuple[str, ...] = get_args(SensorName)


class SensorFault(Struct):
    """A fault on one sensor, in a scenario or injected at run time (S9)."""

    sensor: SensorName
    kind: Literal["dropout", "bias", "delay", "outlier", "noise"]
    start: float = 0.0  # [s] episode time at which the fault starts
    duration: float = float("inf")  # [s]
    magnitude: float = 0.0  # bias [unit of the channel], delay [s], outlier jump [m], noise factor
    probability: float = 1.0  # [-] per-sample probability for outliers


class SimCommand(StrEnum):
    reset = "reset"
    start = "start"
    stop = "stop"
    pause = "pause"
    resume = "resume"
    set_rate = "set_rate"
    inject_fault = "inject_fault"
    clear_faults = "clear_faults"
    practice = "practice"


class SimControlRequest(Message):
    """Query payload for ``sim/control``."""

    command: SimCommand
    seed: int | None = None  # reset: scenario seed (None: next in the loop)
    track: str | None = None  # reset/practice: track name
    n_opponents: int | None = None  # reset: override the generator's 2–4
    rate: float | None = None  # set_rate: real-time factor
    fault: SensorFault | None = None  # inject_fault


class SimControlReply(Message):
    ok: bool
    message: str = ""
    episode_id: int | None = None
