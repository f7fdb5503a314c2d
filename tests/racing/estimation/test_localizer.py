"""The localizer on sensor messages: start-up, outputs, channels, availability."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racing.estimation.localizer import Localizer, LocalizerSettings
from racing.track import load_track
from schemas import Gnss, GnssHeading, Imu, LidarPose, OpticalSpeed, WheelSpeeds

G = 9.81
V = 40.0  # [m/s] a straight line along +x at constant speed


def _imu(t: float) -> Imu:
    return Imu(t_meas=t, acc=np.array([0.0, 0.0, G]), gyro=np.zeros(3))


def _drive(
    loc: Localizer,
    t_end: float,
    *,
    gnss: bool = True,
    lidar: bool = True,
    jump: tuple[float, float] = (np.inf, 0.0),
    speed_from: float = 0.0,
    t_start: float = 0.0,
) -> None:
    """Feed 200 Hz IMU, 20 Hz GNSS + heading (60 ms late), 10 Hz LiDAR pose (100 ms
    late), 100 Hz wheels and optical speed (from ``speed_from`` on), of a car on the x
    axis at V."""
    queue: list[tuple[float, object]] = []
    for k in range(round(t_start / 0.005), round(t_end / 0.005) + 1):
        t = k * 0.005
        x = V * t + (jump[1] if t >= jump[0] else 0.0)  # the car "teleports" at jump[0]
        if gnss and k % 10 == 0:
            queue.append(
                (
                    t + 0.06,
                    Gnss(t_meas=t, p=np.array([x, 0.0, 0.0]), sigma=np.array([0.02, 0.02, 0.04])),
                )
            )
            queue.append((t + 0.06, GnssHeading(t_meas=t, psi=0.0, sigma=0.004)))
        if lidar and k % 20 == 0:
            queue.append(
                (
                    t + 0.1,
                    LidarPose(
                        t_meas=t,
                        p=np.array([x + 0.5, 0.0, 1.1]),
                        psi=0.0,
                        sigma_p=0.05,
                        sigma_psi=0.003,
                    ),
                )
            )
        if k % 2 == 0 and t >= speed_from:
            queue.append((t, OpticalSpeed(t_meas=t, vx=V, vy=0.0)))
            queue.append((t, WheelSpeeds(t_meas=t, omega=np.full(4, V / 0.3), radius=0.3)))
        loc.on_imu(_imu(t))
        due = [m for m in queue if m[0] <= t + 1e-9]
        queue = [m for m in queue if m[0] > t + 1e-9]
        for _, msg in due:
            handler = {
                Gnss: loc.on_gnss,
                GnssHeading: loc.on_gnss_heading,
                LidarPose: loc.on_lidar_pose,
                OpticalSpeed: loc.on_optical,
                WheelSpeeds: loc.on_wheels,
            }[type(msg)]
            handler(msg)  # type: ignore[operator]


def test_starts_invalid_then_tracks_a_straight_line() -> None:
    loc = Localizer()
    assert not loc.on_imu(_imu(0.0)) and not loc.ego_state().valid
    _drive(loc, 3.0)
    ego = loc.ego_state()
    assert ego.valid
    assert ego.x == pytest.approx(V * 3.0, abs=0.05) and abs(ego.y) < 0.05
    assert ego.vx == pytest.approx(V, abs=0.05) and abs(ego.vy) < 0.05
    assert abs(ego.psi) < 1e-3 and abs(ego.r) < 1e-3 and abs(ego.a_x) < 0.05
    assert ego.cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(ego.cov) > 0)
    assert math.sqrt(ego.cov[0, 0]) < 0.05  # GNSS-level position accuracy


def test_waits_for_a_body_velocity_before_starting() -> None:
    """A car placed at speed: the pose arrives first (60 ms), the speed sensors at 0.2 s.
    Starting at rest would leave a 40 m/s error for the filter to learn (it diverged in
    the fleet); the filter waits, and its first state has the car's speed."""
    loc = Localizer()
    _drive(loc, 0.19, speed_from=0.2)
    assert not loc.ego_state().valid
    _drive(loc, 0.25, speed_from=0.2, t_start=0.195)
    first = loc.ego_state()
    assert first.valid and first.vx == pytest.approx(V, abs=0.5)


