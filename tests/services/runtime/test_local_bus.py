"""LocalBus: simulated-time timers, ordered delivery, drops counted, reproducible traces."""

from __future__ import annotations

import gc
from typing import Any

import numpy as np
import pytest

from schemas import ControlCommand, Health, Imu, OpticalSpeed, encode, key
from services.runtime import LocalBus, Node


class Sensor(Node):
    """Publishes a noisy IMU sample at 100 Hz (noise from the node's seeded rng)."""

    name = "sensor"

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.out = self.publisher("sensors/imu")
        self.timer(100.0, self.tick, main=True)

    def tick(self) -> None:
        self.out.put(Imu(t_meas=self.now(), acc=self.rng.normal(size=3), gyro=np.zeros(3)))


class Filter(Node):
    """Turns each IMU sample into a command, and records what it saw."""

    name = "filter"

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.seen: list[tuple[float, float]] = []
        self.out = self.publisher("control/command")
        self.subscribe("sensors/imu", self.on_imu)

    def on_imu(self, msg: Imu) -> None:
        self.seen.append((self.now(), msg.header.stamp))
        self.out.put(ControlCommand(a_x=float(msg.acc[0]), delta=0.0))


class Sink(Node):
    name = "sink"

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.health_seen: list[Health] = []
        self.commands: list[ControlCommand] = []
        self.subscribe("control/command", self.commands.append)
        self.subscribe("fleet/health/sensor", self.health_seen.append)


def run(seed: int, jitter: float = 0.002) -> LocalBus:
    bus = LocalBus(seed=seed, latency_s=0.001, jitter_s=jitter, trace=True)
    bus.add_all([Sensor(), Filter(), Sink()])
    bus.run_until(2.0)
    return bus


def test_timers_fire_at_simulated_instants() -> None:
    bus = LocalBus()
    sensor = bus.add(Sensor())
    stamps: list[float] = []
    sink = Sink()
    sink.subscribe("sensors/imu", lambda m: stamps.append(m.header.stamp))
    bus.add(sink)
    bus.run_until(1.0)
    assert len(stamps) == 100
    assert np.allclose(np.diff(stamps), 0.01)
    assert sensor.publishers["sensors/imu"].seq == 100
    assert bus.now() == 1.0


def test_latency_delays_delivery() -> None:
    bus = LocalBus(latency_s={key("sensors/imu"): 0.02})
    bus.add(Sensor())
    filt = bus.add(Filter())
    bus.run_until(0.5)
    delays = [recv - sent for recv, sent in filt.seen]
    assert np.allclose(delays, 0.02)


def test_a_publisher_is_observed_once_a_node_subscribes_to_its_topic() -> None:
    bus = LocalBus()
    sensor = bus.add(Sensor())
    assert not sensor.out.observed
    bus.add(Filter())  # subscribes to sensors/imu
    assert sensor.out.observed


