"""Tests of racing.perception (S2.5). Scene builders shared by the test modules."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from racing.sim.sensors import LidarSettings, raycast_scene
from racing.sim.sensors import lidar_rays as sim_lidar_rays

MOUNT = np.array([0.5, 0.0, 1.1, 0.0])  # the simulator's LiDAR mount: x, y, z [m], yaw [rad]
BoxSpec = tuple[float, float, float, float, float, float]  # x, y, psi, length, width, height


def lidar_rays() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The 32 × 1024 ray pattern of the simulator's LiDAR: dirs (N, 3), az (N,)."""
    return sim_lidar_rays(LidarSettings())


def lidar_cloud(
    boxes: list[BoxSpec], *, seed: int = 0, sigma: float = 0.02, mount: NDArray[np.float64] = MOUNT
) -> NDArray[np.float32]:
    """A sweep (N, 4) in the SENSOR frame (ground at z = −mount z) of boxes given in the
    body frame standing on flat ground."""
    rng = np.random.default_rng(seed)
    mx, my, mz, myaw = mount
    c, s = math.cos(myaw), math.sin(myaw)
    rel = [
        (c * (x - mx) + s * (y - my), -s * (x - mx) + c * (y - my), psi - myaw, ln, w, h)
        for x, y, psi, ln, w, h in boxes
    ]
    dirs, az = lidar_rays()
    origin = np.array([0.0, 0.0, mz])
    t, _ = raycast_scene(origin, dirs, rel, 120.0, az=az)
    keep = np.isfinite(t) & (t > 1.0)
    r = t[keep] + rng.normal(0.0, sigma, int(keep.sum()))
    p = dirs[keep] * r[:, None]
    return np.column_stack((p, np.full(p.shape[0], 0.5))).astype(np.float32)


def drive(  # type: ignore[no-untyped-def]
    seconds: float,
    opponents,  # t [s] → tuple[BoxTruth, ...], world frame
    *,
    vx: float = 40.0,
    faults=(),  # SensorFault
    perception=None,  # Perception; default: PerceptionSettings(), no track
    seed: int = 0,
    start: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),  # x, y, psi, s
):
    """The simulator's sensor suite around an ego driving straight from ``start`` at ``vx``;
    every LiDAR and radar message goes into the pipeline with the true pose. Returns the
    pipeline and, per LiDAR sweep, (t_meas, objects at t_meas, true boxes at t_meas)."""
    from racing.perception import EgoPose, Perception
    from racing.sim.sensors import SensorSettings, SensorSuite, TruthFrame
    from schemas import LidarScan, RadarScan

    per = perception or Perception()
    suite = SensorSuite(SensorSettings(), np.random.default_rng(seed))
    for f in faults:
        suite.inject(f)
    dt = 1.0 / 400.0
    x0, y0, psi0, s0 = start
    c0, s0_ = math.cos(psi0), math.sin(psi0)

    def pose(t: float) -> EgoPose:
        return EgoPose(t, x0 + vx * c0 * t, y0 + vx * s0_ * t, psi0, vx, 0.0, 0.0, s0 + vx * t)

    out = []
    truth_at: dict[int, tuple] = {}  # type: ignore[type-arg]
    for i in range(round(seconds / dt)):
        t = i * dt
        if not suite.due(t):
            continue
        boxes = tuple(opponents(t))
        e = pose(t)
        frame = TruthFrame(
            t=t,
            x=e.x,
            y=e.y,
            psi=psi0,
            vx=vx,
            vy=0.0,
            r=0.0,
            a_x=0.0,
            a_y=0.0,
            omega=(vx / 0.33,) * 4,
            wheel_radius=0.33,
            tire_temp_c=(80.0,) * 4,
            opponents=boxes,
        )
        truth_at[i] = boxes
        for _, msg in suite.step(frame):
            if not isinstance(msg, LidarScan | RadarScan):
                continue
            ego = pose(msg.t_meas)
            if isinstance(msg, RadarScan):
                per.on_radar(msg, ego)
                continue
            per.on_lidar(msg, ego)
            out.append((msg.t_meas, per.objects(msg.t_meas, ego), truth_at[round(msg.t_meas / dt)]))
    return per, out
