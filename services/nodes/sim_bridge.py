"""sim_bridge: the simulator as a fleet service (S8.3; DESIGN §1).

Steps the physics in step with its own bus clock (simulated time that runs at ``--rate`` ×
wall time in the fleet, exact instants on LocalBus) and publishes what the car's sensors
measure, ``sim/clock``, ``sim/ground_truth`` and ``sim/episode``. Consumes
``control/command``; answers ``sim/track`` and ``sim/control``. In ``loop`` mode (the
default) a new seeded scenario starts when an episode ends.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from racing.sim import (
    Scenario,
    ScenarioSettings,
    SensorSettings,
    SimSettings,
    Simulator,
    generate_scenario,
    practice,
)
from racing.track import DEFAULT_TRACK, Track, load_track
from schemas import (
    Clock,
    ControlCommand,
    EpisodeStatus,
    SimCommand,
    SimControlReply,
    SimControlRequest,
    TrackGeometry,
    TrackRequest,
    Trajectory,
)
from services.runtime import Node, RateGovernor, add_fleet_args, run_node, setup_logging
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["SimBridge", "SimBridgeSettings", "main", "parser", "track_geometry"]

REALTIME_POLICIES = (os.SCHED_RR, os.SCHED_FIFO)


@dataclass(frozen=True)
class SimBridgeSettings:
    track: str = DEFAULT_TRACK  # circuit name or track file
    mode: Literal["loop", "practice", "idle"] = "loop"  # scenario loop, free practice, or wait
    scenario_seed: int = 0  # seed of the first scenario; the loop counts up from it
    rate: str = "1.0"  # [-] simulated seconds per wall second, or auto: slower when lagging
    tick_hz: float = 200.0  # [Hz] stepping timer; each tick integrates up to the bus time
    clock_hz: float = 50.0  # [Hz] sim/clock publication
    truth_hz: float = 50.0  # [Hz] sim/ground_truth, every 1/truth_hz of simulated time
    episode_hz: float = 2.0  # [Hz] sim/episode publication (and at every change)
    pause_s: float = 1.5  # [s] between two episodes of the loop
    point_clouds: bool = True  # publish LiDAR and radar point clouds
    n_opponents: int = -1  # [-] opponents per scenario; -1: the generator's 2–4
    wait_for_driver: bool = False  # start the first episode at the first control/command

    def __post_init__(self) -> None:
        if self.rate != "auto":
            try:
                fixed = float(self.rate)
            except ValueError:
                raise ValueError(f"rate must be a number > 0 or auto, got {self.rate!r}") from None
            if not fixed > 0:
                raise ValueError(f"rate must be > 0, got {self.rate}")
        for name in ("tick_hz", "clock_hz", "truth_hz", "episode_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")

    @property
    def auto(self) -> bool:
        """The clock's rate follows the fleet's lag (:class:`~services.runtime.RateGovernor`)."""
        return self.rate == "auto"

    @property
    def start_rate(self) -> float:
        """[-] the rate at start: the fixed one, or real time for auto."""
        return 1.0 if self.auto else float(self.rate)


def track_geometry(track: Track) -> TrackGeometry:
    return TrackGeometry(
        name=track.name,
        length=track.L,
        s=np.asarray(track.s),
        x=np.asarray(track.x),
        y=np.asarray(track.y),
        psi=np.asarray(track.psi),
        kappa=np.asarray(track.kappa),
        w_left=np.asarray(track.w_left),
        w_right=np.asarray(track.w_right),
    )


class SimBridge(Node):
    name = "sim_bridge"

    def __init__(self, settings: SimBridgeSettings, **kw: Any) -> None:
        super().__init__(**kw)
        self.settings = st = settings
        self.track = load_track(st.track)
        self.sim = Simulator(
            self.track, SimSettings(sensors=SensorSettings(point_clouds=st.point_clouds))
        )
        self.seed = st.scenario_seed
        self.rate = st.start_rate  # current clock rate; 0 while paused
        self.governor = RateGovernor(rate=self.rate) if st.auto else None
        self.mode = st.mode
        # a fleet starts its processes in any order: with wait_for_driver the car stays on
        # the grid until a controller speaks, instead of rolling off at the first corner
        self._waiting = st.wait_for_driver and st.mode != "idle"
        self._last_command = -math.inf  # [s] stamp of the newest command applied
        self._episode_start = -math.inf  # [s] simulated time the current episode began
        self._stale_commands = 0  # commands older than one applied, ignored
        self._next_episode: float | None = 0.0 if st.mode != "idle" and not self._waiting else None
        self._last_status = self.sim.status
        self.out = {
            name: self.publisher(name) for name in ("sim/clock", "sim/ground_truth", "sim/episode")
        }
        self.subscribe("control/command", self.on_command)
        if self.governor is not None:
            self.subscribe("plan/trajectory", self.on_trajectory)
        self.queryable("sim/track", self.on_track)
        self.queryable("sim/control", self.on_control)
        self.timer(st.tick_hz, self.tick, main=True)
        self.timer(st.clock_hz, self.publish_clock)
        self._next_truth = self._truth_after(self.sim.t)  # [s] of the next sim/ground_truth
        self.timer(st.episode_hz, self.publish_episode)

    def on_start(self) -> None:
        self.set_clock_rate(self.rate)

    # ---- inputs ------------------------------------------------------------------------------
    def on_command(self, msg: ControlCommand) -> None:
        if msg.header.stamp < self._last_command:
            # older than one already applied: a backlog a controller worked off late (a new
            # instance that was starved while it stood by); applying it would step back
            self._stale_commands += 1
            return
        if 0.0 < msg.state_stamp < self._episode_start:
            # computed for the car of the episode before (in flight at the reset): it would
            # steer the new car by the old one's state for a cycle or two
            self._stale_commands += 1
            return
        self._last_command = msg.header.stamp
        if self._waiting:
            self._waiting = False
            self._next_episode = self.now()
            self.log.info("a controller is on the bus: starting")
        if self.governor is not None:  # the whole loop's lag [s, simulated], sensors to here
            self.governor.lag(self.sim.t - (msg.state_stamp or msg.header.stamp))
        try:
            self.sim.set_command(msg.a_x, msg.delta)
        except ValueError as exc:
            self.log.warning("ignored command: %s", exc)

    def on_trajectory(self, msg: Trajectory) -> None:
        """The planning loop's lag [s, simulated], now minus the state it planned from, while
        this process runs in the real-time class: the control loop's lag then no longer shows
        a starved planner (docs/realtime.md). In the normal class it does."""
        if self.governor is not None and os.sched_getscheduler(0) in REALTIME_POLICIES:
            self.governor.lag(self.sim.t - msg.header.stamp, "plan")

    def on_track(self, req: TrackRequest) -> TrackGeometry:
        if req.name and req.name != self.track.name:
            return track_geometry(load_track(req.name))
        return track_geometry(self.track)

    def on_control(self, req: SimControlRequest) -> SimControlReply:
        cmd, sim, st = req.command, self.sim, self.settings
        try:
            if cmd in (SimCommand.reset, SimCommand.practice):
                if req.track and req.track != self.track.name:
                    self.track = load_track(req.track)
                    self.sim = sim = Simulator(self.track, self.sim.settings)
                self.mode = "practice" if cmd == SimCommand.practice else "loop"
                if req.seed is not None:
                    self.seed = req.seed
                self._waiting = False  # an explicit start does not wait for a driver
                self._start_episode(req.n_opponents)
                return SimControlReply(
                    ok=True, message=f"{self.mode} seed {self.seed}", episode_id=sim.episode_id
                )
            if cmd == SimCommand.start:
                self.mode = "loop" if self.mode == "idle" else self.mode
                self._next_episode = self.now()
                return SimControlReply(ok=True, message=f"{self.mode} starts")
            if cmd == SimCommand.stop:
                sim.stop("stopped by sim/control")
                self.mode, self._next_episode = "idle", None
                self.publish_episode()
                return SimControlReply(ok=True, message="stopped", episode_id=sim.episode_id)
            if cmd in (SimCommand.pause, SimCommand.resume, SimCommand.set_rate):
                resumed = self.governor.rate if self.governor is not None else st.start_rate
                rate = 0.0 if cmd == SimCommand.pause else (req.rate or resumed)
                if cmd == SimCommand.set_rate and not (req.rate and req.rate > 0):
                    return SimControlReply(ok=False, message="set_rate needs rate > 0")
                if cmd == SimCommand.set_rate and self.governor is not None:
                    self.governor = None  # an explicit rate ends --rate auto
                    self.log.info("rate set to %g: no longer automatic", rate)
                if not self.set_clock_rate(rate):
                    return SimControlReply(ok=False, message="this bus has no adjustable clock")
                self.rate = rate
                self.publish_clock()
                return SimControlReply(ok=True, message=f"rate {rate:g}")
            if cmd == SimCommand.inject_fault:
                if req.fault is None:
                    return SimControlReply(ok=False, message="inject_fault needs a fault")
                sim.inject(req.fault)
                return SimControlReply(ok=True, message=f"{req.fault.kind} on {req.fault.sensor}")
            if cmd == SimCommand.clear_faults:
                sim.clear_faults()
                return SimControlReply(ok=True, message="faults cleared")
        except (ValueError, LookupError, RuntimeError) as exc:
            return SimControlReply(ok=False, message=str(exc))
        return SimControlReply(ok=False, message=f"unknown command {cmd}")

    # ---- the loop ------------------------------------------------------------------------------
    def _start_episode(self, n_opponents: int | None = None) -> None:
        n = n_opponents if n_opponents is not None else self.settings.n_opponents
        if self.mode == "practice":
            scenario = practice(self.track, seed=self.seed)
        else:
            scenario = generate_scenario(
                self.seed, self.track, ScenarioSettings(), n_opponents=None if n < 0 else n
            )
        self.start(scenario)

    def start(self, scenario: Scenario) -> None:
        """Start ``scenario`` now: the loop's episodes and a benchmark's hand-made ones."""
        self.sim.reset(scenario)
        self._episode_start = self.sim.t
        if self._stale_commands:
            self.log.info("%d stale commands ignored last episode", self._stale_commands)
        self._last_command, self._stale_commands = -math.inf, 0  # a reset may send time back
        self.log.info(
            "episode %d: %s seed %d on %s, %d opponents, mu %.2f",
            self.sim.episode_id,
            scenario.kind,
            scenario.seed,
            self.track.name,
            len(scenario.opponents),
            scenario.mu,
        )
        self._next_episode = None
        self.publish_episode()

    def tick(self) -> None:
        sim, t_bus = self.sim, self.now()
        if self._next_episode is not None and t_bus >= self._next_episode:
            self._start_episode()
        dt = sim.vehicle.dt
        steps = 0
        max_steps = math.ceil(0.1 / dt)  # catch up at most 0.1 s per tick
        while sim.t + 0.5 * dt <= t_bus and steps < max_steps:
            for name, msg in sim.step():
                self.publisher(name).put(msg, stamp=sim.t)
            steps += 1
            if sim.t + 0.5 * dt >= self._next_truth:
                # on the simulated time grid, as the sensors are: a wall timer would sample
                # the steps with jitter, and a learned model reads the samples as evenly spaced
                self.publish_truth()
                self._next_truth = self._truth_after(sim.t)
        if self.governor is not None and self.rate > 0:
            self.governor.lag(t_bus - sim.t)  # the physics behind its own clock
            new = self.governor.update(time.monotonic())
            if new is not None and self.set_clock_rate(new):
                self.rate = new
                self.log.info("clock rate %.2f (auto)", new)
                self.publish_clock()
        if sim.status != self._last_status:
            self._last_status = sim.status
            self.publish_episode()
            if sim.done:
                self.log.info(
                    "episode %d ended: %s (%s)", sim.episode_id, sim.status.value, sim.reason
                )
                if self.mode != "idle":
                    self.seed += 1
                    self._next_episode = sim.t + self.settings.pause_s

    def publish_clock(self) -> None:
        self.out["sim/clock"].put(Clock(rate=self.rate, running=self.rate > 0), stamp=self.sim.t)

    def _truth_after(self, t: float) -> float:
        """[s] the truth grid's next point after the step nearest to ``t``."""
        period = 1.0 / self.settings.truth_hz
        return (math.floor(t / period + 0.5) + 1) * period

    def publish_truth(self) -> None:
        self.out["sim/ground_truth"].put(self.sim.ground_truth(), stamp=self.sim.t)

    def publish_episode(self) -> None:
        if self.sim.status != EpisodeStatus.idle:
            self.out["sim/episode"].put(self.sim.episode(), stamp=self.sim.t)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="limitrace run sim_bridge", description=__doc__)
    add_settings_args(p, SimBridgeSettings)
    add_fleet_args(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setup_logging(args.log_level)
    settings = settings_from_args(SimBridgeSettings, args)
    node = SimBridge(settings, car=args.car, instance=args.instance, seed=args.seed)
    return run_node(node, args, clock="wall", rate=settings.start_rate)
