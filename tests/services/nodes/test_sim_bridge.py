"""sim_bridge over real Zenoh: its topics and their rates, sim/track, sim/control."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
from collections import defaultdict
from typing import Any

import numpy as np
import pytest
from numpy.random import default_rng

from racing.sim import SensorSettings, SensorSuite
from schemas import (
    Episode,
    GroundTruth,
    SimCommand,
    SimControlReply,
    SimControlRequest,
    TrackGeometry,
    TrackRequest,
    decode,
    encode,
    key,
    topic,
)
from services.nodes.sim_bridge import SimBridge, SimBridgeSettings
from services.runtime import LocalBus
from tests.services.runtime.test_zenoh_bus import alive, wait_for

RATES = {  # [Hz] in simulated time
    **{f"sensors/{k}": hz for k, hz in SensorSuite(SensorSettings(), default_rng(0)).rates.items()},
    "sim/clock": 50,
    "sim/ground_truth": 50,
}


def query(session: Any, name: str, req: Any, timeout: float = 5.0) -> Any:
    for reply in session.get(key(name), payload=encode(req), timeout=timeout):
        if reply.ok is not None:
            return decode(bytes(reply.ok.payload.to_bytes()), topic(name).reply)
    raise AssertionError(f"no reply on {name}")


@pytest.mark.fleet
def test_sim_bridge_topics_rates_and_control(router_endpoint: str, client_session: Any) -> None:
    stamps: dict[str, list[float]] = defaultdict(list)
    episodes: list[Episode] = []
    lock = threading.Lock()

    def on(name: str) -> Any:
        cls = topic(name).message

        def cb(sample: Any) -> None:
            msg = decode(bytes(sample.payload.to_bytes()), cls)
            with lock:
                stamps[name].append(getattr(msg, "t_meas", msg.header.stamp))
                if isinstance(msg, Episode):
                    episodes.append(msg)

        return cb

    subs = [client_session.declare_subscriber(key(n), on(n)) for n in [*RATES, "sim/episode"]]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services",
            "run",
            "sim_bridge",
            "--connect",
            router_endpoint,
            "--scenario-seed",
            "5",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        wait_for(lambda: alive(client_session, "sim_bridge"), 30, "sim_bridge's token")
        wait_for(lambda: len(stamps["sim/clock"]) > 300, 30, "3 s of sim/clock")
        with lock:
            t_hi = max(stamps["sim/clock"]) - 0.5
            t_lo = t_hi - 2.0
            for name, hz in RATES.items():
                n = sum(t_lo <= t < t_hi for t in stamps[name])
                assert abs(n / 2.0 - hz) <= 0.1 * hz + 1, f"{name}: {n / 2.0} Hz, expected {hz}"
        geo = query(client_session, "sim/track", TrackRequest())
        assert isinstance(geo, TrackGeometry) and geo.name == "yas_north"
        assert geo.length == pytest.approx(3002, rel=0.005) and geo.x.shape == geo.w_left.shape
        first = episodes[-1].episode_id
        reply = query(
            client_session, "sim/control", SimControlRequest(command=SimCommand.reset, seed=42)
        )
        assert isinstance(reply, SimControlReply) and reply.ok, reply
        wait_for(lambda: episodes and episodes[-1].seed == 42, 10, "the episode of seed 42")
        assert episodes[-1].episode_id == first + 1 and episodes[-1].status == "running"
        bad = query(
            client_session, "sim/control", SimControlRequest(command=SimCommand.inject_fault)
        )
        assert not bad.ok and "needs a fault" in bad.message
    finally:
        for s in subs:
            s.undeclare()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=15)
    assert proc.returncode == 0, out


def test_sim_bridge_on_local_bus_loops_scenarios() -> None:
    bus = LocalBus()
    node = bus.add(SimBridge(SimBridgeSettings(point_clouds=False, pause_s=0.5)))
    seen: list[Episode] = []
    truth: list[GroundTruth] = []
    from services.nodes.echo import Echo

    sink = Echo([])
    sink.subscribe("sim/episode", seen.append)
    sink.subscribe("sim/ground_truth", truth.append)
    bus.add(sink)
    bus.run_until(22.0)  # no controller: the car brakes, the 20 s episode ends, the next starts
    ids = sorted({e.episode_id for e in seen})
    assert ids[:2] == [1, 2]
    ended = [e for e in seen if e.episode_id == 1 and e.status != "running"]
    assert ended and ended[-1].metrics["command_timeouts"] == 1  # it braked, then it ended
    assert ended[-1].status in ("success", "collision")  # a braking car may be rear-ended
    assert 2 <= len(truth[-1].opponents) <= 4
    assert node.seed == node.sim.episode_id - 1  # one seed per episode, counting up


def test_sim_bridge_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="rate must be > 0"):
        SimBridgeSettings(rate="0")
    with pytest.raises(ValueError, match="or auto"):
        SimBridgeSettings(rate="fast")
    auto = SimBridgeSettings(rate="auto")
    assert auto.auto and auto.start_rate == 1.0
    assert SimBridgeSettings(rate="0.5").start_rate == 0.5


def test_with_wait_for_driver_the_first_episode_starts_at_the_first_command() -> None:
    from schemas import ControlCommand
    from services.nodes.echo import Echo

    bus = LocalBus()
    sim = bus.add(SimBridge(SimBridgeSettings(mode="practice", wait_for_driver=True)))
    driver = Echo([])
    bus.add(driver)
    bus.run_until(2.0)
    assert sim.sim.episode_id == 0  # still on the grid: no episode without a driver
    driver.publisher("control/command").put(ControlCommand(a_x=0.0, delta=0.0))
    bus.run_until(3.0)
    assert sim.sim.episode_id == 1 and 0.9 < sim.sim.episode_t <= 1.0


def test_a_command_older_than_one_applied_is_ignored() -> None:
    """A controller that works off a backlog late (a new instance starved while it stood by)
    sends commands older than the one the car already follows: they are not applied."""
    from schemas import ControlCommand

    sim = SimBridge(SimBridgeSettings(mode="practice", point_clouds=False))

    def command(stamp: float, a_x: float) -> ControlCommand:
        c = ControlCommand(a_x=a_x, delta=0.0)
        c.header.stamp = stamp
        return c

    sim.on_command(command(1.00, 2.0))
    sim.on_command(command(0.50, -5.0))  # stale
    assert sim.sim.cmd[0] == pytest.approx(2.0) and sim._stale_commands == 1
    sim.on_command(command(1.02, 1.0))
    assert sim.sim.cmd[0] == pytest.approx(1.0)


def test_the_truth_is_sampled_on_the_simulated_time_grid() -> None:
    """sim/ground_truth every 1/truth_hz of simulated time, whatever the stepping timer's
    rate: a learned model reads its samples as evenly spaced."""
    from services.harness.stack import Tape

    bus = LocalBus()
    bus.add(SimBridge(SimBridgeSettings(mode="practice", point_clouds=False, tick_hz=30.0)))
    tape = bus.add(Tape(("sim/ground_truth",)))
    bus.run_until(3.0)
    t = np.array([g.header.stamp for g in tape.of("sim/ground_truth")])
    assert len(t) > 100
    assert np.allclose(np.diff(t), 0.02, atol=1e-9)


def test_a_new_episode_is_not_driven_by_the_car_before() -> None:
    """At a reset the command the old car was given is dropped, and a command computed for a
    state of the episode before (in flight at the reset) is not applied to the new car."""
    from schemas import ControlCommand

    bus = LocalBus()
    sim = bus.add(SimBridge(SimBridgeSettings(mode="idle", point_clouds=False)))
    bus.run_until(1.0)
    sim.on_command(ControlCommand(a_x=-9.0, delta=0.3, state_stamp=0.98))
    assert sim.sim.cmd == (-9.0, 0.3)
    reply = sim.on_control(SimControlRequest(command=SimCommand.reset, seed=4))
    assert reply.ok and sim.sim.cmd == (0.0, 0.0)
    t0 = sim.sim.t
    late = ControlCommand(a_x=-8.0, delta=0.2, state_stamp=t0 - 0.02)
    late.header.stamp = t0 + 0.01
    sim.on_command(late)
    assert sim.sim.cmd == (0.0, 0.0) and sim._stale_commands == 1
    sim.on_command(ControlCommand(a_x=2.0, delta=0.0, state_stamp=t0 + 0.02))
    assert sim.sim.cmd == (2.0, 0.0)


@pytest.mark.parametrize("realtime", [False, True])
def test_rate_auto_watches_the_plan_loop_only_in_the_real_time_class(realtime: bool) -> None:
    """In the normal class the control loop's lag shows a starved planner; in the real-time
    class it does not, so plan/trajectory lags feed the rate governor (docs/realtime.md)."""
    import os

    import numpy as np

    from schemas import Trajectory

    if realtime and os.geteuid() != 0:
        pytest.skip("the real-time class needs root")
    bus = LocalBus()
    sim = bus.add(SimBridge(SimBridgeSettings(mode="practice", rate="auto", point_clouds=False)))
    msg = Trajectory(points=np.zeros((2, 9)))
    msg.header.stamp = sim.sim.t - 0.3  # planned from a state 0.3 s old
    tid = threading.get_native_id()
    try:
        if realtime:
            os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(1))
        sim.on_trajectory(msg)
    finally:
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    assert sim.governor is not None
    assert sim.governor._lags["plan"] == ([pytest.approx(0.3)] if realtime else [])
