"""Simulated sensors (S1.1, S2.2): IMU, RTK GNSS, dual-antenna heading, LiDAR map-matching
pose, wheel speeds, optical ground speed, tire temperatures, LiDAR point clouds and 4D radar.

Each sensor samples the true state at its own rate, adds its own noise (and bias random
walk for the IMU), and releases the measurement after its latency, stamped with the
measurement time ``t_meas``. Faults (:class:`schemas.SensorFault`) — dropout, bias, extra
delay, outliers, extra noise — can be set by a scenario or injected at run time.

The suite is driven by :meth:`SensorSuite.step` once per physics step with a
:class:`TruthFrame`; it returns the ``(topic, message)`` pairs due at that instant.
Frames follow docs/conventions.md (world ENU, body x forward / y left / z up). The ground
is the plane z = 0; cars are boxes standing on it.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from racing.geometry import wrap_angle
from schemas import (
    Gnss,
    GnssHeading,
    Imu,
    LidarPose,
    LidarScan,
    Message,
    OpticalSpeed,
    RadarScan,
    SensorFault,
    TireTemperatures,
    WheelSpeeds,
)
from schemas.sim import SENSOR_NAMES

__all__ = [
    "SENSOR_NAMES",
    "BoxTruth",
    "G",
    "LidarSettings",
    "RadarSettings",
    "SensorSettings",
    "SensorSuite",
    "TruthFrame",
    "raycast_scene",
]

G = 9.81  # [m/s²]


class BoxTruth(NamedTuple):
    """An opponent as the sensors see it: a box on the ground, world frame."""

    id: int
    x: float  # [m] centre
    y: float  # [m]
    psi: float  # [rad]
    vx_w: float  # [m/s] world-frame velocity
    vy_w: float  # [m/s]
    length: float = 5.0  # [m]
    width: float = 1.9  # [m]
    height: float = 1.0  # [m]


@dataclass(frozen=True)
class TruthFrame:
    """The true ego state at one physics instant (body frame per docs/conventions.md)."""

    t: float  # [s] simulated time
    x: float  # [m] CG, world frame
    y: float  # [m]
    psi: float  # [rad]
    vx: float  # [m/s] body frame
    vy: float  # [m/s]
    r: float  # [rad/s]
    a_x: float  # [m/s²] body-frame acceleration (kinematic, gravity excluded)
    a_y: float  # [m/s²]
    omega: tuple[float, float, float, float]  # [rad/s] wheel spin fl, fr, rl, rr
    wheel_radius: float  # [m]
    tire_temp_c: tuple[float, float, float, float]  # [°C]
    s: float = 0.0  # [m] track progress (for degraded LiDAR-matching stretches)
    opponents: tuple[BoxTruth, ...] = ()


@dataclass(frozen=True)
class LidarSettings:
    """A 360° spinning LiDAR: ``channels`` × ``columns`` rays per sweep."""

    rate_hz: float = 10.0  # [Hz] sweep rate
    channels: int = 32  # [-] vertical beams
    columns: int = 1024  # [-] azimuth steps per sweep (32 × 1024 = 32768 rays)
    el_min_deg: float = -16.0  # [deg] lowest beam
    el_max_deg: float = 4.0  # [deg] highest beam
    range_max: float = 120.0  # [m]
    range_min: float = 1.0  # [m] the car's own body
    sigma_range: float = 0.02  # [m] range noise
    mount: tuple[float, float, float, float] = (0.5, 0.0, 1.1, 0.0)  # x, y, z [m], yaw [rad]
    latency: float = 0.05  # [s] sweep end to publication


@dataclass(frozen=True)
class RadarSettings:
    """A front 4D radar: a few points per visible target, with Doppler."""

    rate_hz: float = 20.0  # [Hz]
    fov_deg: float = 120.0  # [deg] horizontal field of view
    range_max: float = 200.0  # [m]
    points_per_target: int = 8  # [-] at 20 m; fewer far away
    clutter_points: int = 6  # [-] static returns from the surroundings
    sigma_pos: float = 0.15  # [m]
    sigma_vel: float = 0.1  # [m/s] Doppler noise
    mount: tuple[float, float, float, float] = (2.0, 0.0, 0.4, 0.0)  # x, y, z [m], yaw [rad]
    latency: float = 0.03  # [s]


@dataclass(frozen=True)
class SensorSettings:
    """Rates, noise and latencies of the whole suite (S1.1, S2.2)."""

    imu_hz: float = 100.0  # [Hz] (DESIGN: 100–200 Hz; 100 halves the fleet's busiest stream)
    imu_sigma_acc: float = 0.05  # [m/s²] white noise per sample
    imu_sigma_gyro: float = 0.002  # [rad/s]
    imu_bias_rw_acc: float = 0.002  # [m/s²/√s] bias random walk
    imu_bias_rw_gyro: float = 2e-5  # [rad/s/√s]
    imu_bias0_acc: float = 0.05  # [m/s²] one-sigma initial bias
    imu_bias0_gyro: float = 0.001  # [rad/s]
    gnss_hz: float = 20.0  # [Hz]
    gnss_sigma: float = 0.02  # [m] RTK fixed, horizontal
    gnss_sigma_z: float = 0.04  # [m]
    gnss_delay: float = 0.06  # [s] measurement to arrival
    gnss_lever: tuple[float, float] = (0.0, 0.0)  # [m] antenna in the body frame
    heading_hz: float = 20.0  # [Hz]
    heading_sigma: float = 0.004  # [rad]
    heading_delay: float = 0.06  # [s]
    lidar_pose_hz: float = 10.0  # [Hz]
    lidar_pose_sigma: float = 0.05  # [m]
    lidar_pose_sigma_psi: float = 0.003  # [rad]
    lidar_pose_delay: float = 0.1  # [s] scan + matching time
    degraded_factor: float = 6.0  # [-] noise factor inside degraded stretches
    degraded: tuple[tuple[float, float], ...] = ()  # [m] (s_start, s_end) stretches
    wheels_hz: float = 50.0  # [Hz]
    wheels_sigma_rel: float = 0.003  # [-] relative noise
    optical_hz: float = 50.0  # [Hz]
    optical_sigma: float = 0.03  # [m/s]
    tires_hz: float = 10.0  # [Hz]
    tires_sigma: float = 0.5  # [°C]
    lidar: LidarSettings = field(default_factory=LidarSettings)
    radar: RadarSettings = field(default_factory=RadarSettings)
    point_clouds: bool = True  # False: skip LiDAR and radar (physics-only runs)


def _slab(
    lo: NDArray[np.float64], ld: NDArray[np.float64], half: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Entry distance of rays (origin ``lo`` (3,), dirs ``ld`` (N, 3)) into the box
    |x| ≤ half_x, |y| ≤ half_y, 0 ≤ z ≤ 2 half_z; ``inf`` where a ray misses."""
    safe = np.where(np.abs(ld) < 1e-12, 1e-12, ld)
    inv = 1.0 / safe
    centre = np.array([0.0, 0.0, half[2]])
    t1 = (centre - half - lo) * inv
    t2 = (centre + half - lo) * inv
    tmin = np.minimum(t1, t2).max(axis=1)
    tmax = np.maximum(t1, t2).min(axis=1)
    return np.where((tmax >= tmin) & (tmin > 0.0), tmin, np.inf)


