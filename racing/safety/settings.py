"""Every threshold, window and timeout of the safety monitor (S9; STYLE 3).

The paper leaves them "platform-dependent ... configured according to sensor
characteristics" (S9). The defaults are for the project's A2RL-class car (≈ 71 m/s top
speed, 3 g braking) with the simulator's sensor suite: IMU 100 Hz, GNSS 20 Hz (60 ms
latency), LiDAR pose 10 Hz (100 ms latency), wheel speeds and optical speed 50 Hz.

Windows are time-based: ``W_*_s`` seconds of samples, however many arrived
(:mod:`racing.safety.window`). Thresholds on residual channels are keyed by the channel
name the localizer publishes (``gnss_pos``, ``lidar_psi`` …); a channel absent from the
table is not checked.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

__all__ = ["ResidualThreshold", "SafetySettings"]


@dataclass(frozen=True)
class ResidualThreshold:
    """δ_d,i and δ_c,i of eq. supp_residual_indicators for one channel i, in its units."""

    delta_d: float  # degradation threshold δ_d,i on |r_i|
    delta_c: float  # critical threshold δ_c,i on |r_i| (≥ δ_d,i; inf: never critical)
    unit: str = ""  # unit of |r_i|, for the reasons ("m", "rad", "m/s")
    wrap_angle: bool = False  # r_i is an angle: wrap to (−π, π] before taking |r_i|
    axes: tuple[int, ...] | None = None  # components of r_i that count (None: all)

    def __post_init__(self) -> None:
        if self.axes is not None and (not self.axes or min(self.axes) < 0):
            raise ValueError(f"residual axes must be non-negative indices, got {self.axes}")
        if not (self.delta_d > 0 and self.delta_c >= self.delta_d):
            raise ValueError(
                f"residual thresholds need 0 < delta_d <= delta_c, got "
                f"delta_d={self.delta_d}, delta_c={self.delta_c}"
            )


def _default_residual_thresholds() -> dict[str, ResidualThreshold]:
    horizontal = (0, 1)  # positions: x, y only (the localizer's are 3-D, z is not raced on)
    return {
        # GNSS RTK σ ≈ 0.02 m; the innovation also holds the prediction's uncertainty
        "gnss_pos": ResidualThreshold(0.5, 2.0, "m", axes=horizontal),
        "gnss_psi": ResidualThreshold(0.05, 0.15, "rad", wrap_angle=True),
        # LiDAR matching σ 0.05 m, ×6 in degraded stretches (0.3 m; single innovations
        # reach 1.2 m there in simulated laps): wider than GNSS
        "lidar_pos": ResidualThreshold(1.5, 3.0, "m", axes=horizontal),
        "lidar_psi": ResidualThreshold(0.05, 0.15, "rad", wrap_angle=True),
        # optical (Kistler-like) speed σ 0.03 m/s
        "optical_v": ResidualThreshold(0.5, 1.5, "m/s"),
        # wheel speed: front slip reaches ≈ 5 m/s under ABS braking at 70 m/s (as δ_kw);
        # wheels are in no critical set of eq. supp_residual_indicators: δ_c is unused
        "wheels_vx": ResidualThreshold(7.0, math.inf, "m/s"),
    }


@dataclass(frozen=True)
class SafetySettings:
    """Settings of :class:`racing.safety.SafetyMonitor`. Times are simulated seconds."""

    # S9.1 sensor dropout: s = 0 when the newest valid measurement is older than this
    # (age = now − t_meas, so a late message counts as silent too)
    timeout_imu_s: float = 0.06  # [s] IMU silent this long → s_IMU = 0 (6 samples)
    timeout_gnss_s: float = 0.15  # [s] GNSS position → s_GNSS = 0 (60 ms latency + 2 periods)
    timeout_lidar_s: float = 0.25  # [s] LiDAR pose → s_LiDAR = 0 (100 ms latency + 1.5 periods)
    timeout_wheels_s: float = 0.06  # [s] wheel speeds → s_whl = 0 (3 samples)
    timeout_kis_s: float = 0.06  # [s] optical speed → s_Kis = 0 (3 samples)
    lidar_min_fitness: float = 0.2  # [-] LiDAR poses with a worse match are not valid
    use_localizer_availability: bool = True  # also AND in the localizer's own flags

    # S9.2 velocity consistency, eq. supp_speed_consistency_emergency
    delta_kw: float = 7.0  # [m/s] δ_kw on e_kw = |v_x^Kis − v^whl| (ABS braking slip ≈ 5)
    delta_ke: float = 2.0  # [m/s] δ_ke on e_ke = |v_x^Kis − v^est| (trips in slides past ~20°)
    W_vel_s: float = 0.3  # [s] window W of the velocity checks (15 samples at 50 Hz)
    rho_vel: float = 0.5  # [-] ratio ρ: true when more than this share of W exceeds δ
    pair_max_dt_s: float = 0.02  # [s] largest t_meas gap between two paired speeds

    # S9.3 residual consistency, eq. supp_residual_indicators / supp_residual_based_mode
    residual_thresholds: Mapping[str, ResidualThreshold] = field(
        default_factory=_default_residual_thresholds
    )  # δ_d,i, δ_c,i by channel name
    W_res_s: float = 0.5  # [s] window W of the residual checks (10 GNSS, 5 LiDAR samples)
    rho_res: float = 0.5  # [-] ratio ρ of the residual checks
    timeout_residuals_s: float = 0.1  # [s] no state/residuals (50 Hz) this long → E-stop
    min_samples: int = 3  # [-] a window with fewer samples is never "exceeded"

    # S9.4 merge and hysteresis
    relax_hold_s: float = 1.0  # [s] target below the mode this long → relax one level
    arm_hold_s: float = 0.2  # [s] start-up: every check clear this long → leave E-stop
    estop_latch: bool = True  # an Emergency stop relaxes only at standstill
    v_standstill: float = 0.5  # [m/s] standstill: every fresh speed source below this

    # fleet (not in the paper, DESIGN §6)
    fleet_timeout_s: float = 0.3  # [s] no output or health this long → service missing
    fleet_critical: tuple[str, ...] = ("localizer", "controller")  # missing → E-stop
    fleet_degrading: tuple[str, ...] = ("planner",)  # missing → Degradation

    # operator requests (DESIGN §6)
    request_max_age_s: float = 2.0  # [s] |now − stamp| above this → request refused

    def __post_init__(self) -> None:
        positive = {
            "timeout_imu_s": self.timeout_imu_s,
            "timeout_gnss_s": self.timeout_gnss_s,
            "timeout_lidar_s": self.timeout_lidar_s,
            "timeout_wheels_s": self.timeout_wheels_s,
            "timeout_kis_s": self.timeout_kis_s,
            "delta_kw": self.delta_kw,
            "delta_ke": self.delta_ke,
            "W_vel_s": self.W_vel_s,
            "pair_max_dt_s": self.pair_max_dt_s,
            "W_res_s": self.W_res_s,
            "timeout_residuals_s": self.timeout_residuals_s,
            "fleet_timeout_s": self.fleet_timeout_s,
            "request_max_age_s": self.request_max_age_s,
            "v_standstill": self.v_standstill,
        }
        for name, value in positive.items():
            if not value > 0:  # also refuses NaN
                raise ValueError(f"SafetySettings.{name} must be > 0, got {value}")
        for name, value in (("relax_hold_s", self.relax_hold_s), ("arm_hold_s", self.arm_hold_s)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"SafetySettings.{name} must be finite and >= 0, got {value}")
        for name, value in (("rho_vel", self.rho_vel), ("rho_res", self.rho_res)):
            if not 0 <= value < 1:
                raise ValueError(f"SafetySettings.{name} must be in [0, 1), got {value}")
        if self.min_samples < 1:
            raise ValueError(f"SafetySettings.min_samples must be >= 1, got {self.min_samples}")
        if not 0 <= self.lidar_min_fitness <= 1:
            raise ValueError(
                f"SafetySettings.lidar_min_fitness must be in [0, 1], got {self.lidar_min_fitness}"
            )
        for name, th in self.residual_thresholds.items():
            if not isinstance(th, ResidualThreshold):
                raise ValueError(
                    f"SafetySettings.residual_thresholds[{name!r}] must be a ResidualThreshold"
                )
        both = set(self.fleet_critical) & set(self.fleet_degrading)
        if both:
            raise ValueError(
                f"services {sorted(both)} are in both fleet_critical and fleet_degrading"
            )
