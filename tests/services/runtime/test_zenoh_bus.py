"""Real processes over real Zenoh: garbage is survived and counted; SIGTERM stops cleanly."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from typing import Any

import msgpack
import numpy as np
import pytest

from schemas import Clock, Health, Imu, OpticalSpeed, decode, encode, key
from services.runtime import Node, SimClock, ZenohBus, ZenohSettings
from tests.conftest import REPO

pytestmark = pytest.mark.fleet


def wait_for(pred: Any, timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def alive(session: Any, service: str) -> list[str]:
    return [
        str(r.ok.key_expr)
        for r in session.liveliness().get(f"limitrace/ego/fleet/alive/{service}/**", timeout=0.5)
        if r.ok is not None
    ]


def start_echo(endpoint: str, *topics: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "services", "echo", *topics, "--connect", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def test_node_survives_garbage_and_counts_it(router_endpoint: str, client_session: Any) -> None:
    proc = start_echo(router_endpoint, "sensors/imu")
    try:
        wait_for(lambda: alive(client_session, "echo"), 20, "the echo node's liveliness token")
        health: list[Health] = []
        sub = client_session.declare_subscriber(
            key("fleet/health/echo"),
            lambda s: health.append(decode(bytes(s.payload.to_bytes()), Health)),
        )
        time.sleep(0.3)
        imu_key = key("sensors/imu")
        garbage = [
            bytes(np.random.default_rng(0).integers(0, 256, 200, dtype=np.uint8)),  # random bytes
            encode(OpticalSpeed(t_meas=0.0, vx=3.0, vy=0.0)),  # the wrong message type
            msgpack.packb({"header": {"schema": "Imu/1.0"}, "t_meas": 1.0}),  # missing fields
            msgpack.packb({"header": {"schema": "Imu/9.0"}, "t_meas": 1.0}),  # newer major
        ]
        for payload in garbage * 5:
            client_session.put(imu_key, payload)
        client_session.put(imu_key, encode(Imu(t_meas=4.5, acc=np.ones(3), gyro=np.zeros(3))))

        def counted() -> bool:
            st = health[-1].topics.get("sensors/imu") if health else None
            return st is not None and st.dropped == 20 and st.received == 21

        wait_for(counted, 10, "health to count 20 drops of 21 received")
        assert proc.poll() is None, "the node died"
        sub.undeclare()
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
    assert "Imu/1.0" in out and "t_meas=4.5" in out
    assert "dropped a payload on sensors/imu" in out


def test_sigterm_stops_cleanly(router_endpoint: str, client_session: Any) -> None:
    """SIGTERM ends the node with exit code 0 and its liveliness token goes (how fast is a
    benchmark's matter; communicate's timeout only keeps a hang from stalling the suite)."""
    proc = start_echo(router_endpoint, "sensors/imu", "state/ego")
    wait_for(lambda: alive(client_session, "echo"), 20, "the echo node's liveliness token")
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=30)
    assert proc.returncode == 0
    wait_for(lambda: not alive(client_session, "echo"), 20, "the token to go")
    assert proc.returncode == 0
    wait_for(lambda: not alive(client_session, "echo"), 5, "the liveliness token to go")


class Ticker(Node):
    name = "ticker"

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.stamps: list[float] = []
        self.timer(50.0, lambda: self.stamps.append(self.now()), main=True)


def test_bus_timers_follow_the_sim_clock(router_endpoint: str, client_session: Any) -> None:
    bus = ZenohBus(ZenohSettings(connect=(router_endpoint,)), clock="sim")
    node = Ticker()
    stop = threading.Event()
    th = threading.Thread(target=bus.run, args=(node, stop), daemon=True)
    th.start()
    try:
        time.sleep(0.5)
        assert node.stamps == [], "bus timers must wait for sim/clock"
        pub = client_session.declare_publisher(key("sim/clock"))
        t_sim = 100.0
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:  # the sim runs at 2x real time
            clock = Clock(rate=2.0)
            clock.header.stamp = t_sim
            pub.put(encode(clock))
            time.sleep(0.01)
            t_sim += 0.02
        wait_for(lambda: len(node.stamps) > 40, 5, "ticks")
        stamps = np.array(node.stamps)
        assert stamps[0] >= 100.0
        # ~50 Hz in simulated time: 2 s of sim time in 1 s of wall time → ~100 ticks
        assert 60 <= len(stamps) <= 115
    finally:
        stop.set()
        th.join(timeout=5)
        bus.close()


def test_a_topic_is_observed_while_a_subscriber_anywhere_matches_it(
    router_endpoint: str, client_session: Any
) -> None:
    """Zenoh's matching status, through the router: work for a topic nobody takes can stop."""
    bus = ZenohBus(ZenohSettings(connect=(router_endpoint,)), clock="wall")
    topic = key("wm/prediction")
    try:
        assert not bus.observed(topic)
        sub = client_session.declare_subscriber(key("wm/*"), lambda _s: None)
        wait_for(lambda: bus.observed(topic), 5, "the subscriber to be seen")
        sub.undeclare()
        wait_for(lambda: not bus.observed(topic), 5, "the subscriber to be gone")
    finally:
        bus.close()