def lidar_rays(st: LidarSettings) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The sweep's ray directions (N, 3) in the sensor frame and their azimuths (N,) [rad]:
    ``channels`` elevations × ``columns`` azimuths, elevation-major."""
    el = np.deg2rad(np.linspace(st.el_min_deg, st.el_max_deg, st.channels))
    az = np.linspace(-math.pi, math.pi, st.columns, endpoint=False)
    E, A = np.meshgrid(el, az, indexing="ij")
    dirs = np.column_stack(
        (
            np.cos(E).ravel() * np.cos(A).ravel(),
            np.cos(E).ravel() * np.sin(A).ravel(),
            np.sin(E).ravel(),
        )
    )
    return dirs, A.ravel().copy()


def raycast_scene(
    origin: NDArray[np.float64],
    dirs: NDArray[np.float64],
    boxes: list[tuple[float, float, float, float, float, float]],
    range_max: float,
    *,
    az: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """First hit of each ray with the ground plane z = 0 or a box.

    Args:
        origin: (3,) ray origin; boxes are given relative to its x, y [m].
        dirs: (N, 3) unit directions.
        boxes: per box (x, y, yaw, length, width, height) relative to the origin's x, y,
            standing on z = 0.
        range_max: [m] hits farther than this are dropped.
        az: (N,) optional azimuth of each ray [rad]; when given, only rays inside a box's
            angular extent are tested against it (same result, much faster).

    Returns:
        t (N,) hit distance [m] (``inf``: no hit) and hit (N,) index: −1 ground, −2 none,
        k ≥ 0 box k.
    """
    n = dirs.shape[0]
    dz = dirs[:, 2]
    down = dz < -1e-9
    t = np.where(down, -origin[2] / np.where(down, dz, -1.0), np.inf)
    t[t > range_max] = np.inf
    hit = np.where(np.isfinite(t), -1, -2).astype(np.int64)
    for k, (bx, by, yaw, length, width, height) in enumerate(boxes):
        dist = math.hypot(bx, by)
        radius = 0.5 * math.hypot(length, width)
        if dist - radius > range_max:
            continue
        if az is not None and dist > radius:
            centre = math.atan2(by, bx)
            half_ang = math.asin(min(radius / dist, 1.0)) + 1e-3
            diff = np.abs(wrap_angle(az - centre))
            idx = np.flatnonzero(diff <= half_ang)
        else:
            idx = np.arange(n)
        if idx.size == 0:
            continue
        c, s = math.cos(yaw), math.sin(yaw)
        ox, oy = -bx, -by
        lo = np.array([c * ox + s * oy, -s * ox + c * oy, origin[2]])
        d = dirs[idx]
        ld = np.column_stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]))
        tb = _slab(lo, ld, np.array([length / 2.0, width / 2.0, height / 2.0]))
        closer = (tb < t[idx]) & (tb <= range_max)
        t[idx[closer]] = tb[closer]
        hit[idx[closer]] = k
    return t, hit


class SensorSuite:
    """All sensors of the ego car, with faults and a delivery queue.

    Args:
        settings: rates, noise and latencies.
        rng: the only source of randomness (seeded by the scenario).
    """

    def __init__(self, settings: SensorSettings, rng: np.random.Generator) -> None:
        self.settings = settings
        self.rng = rng
        self.faults: list[SensorFault] = []
        st = settings
        rates = {
            "imu": st.imu_hz,
            "gnss": st.gnss_hz,
            "gnss_heading": st.heading_hz,
            "lidar_pose": st.lidar_pose_hz,
            "wheels": st.wheels_hz,
            "optical_speed": st.optical_hz,
            "tires": st.tires_hz,
        }
        if st.point_clouds:
            rates["lidar"] = st.lidar.rate_hz
            rates["radar"] = st.radar.rate_hz
        self.rates = rates
        self._next: dict[str, float] = {}
        self._queue: list[tuple[float, int, str, Message]] = []
        self._order = itertools.count()
        self.b_acc = rng.normal(0.0, st.imu_bias0_acc, 3)
        self.b_gyro = rng.normal(0.0, st.imu_bias0_gyro, 3)
        self._t_last_bias: float | None = None
        self._lidar_dirs, self._lidar_az = lidar_rays(st.lidar)

    # ---- faults -------------------------------------------------------------------------
    def inject(self, fault: SensorFault) -> None:
        if fault.sensor not in SENSOR_NAMES:
            raise ValueError(f"unknown sensor {fault.sensor!r}; known: {SENSOR_NAMES}")
        self.faults.append(fault)

    def clear_faults(self) -> None:
        self.faults.clear()

    def _active(self, sensor: str, t: float) -> list[SensorFault]:
        return [
            f for f in self.faults if f.sensor == sensor and f.start <= t < f.start + f.duration
        ]

    # ---- stepping ------------------------------------------------------------------------
    def reset(self, t: float) -> None:
        """Start sampling at ``t``; forget anything still in flight."""
        self._next = {name: t for name in self.rates}
        self._queue.clear()
        self._t_last_bias = t

    def due(self, t: float) -> bool:
        """Whether a sample or a delivery is due at ``t`` (lets callers skip building a
        :class:`TruthFrame` between samples)."""
        if not self._next:
            return True
        soonest = min(self._next.values())
        if self._queue:
            soonest = min(soonest, self._queue[0][0])
        return t + 1e-9 >= soonest

    def step(self, truth: TruthFrame) -> list[tuple[str, Message]]:
        """Sample every sensor that is due at ``truth.t``; return what is published now."""
        t = truth.t
        if not self._next:
            self.reset(t)
        self._walk_bias(t)
        for name, hz in self.rates.items():
            if t + 1e-9 < self._next[name]:
                continue
            self._next[name] += 1.0 / hz
            if self._next[name] <= t:  # a long step: do not burst
                self._next[name] = t + 1.0 / hz
            faults = self._active(name, t)
            if any(f.kind == "dropout" for f in faults):
                continue
            msg, latency = self._sample(name, truth, faults)
            latency += sum(f.magnitude for f in faults if f.kind == "delay")
            heapq.heappush(self._queue, (t + latency, next(self._order), name, msg))
        out = []
        while self._queue and self._queue[0][0] <= t + 1e-9:
            _, _, name, msg = heapq.heappop(self._queue)
            out.append((f"sensors/{name}", msg))
        return out

    def _walk_bias(self, t: float) -> None:
        if self._t_last_bias is None:
            self._t_last_bias = t
        dt = t - self._t_last_bias
        if dt > 0:
            st = self.settings
            self.b_acc += self.rng.normal(0.0, st.imu_bias_rw_acc * math.sqrt(dt), 3)
            self.b_gyro += self.rng.normal(0.0, st.imu_bias_rw_gyro * math.sqrt(dt), 3)
            self._t_last_bias = t

    @staticmethod
    def _noise_factor(faults: list[SensorFault]) -> float:
        f = 1.0
        for fault in faults:
            if fault.kind == "noise":
                f *= max(fault.magnitude, 0.0)
        return f

    def _outlier(self, faults: list[SensorFault]) -> float:
        """Size of an outlier jump this sample (0 if none)."""
        for fault in faults:
            if fault.kind == "outlier" and self.rng.random() < fault.probability:
                return fault.magnitude
        return 0.0

    @staticmethod
    def _bias(faults: list[SensorFault]) -> float:
        return sum(f.magnitude for f in faults if f.kind == "bias")

    def _sample(
        self, name: str, tr: TruthFrame, faults: list[SensorFault]
    ) -> tuple[Message, float]:
        st, rng, t = self.settings, self.rng, tr.t
        k = self._noise_factor(faults)
        bias = self._bias(faults)
        c, s = math.cos(tr.psi), math.sin(tr.psi)
        if name == "imu":
            # specific force on flat ground: kinematic acceleration plus the reaction to gravity
            acc = (
                np.array([tr.a_x, tr.a_y, G]) + self.b_acc + rng.normal(0, st.imu_sigma_acc * k, 3)
            )
            acc[0] += bias
            gyro = (
                np.array([0.0, 0.0, tr.r]) + self.b_gyro + rng.normal(0, st.imu_sigma_gyro * k, 3)
            )
            return Imu(t_meas=t, acc=acc, gyro=gyro), 0.0
        if name == "gnss":
            lx, ly = st.gnss_lever
            p = np.array([tr.x + c * lx - s * ly, tr.y + s * lx + c * ly, 0.0])
            p += (
                rng.normal(0.0, 1.0, 3)
                * np.array([st.gnss_sigma, st.gnss_sigma, st.gnss_sigma_z])
                * k
            )
            p[0] += bias
            jump = self._outlier(faults)
            if jump:
                ang = rng.uniform(-math.pi, math.pi)
                p[:2] += jump * np.array([math.cos(ang), math.sin(ang)])
            sigma = np.array([st.gnss_sigma, st.gnss_sigma, st.gnss_sigma_z])
            return Gnss(t_meas=t, p=p, sigma=sigma), st.gnss_delay
        if name == "gnss_heading":
            psi = wrap_angle(tr.psi + bias + rng.normal(0.0, st.heading_sigma * k))
            return GnssHeading(t_meas=t, psi=psi, sigma=st.heading_sigma), st.heading_delay
        if name == "lidar_pose":
            deg = any(a <= tr.s < b for a, b in st.degraded)
            f = (st.degraded_factor if deg else 1.0) * k
            mx, my, mz, _ = st.lidar.mount
            p = np.array([tr.x + c * mx - s * my, tr.y + s * mx + c * my, mz])
            p[:2] += rng.normal(0.0, st.lidar_pose_sigma * f, 2)
            p[0] += bias
            jump = self._outlier(faults)
            if jump:
                ang = rng.uniform(-math.pi, math.pi)
                p[:2] += jump * np.array([math.cos(ang), math.sin(ang)])
            psi = wrap_angle(tr.psi + rng.normal(0.0, st.lidar_pose_sigma_psi * f))
            return (
                LidarPose(
                    t_meas=t,
                    p=p,
                    psi=psi,
                    sigma_p=st.lidar_pose_sigma * f,
                    sigma_psi=st.lidar_pose_sigma_psi * f,
                    fitness=0.4 if deg else 0.95,
                ),
                st.lidar_pose_delay,
            )
        if name == "wheels":
            om = np.asarray(tr.omega) * (1.0 + rng.normal(0.0, st.wheels_sigma_rel * k, 4))
            om *= 1.0 + bias
            return WheelSpeeds(t_meas=t, omega=om, radius=tr.wheel_radius), 0.0
        if name == "optical_speed":
            vx = tr.vx + bias + rng.normal(0.0, st.optical_sigma * k)
            vy = tr.vy + rng.normal(0.0, st.optical_sigma * k)
            return OpticalSpeed(t_meas=t, vx=vx, vy=vy), 0.0
        if name == "tires":
            temp = np.asarray(tr.tire_temp_c) + bias + rng.normal(0.0, st.tires_sigma * k, 4)
            return TireTemperatures(t_meas=t, temp_c=temp), 0.0
        if name == "lidar":
            return self._lidar(tr, k), st.lidar.latency
        if name == "radar":
            return self._radar(tr, k), st.radar.latency
        raise ValueError(name)

    # ---- point clouds ----------------------------------------------------------------------
    def _sensor_pose(
        self, tr: TruthFrame, mount: tuple[float, float, float, float]
    ) -> tuple[float, float, float, float]:
        c, s = math.cos(tr.psi), math.sin(tr.psi)
        mx, my, mz, myaw = mount
        return tr.x + c * mx - s * my, tr.y + s * mx + c * my, mz, tr.psi + myaw

    def _boxes_in_sensor(
        self, tr: TruthFrame, pose: tuple[float, float, float, float]
    ) -> list[tuple[float, float, float, float, float, float]]:
        sx, sy, _, syaw = pose
        c, s = math.cos(syaw), math.sin(syaw)
        out = []
        for b in tr.opponents:
            dx, dy = b.x - sx, b.y - sy
            out.append(
                (c * dx + s * dy, -s * dx + c * dy, b.psi - syaw, b.length, b.width, b.height)
            )
        return out

    def _lidar(self, tr: TruthFrame, k: float) -> LidarScan:
        lid = self.settings.lidar
        pose = self._sensor_pose(tr, lid.mount)
        boxes = self._boxes_in_sensor(tr, pose)
        origin = np.array([0.0, 0.0, pose[2]])
        t, hit = raycast_scene(origin, self._lidar_dirs, boxes, lid.range_max, az=self._lidar_az)
        keep = np.isfinite(t) & (t > lid.range_min)
        rng_m = t[keep] + self.rng.normal(0.0, lid.sigma_range * k, int(keep.sum()))
        pts = self._lidar_dirs[keep] * rng_m[:, None]  # sensor frame (LidarScan), not ground
        intensity = np.where(hit[keep] >= 0, 0.6, 0.1) + self.rng.normal(0.0, 0.02, rng_m.size)
        cloud = np.column_stack((pts, intensity)).astype(np.float32)
        return LidarScan(t_meas=tr.t, sensor="lidar_top", points=cloud, mount=np.asarray(lid.mount))

    def _radar(self, tr: TruthFrame, k: float) -> RadarScan:
        rad, rng = self.settings.radar, self.rng
        pose = self._sensor_pose(tr, rad.mount)
        sx, sy, sz, syaw = pose
        c, s = math.cos(syaw), math.sin(syaw)
        # ego velocity at the sensor, world frame
        ce, se = math.cos(tr.psi), math.sin(tr.psi)
        mx, my = rad.mount[0], rad.mount[1]
        vsx_b, vsy_b = tr.vx - tr.r * my, tr.vy + tr.r * mx
        v_sensor = np.array([ce * vsx_b - se * vsy_b, se * vsx_b + ce * vsy_b])
        half_fov = math.radians(rad.fov_deg) / 2.0
        rows: list[list[float]] = []
        for b in tr.opponents:
            dx, dy = b.x - sx, b.y - sy
            lx, ly = c * dx + s * dy, -s * dx + c * dy
            dist = math.hypot(lx, ly)
            if dist > rad.range_max or abs(math.atan2(ly, lx)) > half_fov or lx <= 0:
                continue
            n = max(1, round(rad.points_per_target * min(1.0, 20.0 / max(dist, 1.0)) ** 0.5))
            # points on the faces of the box that look at the sensor (box-local frame)
            cb, sb = math.cos(b.psi - syaw), math.sin(b.psi - syaw)
            ox, oy = cb * -lx + sb * -ly, -sb * -lx + cb * -ly  # sensor in the box frame
            hx, hy = b.length / 2.0, b.width / 2.0
            on_x_face = rng.random(n) < (0.5 if abs(oy) > hy else 1.0)
            bx = np.where(on_x_face, math.copysign(hx, ox), rng.uniform(-hx, hx, n))
            by = np.where(on_x_face, rng.uniform(-hy, hy, n), math.copysign(hy, oy))
            px = lx + cb * bx - sb * by
            py = ly + sb * bx + cb * by
            pz = rng.uniform(0.2, b.height, n) - sz
            p = np.column_stack((px, py, pz))
            p += rng.normal(0.0, rad.sigma_pos * k, p.shape)
            rel_w = np.array([b.vx_w, b.vy_w]) - v_sensor
            rel_s = np.array([c * rel_w[0] + s * rel_w[1], -s * rel_w[0] + c * rel_w[1]])
            unit = p[:, :2] / np.linalg.norm(p[:, :2], axis=1, keepdims=True)
            v_r = unit @ rel_s + rng.normal(0.0, rad.sigma_vel * k, n)
            rcs = rng.normal(10.0, 2.0, n)
            rows.extend(np.column_stack((p, v_r, rcs)).tolist())
        # static clutter: barriers and ground returns, Doppler of a static world
        m = rad.clutter_points
        if m:
            az = rng.uniform(-half_fov, half_fov, m)
            r = rng.uniform(10.0, rad.range_max, m)
            p = np.column_stack((r * np.cos(az), r * np.sin(az), rng.uniform(-0.4, 0.5, m)))
            v_s = np.array([c * v_sensor[0] + s * v_sensor[1], -s * v_sensor[0] + c * v_sensor[1]])
            v_r = -(p[:, :2] / r[:, None]) @ v_s + rng.normal(0.0, rad.sigma_vel, m)
            rows.extend(np.column_stack((p, v_r, rng.normal(-5.0, 3.0, m))).tolist())
        pts = np.asarray(rows, dtype=np.float32).reshape(-1, 5)
        return RadarScan(t_meas=tr.t, sensor="radar_front", points=pts, mount=np.asarray(rad.mount))
