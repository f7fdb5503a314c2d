"""Sensors: rates, latencies, noise levels, point clouds, occlusion, Doppler and faults."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest

from racing.sim.sensors import (
    BoxTruth,
    SensorSettings,
    SensorSuite,
    TruthFrame,
    raycast_scene,
)
from schemas import SensorFault


def frames(seconds: float, *, vx: float = 40.0, opponents=(), dt: float = 1 / 400):  # type: ignore[no-untyped-def]
    for i in range(round(seconds / dt)):
        t = i * dt
        yield TruthFrame(
            t=t,
            x=vx * t,
            y=0.0,
            psi=0.0,
            vx=vx,
            vy=0.0,
            r=0.0,
            a_x=0.0,
            a_y=0.0,
            omega=(vx / 0.33,) * 4,
            wheel_radius=0.33,
            tire_temp_c=(80.0,) * 4,
            opponents=opponents,
        )


def collect(suite: SensorSuite, seconds: float, **kw):  # type: ignore[no-untyped-def]
    out: dict[str, list[tuple[float, object]]] = defaultdict(list)
    for tr in frames(seconds, **kw):
        for name, msg in suite.step(tr):
            out[name].append((tr.t, msg))
    return out


def test_rates_and_latencies() -> None:
    st = SensorSettings()
    out = collect(SensorSuite(st, np.random.default_rng(0)), 2.0)
    expect = {
        "imu": st.imu_hz,
        "gnss": st.gnss_hz,
        "gnss_heading": st.heading_hz,
        "lidar_pose": st.lidar_pose_hz,
        "wheels": st.wheels_hz,
        "optical_speed": st.optical_hz,
        "tires": st.tires_hz,
        "lidar": st.lidar.rate_hz,
        "radar": st.radar.rate_hz,
    }
    for name, hz in expect.items():
        got = out[f"sensors/{name}"]
        assert abs(len(got) - 2 * hz) <= 2, name
    delays = [t - m.t_meas for t, m in out["sensors/gnss"]]  # type: ignore[attr-defined]
    assert np.allclose(delays, st.gnss_delay, atol=1.5 / 400)
    assert all(t == m.t_meas for t, m in out["sensors/imu"])  # type: ignore[attr-defined]


def test_noise_levels_match_the_settings() -> None:
    st = SensorSettings(point_clouds=False)
    out = collect(SensorSuite(st, np.random.default_rng(1)), 20.0, vx=30.0)
    ex = np.array([m.p[0] - 30.0 * m.t_meas for _, m in out["sensors/gnss"]])  # type: ignore[attr-defined]
    assert np.std(ex) == pytest.approx(st.gnss_sigma, rel=0.2)
    vx = np.array([m.vx for _, m in out["sensors/optical_speed"]])  # type: ignore[attr-defined]
    assert np.std(vx) == pytest.approx(st.optical_sigma, rel=0.15)
    az = np.array([m.acc[2] for _, m in out["sensors/imu"]])  # type: ignore[attr-defined]
    assert np.mean(az) == pytest.approx(9.81, abs=0.2)  # specific force includes gravity


def test_lidar_cloud_size_occlusion_and_range() -> None:
    st = SensorSettings()
    suite = SensorSuite(st, np.random.default_rng(2))
    car = BoxTruth(1, 15.0, 0.0, 0.0, 40.0, 0.0)
    scans = [m for _, m in collect(suite, 0.3, opponents=(car,))["sensors/lidar"]]
    pts = np.asarray(scans[0].points)  # type: ignore[attr-defined]
    assert pts.shape[0] >= 20_000 and pts.dtype == np.float32
    rng = np.linalg.norm(pts[:, :3], axis=1)
    assert rng.max() <= st.lidar.range_max + 0.1
    on_car = pts[pts[:, 3] > 0.35]
    assert len(on_car) > 50
    # the car hides the ground right behind it: no ground return straight ahead past it
    ahead = pts[(np.abs(np.arctan2(pts[:, 1], pts[:, 0])) < math.radians(2)) & (pts[:, 3] < 0.35)]
    assert not np.any((ahead[:, 0] > 14.0) & (ahead[:, 0] < 40.0))


def test_raycast_culling_changes_nothing() -> None:
    rng = np.random.default_rng(3)
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    boxes = [(12.0, 3.0, 0.3, 5.0, 1.9, 1.0), (-20.0, -4.0, 1.0, 5.0, 1.9, 1.0)]
    t1, h1 = raycast_scene(np.array([0, 0, 1.1]), d, boxes, 120.0)
    t2, h2 = raycast_scene(np.array([0, 0, 1.1]), d, boxes, 120.0, az=np.arctan2(d[:, 1], d[:, 0]))
    assert np.array_equal(h1, h2) and np.array_equal(np.isfinite(t1), np.isfinite(t2))
    assert np.allclose(t1[np.isfinite(t1)], t2[np.isfinite(t2)])
    assert (h1 == 0).sum() > 0


def test_radar_doppler_of_a_car_pulling_away() -> None:
    suite = SensorSuite(SensorSettings(), np.random.default_rng(4))
    car = BoxTruth(1, 30.0, 0.0, 0.0, 45.0, 0.0)  # 5 m/s faster than the ego
    scans = [m for _, m in collect(suite, 0.5, opponents=(car,))["sensors/radar"]]
    pts = np.concatenate([np.asarray(s.points) for s in scans])  # type: ignore[attr-defined]
    target = pts[(np.abs(pts[:, 1]) < 1.5) & (pts[:, 0] > 3.0) & (np.abs(pts[:, 2]) < 1.0)]
    assert len(target) > 10
    assert np.median(target[:, 3]) == pytest.approx(5.0, abs=0.3)


def test_faults_bias_delay_outlier_dropout() -> None:
    st = SensorSettings(point_clouds=False)

    def run(fault: SensorFault) -> dict:  # type: ignore[type-arg]
        s = SensorSuite(st, np.random.default_rng(5))
        s.inject(fault)
        return collect(s, 2.0, vx=20.0)

    biased = run(SensorFault(sensor="optical_speed", kind="bias", start=1.0, magnitude=2.0))
    vx = np.array([(m.t_meas, m.vx) for _, m in biased["sensors/optical_speed"]])
    assert np.mean(vx[vx[:, 0] >= 1.0, 1]) == pytest.approx(22.0, abs=0.05)
    assert np.mean(vx[vx[:, 0] < 1.0, 1]) == pytest.approx(20.0, abs=0.05)
    late = run(SensorFault(sensor="gnss", kind="delay", start=0.0, magnitude=0.15))
    delays = [t - m.t_meas for t, m in late["sensors/gnss"]]
    assert np.allclose(delays, st.gnss_delay + 0.15, atol=0.003)
    jumps = run(
        SensorFault(sensor="gnss", kind="outlier", start=0.0, magnitude=10.0, probability=0.5)
    )
    err = [math.hypot(m.p[0] - 20 * m.t_meas, m.p[1]) for _, m in jumps["sensors/gnss"]]
    assert 0.25 < np.mean(np.array(err) > 5.0) < 0.75
    gone = run(SensorFault(sensor="imu", kind="dropout", start=0.5, duration=0.5))
    t_imu = np.array([m.t_meas for _, m in gone["sensors/imu"]])
    assert not np.any((t_imu >= 0.5) & (t_imu < 1.0)) and np.any(t_imu >= 1.0)
    with pytest.raises(ValueError, match="unknown sensor"):
        SensorSuite(st, np.random.default_rng(0)).inject(
            SensorFault.model_construct(sensor="sonar", kind="dropout")
        )
