"""The controller's cycle: modes, stale inputs, and closing the loop on the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from racing.control.loop import ControlLoop, ControlLoopSettings, EgoSample
from racing.sim.scenario import practice
from racing.sim.simulator import SimSettings, Simulator
from racing.track import load_track
from racing.vehicle import car_envelope
from schemas import ControlStatus, Mode, Trajectory


@pytest.fixture(scope="module")
def track():  # type: ignore[no-untyped-def]
    return load_track("yas_north")


def centerline_path(track, v: float = 25.0) -> np.ndarray:  # type: ignore[no-untyped-def]
    n = track.s.size
    return np.column_stack(
        (
            np.zeros(n),
            track.x,
            track.y,
            track.psi,
            np.full(n, v),
            np.zeros(n),
            track.kappa,
            track.s,
            np.zeros(n),
        )
    )


def ego_at(track, s: float, v: float, t: float = 0.0) -> EgoSample:  # type: ignore[no-untyped-def]
    p = track.sample_point(s)
    return EgoSample(t, p.x, p.y, p.psi, v, 0.0, v * p.kappa, 0.0, v * v * p.kappa)


def drive(track, loop: ControlLoop, seconds: float, *, mode: Mode = Mode.normal, v0: float = 25.0):  # type: ignore[no-untyped-def]
    sim = Simulator(track, SimSettings(sensors_enabled=False))
    sim.reset(practice(track, v0=v0))
    loop.on_mode(mode)
    cmds, diags, speeds = [], [], []
    n = 0
    while sim.episode_t < seconds and not sim.done:
        if n % 8 == 0:  # 50 Hz
            r = sim.last
            if r is not None:
                loop.on_state(EgoSample(r.t, r.X, r.Y, r.psi, r.vx, r.vy, r.r, r.a_x, r.a_y))
            cmd, diag = loop.step(sim.t)
            sim.set_command(cmd.a_x, cmd.delta)
            cmds.append(cmd)
            diags.append(diag)
            speeds.append(r.vx if r is not None else v0)
        sim.step()
        n += 1
    return sim, cmds, diags, speeds


def test_tracks_the_centerline_at_moderate_speed(track) -> None:  # type: ignore[no-untyped-def]
    loop = ControlLoop(track, car_envelope(), racing_line=centerline_path(track, 25.0))
    sim, _, diags, _ = drive(track, loop, 12.0)
    assert not sim.done, sim.reason
    e_y = np.abs([d.e_y for d in diags[25:]])
    assert e_y.mean() < 0.2 and e_y.max() < 1.0
    assert all(d.status == ControlStatus.tracking for d in diags[1:])  # [0]: no state yet


def test_degradation_limits_the_speed(track) -> None:  # type: ignore[no-untyped-def]
    st = ControlLoopSettings(degraded_v_max=15.0)
    loop = ControlLoop(track, car_envelope(), settings=st, racing_line=centerline_path(track, 40.0))
    sim, _, diags, speeds = drive(track, loop, 8.0, mode=Mode.degradation, v0=25.0)
    assert not sim.done, sim.reason
    assert speeds[-1] == pytest.approx(15.0, abs=1.0)
    assert diags[-1].status == ControlStatus.degraded


def test_emergency_stop_overrides_the_plan_and_stops_on_track(track) -> None:  # type: ignore[no-untyped-def]
    loop = ControlLoop(track, car_envelope(), racing_line=centerline_path(track, 40.0))
    sim, cmds, _, speeds = drive(track, loop, 6.0, mode=Mode.emergency_stop, v0=40.0)
    assert not sim.done, sim.reason  # no boundary violation, no spin
    assert speeds[-1] < 0.5
    assert all(c.status == ControlStatus.emergency_stop for c in cmds[1:])
    assert min(c.a_x for c in cmds) < -15.0  # it brakes hard, not gently


def test_stale_state_brakes_and_flags(track) -> None:  # type: ignore[no-untyped-def]
    loop = ControlLoop(track, car_envelope(), racing_line=centerline_path(track))
    loop.on_state(ego_at(track, 100.0, 30.0, t=1.0))
    cmd, diag = loop.step(1.2)  # 200 ms old
    assert cmd.status == ControlStatus.stale_inputs and cmd.a_x < 0
    assert diag.stale == ["state"]


def test_stale_trajectory_brakes_along_it(track) -> None:  # type: ignore[no-untyped-def]
    loop = ControlLoop(track, car_envelope())
    traj = Trajectory(points=centerline_path(track, 30.0)[100:300])
    traj.header.stamp = 1.0
    loop.on_trajectory(traj, 1.0)
    loop.on_state(ego_at(track, 110.0, 30.0, t=1.1))
    fresh, _ = loop.step(1.1)
    assert fresh.status == ControlStatus.tracking
    assert fresh.state_stamp == 1.1  # the state u_t came from: the simulator's loop lag
    loop.on_state(ego_at(track, 125.0, 30.0, t=1.7))
    stale, diag = loop.step(1.7)  # the trajectory is 0.7 s old
    assert stale.status == ControlStatus.stale_inputs and stale.a_x < -10.0
    assert "trajectory" in diag.stale


def test_no_input_at_all_is_stale_not_a_crash(track) -> None:  # type: ignore[no-untyped-def]
    cmd, diag = ControlLoop(track, car_envelope()).step(0.0)
    assert cmd.status == ControlStatus.stale_inputs and set(diag.stale) == {"state", "trajectory"}
    assert cmd.state_stamp == 0.0


def test_degradation_keeps_to_the_last_trajectory_until_it_runs_out(track) -> None:  # type: ignore[no-untyped-def]
    """A missing planner means Degradation: the last plan is followed, slowly, while it
    lasts (3 s here); then the car brakes along it."""
    loop = ControlLoop(track, car_envelope())
    points = centerline_path(track, 30.0)[100:220].copy()
    points[:, 0] = np.linspace(0.0, 3.0, len(points))  # a 3 s plan
    traj = Trajectory(points=points)
    traj.header.stamp = 1.0
    loop.on_trajectory(traj, 1.0)
    loop.on_mode(Mode.degradation)
    loop.on_state(ego_at(track, 125.0, 25.0, t=1.7))
    kept, diag = loop.step(1.7)  # 0.7 s old: stale in Normal, kept in Degradation
    assert kept.status == ControlStatus.degraded and diag.stale == []
    loop.on_state(ego_at(track, 160.0, 20.0, t=3.8))
    out, diag = loop.step(3.8)  # 2.8 s old: all but the last 0.5 s has passed
    assert out.status == ControlStatus.stale_inputs and out.a_x < 0 and "trajectory" in diag.stale


def test_without_a_state_it_brakes_along_the_path_by_dead_reckoning(track) -> None:  # type: ignore[no-untyped-def]
    """The state stops at 2 s (a dead IMU or localizer): the loop carries the last one
    forward under its own commands and brakes along the path, to a stop on the track."""
    loop = ControlLoop(track, car_envelope(), racing_line=centerline_path(track, 35.0))
    sim = Simulator(track, SimSettings(sensors_enabled=False))
    sim.reset(practice(track, v0=35.0))
    cmds, n = [], 0
    while sim.episode_t < 10.0 and not sim.done:
        if n % 8 == 0:
            r = sim.last
            if r is not None and sim.episode_t < 2.0:
                loop.on_state(EgoSample(r.t, r.X, r.Y, r.psi, r.vx, r.vy, r.r, r.a_x, r.a_y))
            cmd, _ = loop.step(sim.t)
            sim.set_command(cmd.a_x, cmd.delta)
            cmds.append((sim.episode_t, cmd))
        sim.step()
        n += 1
    assert not sim.done, sim.reason  # stopped on the track
    assert sim.last is not None and sim.last.vx < 0.5
    late = [c for te, c in cmds if te > 2.2]
    assert late and all(c.status == ControlStatus.stale_inputs and c.a_x < 0 for c in late)