def test_sim_clock_freezes_when_the_simulator_stops() -> None:
    clock = SimClock(max_ahead_s=0.03)
    msg = Clock(rate=1.0)
    msg.header.stamp = 10.0
    clock.update(msg)
    time.sleep(0.1)
    assert 10.0 < clock.now() <= 10.03 + 1e-9
    assert clock.wall_delay(10.05) == float("inf")  # past the extrapolation: the next message


def test_sim_clock_extrapolates_at_the_clock_rate_and_never_goes_back() -> None:
    clock = SimClock(max_ahead_s=10.0)
    msg = Clock(rate=0.25)
    msg.header.stamp = 5.0
    clock.update(msg)
    time.sleep(0.2)
    t = clock.now()
    assert 5.0 + 0.25 * 0.15 < t < 5.0 + 0.25 * 1.0  # a quarter of the wall time
    msg.header.stamp = 5.01  # a message behind the extrapolation: time holds
    clock.update(msg)
    assert clock.now() >= t
    msg.header.stamp = 0.0  # a reset goes back
    clock.update(msg)
    assert clock.now() < 1.0


def test_a_rate_capped_subscription_takes_at_most_its_rate(
    router_endpoint: str, client_session: Any
) -> None:
    """``subscribe(..., max_hz=20)``: Zenoh's ingress downsampling drops the faster samples
    before Python; another topic of the same node still gets every one."""
    from services.runtime import ingress_limits

    class Two(Node):
        name = "two"
        exclusive = False

        def __init__(self) -> None:
            super().__init__()
            self.capped: list[float] = []
            self.full: list[float] = []
            self.subscribe("sensors/imu", lambda m: self.capped.append(m.t_meas), max_hz=20.0)
            self.subscribe("sensors/optical_speed", lambda m: self.full.append(m.t_meas))

    node = Two()
    assert ingress_limits(node) == {key("sensors/imu"): 20.0}
    bus = ZenohBus(ZenohSettings(connect=(router_endpoint,)), max_hz=ingress_limits(node))
    stop = threading.Event()
    th = threading.Thread(target=bus.run, args=(node, stop), daemon=True)
    th.start()
    try:
        wait_for(lambda: alive(client_session, "two"), 10, "the node's liveliness token")
        time.sleep(0.3)
        for i in range(200):  # 1 s at 200 Hz on both topics
            imu = Imu(t_meas=i, acc=np.zeros(3), gyro=np.zeros(3))
            client_session.put(key("sensors/imu"), encode(imu))
            optical = OpticalSpeed(t_meas=i, vx=1.0, vy=0.0)
            client_session.put(key("sensors/optical_speed"), encode(optical))
            time.sleep(0.005)
        wait_for(lambda: len(node.full) == 200, 10, "every uncapped sample")
        assert 5 <= len(node.capped) <= 30  # ~20 Hz over ~1 s of wall time
    finally:
        stop.set()
        th.join(timeout=5)
        bus.close()
    with pytest.raises(ValueError, match="max_hz"):
        Two().subscribe("sensors/gnss", lambda m: None, max_hz=0.0)


_SIGNALLED_EXECUTOR = """
import logging, signal, sys, threading, time
from services.runtime import ZenohBus, ZenohSettings
from services.runtime.run import stop_on_signals
from tests.services.runtime.test_zenoh_bus import Ticker

class SlowLog(logging.Handler):  # a loaded machine's stderr: the handler outlasts the wait
    def emit(self, record):
        time.sleep(0.05)

log = logging.getLogger("ticker")
log.addHandler(SlowLog())
log.setLevel(logging.INFO)
bus = ZenohBus(ZenohSettings(connect=(sys.argv[1],)), clock="wall")
node = Ticker()  # no subscriptions: nothing but its 50 Hz timer wakes the executor
stop = stop_on_signals(bus, log)
main = threading.get_ident()
threading.Timer(1.0, lambda: signal.pthread_kill(main, signal.SIGTERM)).start()
bus.run(node, stop)  # on the main thread, where Python runs signal handlers (as run_node)
bus.close()
print("stopped after", len(node.stamps), "ticks", flush=True)
"""


def test_sigterm_while_the_executor_waits_stops_it_even_if_the_handler_is_slow(
    router_endpoint: str,
) -> None:
    """run_node's SIGTERM handler interrupts the executor's timed wait; when the handler
    outlasts that wait (its log line on a loaded machine), CPython 3.11's
    ``SimpleQueue.get(timeout=…)`` goes on waiting without a bound, and a node with no input
    never stopped (a sim_bridge left running after SIGTERM). The handler wakes the bus."""
    proc = subprocess.run(
        [sys.executable, "-c", _SIGNALLED_EXECUTOR, router_endpoint],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=REPO,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "stopped after" in proc.stdout
