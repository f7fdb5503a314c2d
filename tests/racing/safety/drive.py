"""A deterministic feed for the safety monitor: a car at constant speed with the simulator's
sensor rates, a localizer publishing residuals and a fleet publishing health.

Time runs in integer ticks of 1 ms so every stream fires on exact instants. Each test
changes the knobs (``silent``, ``bias``, ``residual_bias``, ``services``) between runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from racing.safety import SafetyDecision, SafetyMonitor, SafetySettings
from schemas import (
    Gnss,
    Header,
    Imu,
    LidarPose,
    Message,
    OpticalSpeed,
    ResidualChannel,
    Residuals,
    SensorAvailability,
    WheelSpeeds,
)

TICK = 0.001  # [s]
# sensor → (period [ticks], latency [s])
STREAMS = {
    "imu": (5, 0.0),
    "gnss": (50, 0.06),
    "lidar_pose": (100, 0.1),
    "wheels": (10, 0.0),
    "optical_speed": (10, 0.0),
}
RADIUS = 0.33  # [m]
# residual channel → (group, sensor that produces it, dimension)
CHANNELS = {
    "gnss_pos": ("gnss", "gnss", 3),  # positions are 3-D, as the localizer's
    "gnss_psi": ("gnss", "gnss", 1),
    "lidar_pos": ("lidar", "lidar_pose", 3),
    "lidar_psi": ("lidar", "lidar_pose", 1),
    "optical_v": ("kis", "optical_speed", 2),
    "wheels_vx": ("wheels", "wheels", 1),
}


@dataclass
class Drive:
    """Feeds ``monitor``; ``run(seconds)`` advances and returns the decisions at 50 Hz."""

    monitor: SafetyMonitor = field(default_factory=lambda: SafetyMonitor(SafetySettings()))
    v: float = 50.0  # [m/s] true speed
    seed: int = 0
    silent: set[str] = field(default_factory=set)  # sensors that publish nothing
    bias: dict[str, float] = field(default_factory=dict)  # "kis" | "wheels" | "est" [m/s]
    residual_bias: dict[str, float] = field(default_factory=dict)  # channel → added |r|
    services: dict[str, bool | None] = field(
        default_factory=lambda: {"localizer": True, "controller": True, "planner": True}
    )  # healthy flag; None: publishes no health
    localizer: bool = True  # publishes state/residuals
    loc_reports_all: bool = False  # the localizer's flags claim every sensor available
    loc_unavailable: set[str] = field(default_factory=set)  # flags it reports False anyway
    extra_channels: list[ResidualChannel] = field(default_factory=list)  # sent every time
    tick: int = 0

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    @property
    def t(self) -> float:
        return self.tick * TICK

    def run(self, seconds: float) -> list[SafetyDecision]:
        out = []
        for _ in range(round(seconds / TICK)):
            self.tick += 1
            self._step()
            if self.tick % 20 == 0:
                out.append(self.monitor.evaluate(self.t))
        return out

    def _step(self) -> None:
        t, k = self.t, self.tick
        fired = []
        for name, (period, latency) in STREAMS.items():
            if k % period == 0 and name not in self.silent:
                self.monitor.on_sensor(name, t, self._message(name, t - latency))
                fired.append(name)
        if self.localizer and k % 10 == 0:
            self.monitor.on_residuals(t, self._residuals(t))
        if k % 100 == 0:  # the services' outputs (≥ 10 Hz) and health show them alive
            for name, healthy in self.services.items():
                if healthy is not None:
                    self.monitor.on_service(name, t, healthy)

    def _noise(self, sigma: float, n: int = 1) -> np.ndarray:
        return self.rng.normal(0.0, sigma, n)

    def _message(self, name: str, t_meas: float) -> Message:
        v = self.v
        if name == "imu":
            return Imu(t_meas=t_meas, acc=np.array([0.0, 0.0, 9.81]), gyro=np.zeros(3))
        if name == "gnss":
            p = np.array([v * t_meas, 0.0, 0.0])
            return Gnss(t_meas=t_meas, p=p, sigma=np.full(3, 0.02))
        if name == "lidar_pose":
            p = np.array([v * t_meas, 0.0, 0.0])
            return LidarPose(t_meas=t_meas, p=p, psi=0.0, sigma_p=0.05, sigma_psi=0.003)
        if name == "wheels":
            v_w = v + self.bias.get("wheels", 0.0)
            omega = (v_w + self._noise(0.05, 4)) / RADIUS
            return WheelSpeeds(t_meas=t_meas, omega=omega, radius=RADIUS)
        vx = v + self.bias.get("kis", 0.0) + float(self._noise(0.03)[0])
        return OpticalSpeed(t_meas=t_meas, vx=vx, vy=0.0)

    def _residuals(self, t: float) -> Residuals:
        channels = []
        for name, (group, sensor, dim) in CHANNELS.items():
            period, latency = STREAMS[sensor]
            if sensor in self.silent:
                continue
            t_meas = (self.tick - self.tick % period) * TICK - latency
            r = self._noise(0.01, dim)
            r[0] += self.residual_bias.get(name, 0.0)
            channels.append(
                ResidualChannel(
                    name=name,
                    group=group,
                    t_meas=t_meas,
                    innovation=r,
                    nis=float(r @ r),
                    huber_weight=np.ones(dim),
                )
            )
        gone = set() if self.loc_reports_all else self.silent
        sensors = {"imu": "imu", "gnss": "gnss", "lidar": "lidar_pose"}
        sensors |= {"wheels": "wheels", "kis": "optical_speed"}
        flags = {f: s not in gone and f not in self.loc_unavailable for f, s in sensors.items()}
        return Residuals(
            header=Header(stamp=t),
            channels=channels + self.extra_channels,
            availability=SensorAvailability(**flags),
            v_est=self.v + self.bias.get("est", 0.0),
        )


def modes(decisions: list[SafetyDecision]) -> list[int]:
    """The mode of each decision, as integers (for compact asserts)."""
    return [int(d.mode) for d in decisions]