def test_without_speed_sensors_it_starts_at_rest_with_a_wide_velocity_sigma() -> None:
    st = LocalizerSettings()
    loc = Localizer(st)
    t_wait = 0.06 + st.init_wait_v_s  # the first fix arrives 60 ms late
    _drive(loc, t_wait - 0.02, speed_from=np.inf)
    assert not loc.ego_state().valid
    _drive(loc, t_wait + 0.02, speed_from=np.inf, t_start=t_wait - 0.015)
    ego = loc.ego_state()
    assert ego.valid and math.sqrt(ego.cov[3, 3]) > 10.0  # the speed is not known yet
    # GNSS and LiDAR positions teach it the speed
    _drive(loc, 3.0, speed_from=np.inf, t_start=t_wait + 0.025)
    ego = loc.ego_state()
    assert ego.vx == pytest.approx(V, abs=0.2) and ego.x == pytest.approx(V * 3.0, abs=0.1)


def test_residual_channels_and_availability() -> None:
    loc = Localizer()
    _drive(loc, 1.0)
    res = loc.residuals(1.0)
    names = {(c.name, c.group) for c in res.channels}
    assert names == {
        ("gnss_pos", "gnss"),
        ("gnss_psi", "gnss"),
        ("lidar_pos", "lidar"),
        ("lidar_psi", "lidar"),
        ("optical_v", "kis"),
        ("wheels_vx", "wheels"),
    }
    assert all(c.accepted and c.nis < 50 for c in res.channels if c.t_meas > 0.3)
    av = res.availability
    assert av.imu and av.gnss and av.lidar and av.wheels and av.kis
    assert res.v_est == pytest.approx(V, abs=0.1)
    assert loc.residuals(1.0).channels == []  # reported once
    later = loc.availability(1.0 + 0.2)  # 200 ms of silence
    assert not later.imu and not later.wheels and not later.kis and later.gnss and later.lidar


def test_runs_on_lidar_alone_and_gnss_alone() -> None:
    for gnss, lidar in ((False, True), (True, False)):
        loc = Localizer()
        _drive(loc, 2.0, gnss=gnss, lidar=lidar)
        ego = loc.ego_state()
        assert ego.valid and ego.x == pytest.approx(V * 2.0, abs=0.1), (gnss, lidar)


def test_a_teleport_restarts_the_estimate() -> None:
    """Every position fix 60 m away (a new episode, or a divergence): after
    ``reinit_after_s`` of gated fixes the filter starts again from the fixes."""
    loc = Localizer()
    _drive(loc, 3.0, jump=(1.0, 60.0))
    assert loc.restarts == 1
    ego = loc.ego_state()
    assert ego.valid and ego.x == pytest.approx(V * 3.0 + 60.0, abs=0.1)


def test_frenet_coordinates_from_the_track() -> None:
    track = load_track("yas_north")
    loc = Localizer(track=track)
    _drive(loc, 0.5)
    ego = loc.ego_state()
    fp = track.to_frenet_point(ego.x, ego.y, None)
    assert ego.s == pytest.approx(fp.s) and ego.l == pytest.approx(fp.l)


def test_poor_lidar_matches_are_ignored_and_settings_validated() -> None:
    loc = Localizer(LocalizerSettings(lidar_fitness_min=0.5))
    loc.on_lidar_pose(
        LidarPose(t_meas=0.0, p=np.zeros(3), psi=0.0, sigma_p=0.05, sigma_psi=0.003, fitness=0.3)
    )
    assert "lidar" not in loc.last_seen
    with pytest.raises(ValueError, match="positive"):
        LocalizerSettings(optical_sigma=0.0)


def test_defaults_match_the_simulated_car() -> None:
    """The localizer's calibration (lever arms) is the simulator's sensor mounting."""
    from racing.sim.sensors import SensorSettings

    sim, loc = SensorSettings(), LocalizerSettings()
    assert loc.lidar_lever == sim.lidar.mount[:3]
    assert loc.gnss_lever[:2] == sim.gnss_lever
