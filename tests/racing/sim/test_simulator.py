"""The referee on constructed cases: collisions, boundary violations, instability, timeouts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racing.sim.scenario import OpponentSpec, Scenario, practice
from racing.sim.simulator import Box, Simulator, boxes_overlap
from racing.track import load_track
from schemas import EpisodeStatus, SensorFault


@pytest.fixture(scope="module")
def track():  # type: ignore[no-untyped-def]
    return load_track("yas_north")


def test_boxes_overlap_on_constructed_cases() -> None:
    a = Box(0, 0, 0, 5.0, 2.0)
    cases = [
        (Box(4.9, 0, 0, 5.0, 2.0), True),  # overlapping rear to front by 0.1 m
        (Box(5.1, 0, 0, 5.0, 2.0), False),  # 0.1 m gap
        (Box(0, 2.05, 0, 5.0, 2.0), False),  # side by side, 5 cm apart
        (Box(3.0, 2.6, math.radians(45), 5.0, 2.0), True),  # a corner pokes into a's side
        (Box(3.9, 3.3, math.radians(45), 5.0, 2.0), False),  # clear; axis-aligned boxes touch
        (Box(0, 0, math.radians(90), 5.0, 2.0), True),  # crossed
    ]
    for b, expected in cases:
        assert boxes_overlap(a, b) is expected, b
        assert boxes_overlap(b, a) is expected, b


def straight_start(track) -> float:  # type: ignore[no-untyped-def]
    # the middle of the longest low-curvature stretch, so the constructed cases are clean
    k = np.abs(np.asarray(track.kappa)) < 1e-3
    best, run, start = (0, 0), 0, 0
    for i, flag in enumerate(np.concatenate([k, k])):
        run = run + 1 if flag else 0
        if run == 1:
            start = i
        if run > best[1] - best[0]:
            best = (start, i)
    return float(track.s[(best[0] + best[1]) // 2 % len(track.s)]) - 100.0


def scenario(track, **kw) -> Scenario:  # type: ignore[no-untyped-def]
    base = dict(
        seed=1,
        track=track.name,
        kind="scenario",
        s0=straight_start(track),
        l0=0.0,
        v0=30.0,
        mu=1.0,
        tire_temp_c=85.0,
        horizon_s=20.0,
    )
    base.update(kw)
    return Scenario(**base)


def drive(sim: Simulator, a_x: float, delta: float, seconds: float) -> None:
    n = int(seconds / sim.vehicle.dt)
    for _ in range(n):
        if sim.done:
            return
        sim.set_command(a_x, delta)
        sim.step()


def test_running_into_a_stopped_car_is_a_collision(track) -> None:  # type: ignore[no-untyped-def]
    sim = Simulator(track)
    op = OpponentSpec(ds=40.0, l=0.0, v=0.0, pace=0.0, line_l=0.0, behaviour="hold_line")
    sim.reset(scenario(track, opponents=(op,)))
    drive(sim, 0.0, 0.0, 3.0)
    assert sim.status == EpisodeStatus.collision, sim.reason
    assert "opponent 1" in sim.reason
    assert 1.0 < sim.episode_t < 1.6  # 35 m to close at 30 m/s


def test_steering_off_the_track_is_a_boundary_violation(track) -> None:  # type: ignore[no-untyped-def]
    sim = Simulator(track)
    sim.reset(scenario(track))
    drive(sim, 0.0, 0.05, 5.0)  # a steady left turn on a straight
    assert sim.status == EpisodeStatus.boundary, sim.reason
    assert "left edge" in sim.reason


def test_a_spin_is_an_instability(track) -> None:  # type: ignore[no-untyped-def]
    sim = Simulator(track)
    sim.reset(scenario(track, v0=45.0, mu=0.6))
    sim.vehicle.set_state(np.r_[sim.vehicle.state[:5], 2.0, sim.vehicle.state[6:]])  # yaw kick
    drive(sim, 0.0, -0.15, 3.0)
    assert sim.status in (EpisodeStatus.instability, EpisodeStatus.boundary)
    if sim.status == EpisodeStatus.instability:
        assert "sideslip" in sim.reason or "spun" in sim.reason


def test_driving_straight_is_a_success_and_commands_stopping_brakes(track) -> None:  # type: ignore[no-untyped-def]
    sim = Simulator(track)
    sim.reset(scenario(track, v0=20.0, horizon_s=4.0))
    drive(sim, 0.0, 0.0, 1.0)
    v_before = sim.last.vx
    while not sim.done:  # no more commands: after the timeout the car brakes
        sim.step()
    assert sim.status == EpisodeStatus.success
    assert sim.metrics["command_timeouts"] == 1
    assert sim.last.vx < v_before - 10.0
    assert sim.episode().metrics["distance_m"] > 20.0


def test_overtake_is_counted(track) -> None:  # type: ignore[no-untyped-def]
    sim = Simulator(track)
    slow = OpponentSpec(ds=20.0, l=-3.0, v=15.0, pace=0.25, line_l=-3.0, behaviour="hold_line")
    sim.reset(scenario(track, l0=2.0, v0=35.0, opponents=(slow,)))
    drive(sim, 0.0, 0.0, 3.0)
    assert sim.metrics["overtakes"] == 1, sim.reason
    assert sim.metrics["min_gap_m"] == pytest.approx(5.0 - 1.9, abs=0.3)  # side by side


def test_faults_reach_the_sensors(track) -> None:  # type: ignore[no-untyped-def]
    sim = Simulator(track)
    sim.reset(practice(track, v0=10.0))
    sim.inject(SensorFault(sensor="gnss", kind="dropout", start=0.5, duration=1.0))
    seen: list[float] = []
    for _ in range(int(2.0 / sim.vehicle.dt)):
        sim.set_command(0.0, 0.0)
        seen += [m.t_meas for name, m in sim.step() if name == "sensors/gnss"]
    t0 = sim.t0
    gap = [t - t0 for t in seen if 0.5 <= t - t0 < 1.5]
    assert gap == []
    assert len(seen) > 15