def test_a_node_moves_the_heap_out_of_the_collectors_sight_once_it_is_ready(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """gc.freeze() at the first health report of a ready node: a later full collection walks
    only what was allocated since (~170 ms less, at a moment the collector would pick)."""
    from services.runtime import node

    monkeypatch.setattr(node, "_heap_frozen", False)
    gc.unfreeze()
    try:
        bus = LocalBus()
        sensor = bus.add(Sensor())
        sensor.ready = False
        sensor.publish_health()
        assert gc.get_freeze_count() == 0  # not before it is ready: its warm-up still runs
        sensor.ready = True
        sensor.publish_health()
        assert gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()


def data_trace(bus: LocalBus) -> list[tuple[float, str, str, bytes]]:
    """The trace less health messages, which carry wall-clock measurements by design."""
    assert bus.trace is not None
    return [(e.t, e.key, e.receiver, e.payload) for e in bus.trace if "/fleet/health/" not in e.key]


def test_same_seed_same_trace_other_seed_other_trace() -> None:
    a, b, c = data_trace(run(7)), data_trace(run(7)), data_trace(run(8))
    assert len(a) > 300
    assert a == b
    assert [e[3] for e in a] != [e[3] for e in c]


def test_health_is_published_with_counts() -> None:
    bus = run(1)
    bus.run_until(2.1)  # the health published at 2.0 arrives after the latency
    sink = next(n for n in bus.nodes if isinstance(n, Sink))
    assert len(sink.health_seen) == 2  # 1 Hz over 2 s
    h = sink.health_seen[-1]
    assert h.service == "sensor" and h.topics["sensors/imu"].published in (199, 200)
    assert h.loop_hz == pytest.approx(100.0, rel=0.02)


def test_garbage_is_dropped_counted_and_the_node_keeps_running() -> None:
    bus = LocalBus()
    filt = bus.add(Filter())
    junk = [
        b"\x00\x01garbage",
        encode(OpticalSpeed(t_meas=0.0, vx=1.0, vy=0.0)),  # wrong type on sensors/imu
    ]
    for i, payload in enumerate(junk):
        bus.call_at(0.1 * (i + 1), lambda p=payload: bus.publish(key("sensors/imu"), p))
    bus.add(Sensor())
    bus.run_until(0.5)
    st = filt.counters.get("sensors/imu")
    assert st.dropped == 2
    assert st.received == 2 + 50
    assert len(filt.seen) == 50


def test_a_failing_handler_is_counted_not_fatal() -> None:
    class Fragile(Node):
        name = "fragile"

        def __init__(self) -> None:
            super().__init__()
            self.n = 0
            self.subscribe("sensors/imu", self.on_imu)

        def on_imu(self, msg: Imu) -> None:
            self.n += 1
            if self.n % 2:
                raise RuntimeError("boom")

    bus = LocalBus()
    bus.add(Sensor())
    f = bus.add(Fragile())
    bus.run_until(0.1)
    assert f.n == 10
    assert f.counters.get("error:sensors/imu").dropped == 5


def test_queries_are_answered_in_process() -> None:
    from schemas import SimControlReply, SimControlRequest

    class Server(Node):
        name = "server"

        def __init__(self) -> None:
            super().__init__()
            self.queryable("sim/control", lambda req: SimControlReply(ok=True, message=req.command))

    bus = LocalBus()
    bus.add(Server())
    client = bus.add(Sink())
    reply = client.query("sim/control", SimControlRequest(command="reset", seed=3))
    assert isinstance(reply, SimControlReply) and reply.ok and reply.message == "reset"
    assert client.query("wm/rollout", SimControlRequest(command="reset")) is None  # nobody serves


def test_publisher_refuses_the_wrong_type() -> None:
    bus = LocalBus()
    f = bus.add(Filter())
    with pytest.raises(TypeError, match="control/command carries ControlCommand"):
        f.out.put(Imu(t_meas=0.0, acc=np.zeros(3), gyro=np.zeros(3)))


def test_a_tap_gets_every_matching_key_undecoded_with_its_time() -> None:
    """``**`` matches any number of chunks, zero included, as in Zenoh; a tap's handler gets
    the key, the bytes as published and the bus time in ns."""
    from services.runtime.local import _chunks_match

    for pattern, k, hit in (
        ("a/**", "a/b/c", True),
        ("a/**", "a", True),
        ("a/**/c", "a/c", True),
        ("a/**/c", "a/x/y/c", True),
        ("a/**/c", "a/x/y/d", False),
        ("a/*/c", "a/x/y/c", False),
        ("**", "x/y", True),
    ):
        assert _chunks_match(pattern.split("/"), k.split("/")) is hit, (pattern, k)

    class Tapper(Node):
        name = "tapper"

        def __init__(self) -> None:
            super().__init__()
            self.got: list[tuple[str, bytes, int]] = []
            self.tap("limitrace/ego/sensors/**", lambda k, p, t: self.got.append((k, p, t)))

    bus = LocalBus()
    tapper = bus.add(Tapper())
    bus.call_at(0.25, lambda: bus.publish("limitrace/ego/sensors/imu", b"\x01"))
    bus.call_at(0.5, lambda: bus.publish("limitrace/ego/state/ego", b"\x02"))
    bus.run_for(1.0)
    assert tapper.got == [("limitrace/ego/sensors/imu", b"\x01", 250_000_000)]
