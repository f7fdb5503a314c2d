"""Hot swap in the runtime (DESIGN §5): consumers take a service's outputs only from its
active instance; a newer fleet/active announcement switches them without interleaving; the
replaced instance retires; a standby claims when no instance is active."""

from __future__ import annotations

import itertools
from typing import Any

from schemas import ActiveInstance, ControlCommand
from services.runtime import LocalBus, Node
from services.runtime.node import NOMINATION_SOURCE


class _Controller(Node):
    name = "controller"

    def __init__(self, a_x: float, main: bool = False, **kw: Any) -> None:
        super().__init__(**kw)
        self.a_x = a_x
        self.out = self.publisher("control/command")
        self.timer(50.0, lambda: self.out.put(ControlCommand(a_x=self.a_x, delta=0.0)), main=main)


class _Sim(Node):
    name = "sim_bridge"

    def __init__(self) -> None:
        super().__init__()
        self.got: list[tuple[float, str]] = []
        self.subscribe("control/command", self._on_command)

    def _on_command(self, m: ControlCommand) -> None:
        self.got.append((self.now(), m.header.instance))


class _Clock:
    """A wall clock the test moves by hand."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _fleet(
    standby_b: bool = True, main: bool = False
) -> tuple[LocalBus, _Controller, _Controller, _Sim]:
    bus = LocalBus()
    sim = bus.add(_Sim())
    a = bus.add(_Controller(1.0, main=main, instance="a"))
    b = bus.add(_Controller(2.0, main=main, instance="b", standby=standby_b))
    return bus, a, b, sim


def test_a_standby_runs_its_main_loop_at_a_fifth_and_at_full_rate_once_active() -> None:
    """Warm at a fraction of the cost, and no gap at the switch: the standby's ticks stay on
    the 50 Hz grid, so the first one after the switch is at most a period away."""
    bus, a, b, sim = _fleet(main=True)
    swap = ActiveInstance(service="controller", version=b.version, instance="b", epoch=1e12)
    for n in (sim, a, b):
        bus.call_at(1.0, lambda n=n: n._on_active(swap))
    bus.run_until(1.0)
    assert 9 <= b.out.seq <= 11 and 49 <= a.out.seq <= 51  # 50 Hz / STANDBY_EVERY
    bus.run_until(2.0)
    assert 58 <= b.out.seq <= 62  # + 50 at full rate
    times = [t for t, _ in sim.got]
    assert max(t1 - t0 for t0, t1 in itertools.pairwise(times)) <= 1.5 * 0.02 + 1e-9


def test_a_standby_instance_produces_but_is_not_taken() -> None:
    bus, a, b, sim = _fleet()
    bus.run_until(1.0)
    assert a.active is not None and b.active is None
    assert {i for _, i in sim.got} == {"a"}
    assert sim.counters.get("control/command").inactive >= 40  # b's 50 Hz, skipped
    assert b.health().role == "standby" and a.health().role == "active"


def test_a_swap_switches_consumers_once_and_the_old_one_retires() -> None:
    bus, a, b, sim = _fleet()
    clock = _Clock()
    a._wall = b._wall = clock
    swap = ActiveInstance(service="controller", version=b.version, instance="b", epoch=1e12)
    bus.call_at(1.0, lambda: sim._on_active(swap))  # what the bus delivers to everyone
    bus.call_at(1.0, lambda: a._on_active(swap))
    bus.call_at(1.0, lambda: b._on_active(swap))
    bus.run_until(2.0)
    seq = [i for _, i in sim.got]
    k = seq.index("b")
    assert set(seq[:k]) == {"a"} and set(seq[k:]) == {"b"}  # no interleaving
    times = [t for t, _ in sim.got]
    assert max(t1 - t0 for t0, t1 in itertools.pairwise(times)) <= 1.5 * 0.02 + 1e-9
    assert b.active is not None and b.active.epoch == 1e12 and a.active is None
    assert not a.stop_requested  # retires only after RETIRE_AFTER_S of wall time
    clock.t = 10.0
    bus.run_until(3.0)
    assert a.stop_requested and not b.stop_requested


def test_consumers_switch_when_the_nominee_announces_itself_not_at_its_nomination() -> None:
    """A swap nominates the standby; it may read that a moment later than everyone else, and
    until then it stands by at a fifth of the rate. Consumers keep the old instance until
    the nominee, at full rate, announces itself: no gap and no interleaving."""
    bus, a, b, sim = _fleet(main=True)
    nom = ActiveInstance(service="controller", version=b.version, instance="b", epoch=1e12)
    nom.header.source = NOMINATION_SOURCE
    bus.call_at(1.0, lambda: sim._on_active(nom))
    bus.call_at(1.0, lambda: a._on_active(nom))
    bus.run_until(1.05)
    assert sim.active_of["controller"].instance == "a" and a.active is not None  # ignored
    bus.call_at(1.2, lambda: b._on_active(nom))  # the nominee reads its nomination late
    bus.run_until(2.0)
    assert b.active is not None and a.active is None and sim.active_of["controller"].instance == "b"
    seq = [i for _, i in sim.got]
    k = seq.index("b")
    assert set(seq[:k]) == {"a"} and set(seq[k:]) == {"b"}
    times = [t for t, _ in sim.got]
    assert max(t1 - t0 for t0, t1 in itertools.pairwise(times)) <= 1.5 * 0.02 + 1e-9


def test_an_older_announcement_does_not_switch_back() -> None:
    _bus, a, b, sim = _fleet()
    new = ActiveInstance(service="controller", version=b.version, instance="b", epoch=1e12)
    old = ActiveInstance(service="controller", version=a.version, instance="a", epoch=1.0)
    for n in (sim, a, b):
        n._on_active(new)
        n._on_active(old)  # a late repeat of the replaced instance
    assert sim.active_of["controller"].instance == "b"
    msg = ControlCommand(a_x=0.0, delta=0.0)
    msg.header.source, msg.header.instance = f"controller@{a.version}", "a"
    assert sim.from_active("control/command", msg) is False
    msg.header.instance = "b"
    assert sim.from_active("control/command", msg) is True


def test_a_standby_claims_when_nobody_is_active() -> None:
    bus = LocalBus()
    sim = bus.add(_Sim())
    clock = _Clock()
    b = _Controller(2.0, instance="b", standby=True)
    b._wall = clock
    bus.add(b)
    bus.run_until(1.0)
    assert b.active is None
    clock.t = 5.0  # more than CLAIM_AFTER_S without any announcement
    bus.run_until(2.0)
    assert b.active is not None
    assert sim.active_of["controller"].instance == "b" and sim.got


def test_services_that_run_side_by_side_are_never_filtered() -> None:
    class _Viewer(Node):
        name = "viewer"
        exclusive = False

    bus = LocalBus()
    v1, v2 = bus.add(_Viewer(instance="v1")), bus.add(_Viewer(instance="v2"))
    bus.run_until(1.0)
    assert v1.active is None and v2.active is None and "viewer" not in v1.active_of
    assert not v1.stop_requested and not v2.stop_requested
