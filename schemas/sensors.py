"""Sensor messages (S1.1, S2.2). Frames and signs follow docs/conventions.md.

Every sensor message has ``t_meas``: the simulated time at which the quantity
was measured. ``header.stamp`` is when it was published; for late sensors
(RTK GNSS, LiDAR map matching) ``stamp - t_meas`` is the delay the localizer
must handle (S2.3).
"""

from __future__ import annotations

from enum import StrEnum

from pydantic import Field

from .base import Message, NDArray

__all__ = [
    "Gnss",
    "GnssFix",
    "GnssHeading",
    "Imu",
    "LidarPose",
    "LidarScan",
    "OpticalSpeed",
    "RadarScan",
    "TireTemperatures",
    "WheelSpeeds",
]


class Imu(Message):
    """Body-frame specific force and angular rate (S2.1, eq. supp_disc_model inputs)."""

    t_meas: float  # [s] measurement time
    acc: NDArray = Field(description="(3,) specific force f_b in the body frame [m/s²]")
    gyro: NDArray = Field(description="(3,) angular rate ω_b in the body frame [rad/s]")


class GnssFix(StrEnum):
    rtk_fixed = "rtk_fixed"
    rtk_float = "rtk_float"
    single = "single"
    none = "none"


class Gnss(Message):
    """RTK GNSS antenna position in the world frame (S2.2), arriving late."""

    t_meas: float  # [s] measurement time (earlier than header.stamp)
    p: NDArray = Field(description="(3,) antenna position x, y, z in the world frame [m]")
    sigma: NDArray = Field(
        description="(3,) one-sigma accuracy per axis reported by the receiver [m]"
    )
    fix: GnssFix = GnssFix.rtk_fixed


class GnssHeading(Message):
    """Dual-antenna GNSS heading (S2.2)."""

    t_meas: float  # [s]
    psi: float  # [rad] heading of the antenna baseline, world frame, (−π, π]
    sigma: float  # [rad] one-sigma


class LidarPose(Message):
    """Pose from LiDAR scan-to-map matching (S2.2): position and heading."""

    t_meas: float  # [s] time of the scan that was matched
    p: NDArray = Field(description="(3,) position of the LiDAR in the world frame [m]")
    psi: float  # [rad] heading, world frame
    sigma_p: float  # [m] one-sigma horizontal position accuracy
    sigma_psi: float  # [rad] one-sigma heading accuracy
    fitness: float = 1.0  # [-] match quality in [0, 1]; low in degraded stretches


class LidarScan(Message):
    """One LiDAR sweep in the sensor frame (S2.5)."""

    t_meas: float  # [s]
    sensor: str = "lidar_top"  # mount name, see the sim's sensor settings
    points: NDArray = Field(
        description="(N, 4) float32 x, y, z [m], intensity [-] in the sensor frame"
    )
    mount: NDArray = Field(description="(4,) sensor pose in the body frame: x, y, z [m], yaw [rad]")


class RadarScan(Message):
    """One 4D radar frame: sparse points with Doppler (S2.5)."""

    t_meas: float  # [s]
    sensor: str = "radar_front"
    points: NDArray = Field(
        description="(N, 5) float32 x, y, z [m], radial velocity [m/s], rcs [dBsm], sensor frame"
    )
    mount: NDArray = Field(description="(4,) sensor pose in the body frame: x, y, z [m], yaw [rad]")


class WheelSpeeds(Message):
    """Wheel-speed sensors (S2.2, S9.2), order fl, fr, rl, rr."""

    t_meas: float  # [s]
    omega: NDArray = Field(description="(4,) wheel angular speed [rad/s]")
    radius: float  # [m] effective rolling radius used to turn omega into speed


class OpticalSpeed(Message):
    """Kistler-like optical ground-speed sensor, body frame (S2.2, S9.2)."""

    t_meas: float  # [s]
    vx: float  # [m/s]
    vy: float  # [m/s]


class TireTemperatures(Message):
    """Tire surface temperatures, order fl, fr, rl, rr (S4.3, eq. supp_adaptive_factor)."""

    t_meas: float  # [s]
    temp_c: NDArray = Field(description="(4,) tire temperature [°C]")
