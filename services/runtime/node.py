"""The Node: what a service declares, independent of the bus that hosts it (DESIGN §3).

A service subclasses :class:`Node`, and in ``__init__`` declares its inputs
(:meth:`Node.subscribe`), outputs (:meth:`Node.publisher`), timers
(:meth:`Node.timer`, rate in Hz of the bus clock) and queryables
(:meth:`Node.queryable`). A bus (:class:`~services.runtime.local.LocalBus` or
:class:`~services.runtime.zenoh_bus.ZenohBus`) binds the declarations and calls
the handlers one at a time, so node code needs no locks.

Payloads that fail to decode are dropped, counted per topic and logged at a
limited rate; a handler that raises is logged and counted; neither stops the node.

Hot swap (DESIGN §5): every node follows ``fleet/active/*`` and delivers a message only if
it comes from the active instance of the service that sent it (``header.source`` names the
service, ``header.instance`` the instance); messages of a standby instance are counted as
``inactive`` and skipped. A node started normally announces itself active; one started with
``standby`` waits until an announcement names it (or until no instance of its service has
been announced for ``CLAIM_AFTER_S``). A swap nominates the standby (an announcement whose
``header.source`` is ``NOMINATION_SOURCE``): only the nominee acts on it, by becoming active
and announcing itself. An active node that sees a newer announcement naming another instance
of its service retires: it stops publishing as active and, after ``RETIRE_AFTER_S``, stops.

A standby runs its main timer at a ``STANDBY_EVERY``-th of the rate: it stays warm (its
solver's warm start, its caches, its outputs for the swap's checks) at a fraction of the
cost. At full rate and at nice 10, a standby controller on two loaded cores fell behind its
own input queue, and once active spent a second or more working off the backlog with a
clock as old as its queue: about 30 missed control cycles per switch.
"""

from __future__ import annotations

import gc
import logging
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Generic, TypeVar

import numpy as np

from schemas import (
    DEFAULT_CAR,
    ActiveInstance,
    DecodeError,
    Health,
    Message,
    decode,
    encode,
    key,
    topic,
)

from .stats import HandlerTimes, LoopTimes, RateLimitedLog, TopicCounters

if TYPE_CHECKING:
    from .bus import Bus

__all__ = ["Node", "Publisher", "Queryable", "Subscription", "Timer", "package_version"]

M = TypeVar("M", bound=Message)

HEALTH_HZ = 1.0  # [Hz] health publication rate (DESIGN §5: 1–2 Hz)
ANNOUNCE_HZ = 2.0  # [Hz] the active instance repeats its fleet/active announcement
CLAIM_AFTER_S = 3.0  # [s] wall time without any active instance before a standby claims
RETIRE_AFTER_S = 0.5  # [s] a replaced instance keeps running this long, then stops
#: ``header.source`` of a swap's nomination (services.fleet.swap.switch): only the instance it names
#: acts on it, by becoming active and announcing itself; everyone else switches on that
NOMINATION_SOURCE = "launcher"
STANDBY_EVERY = 5  # [-] a standby (or retiring) instance runs one main-timer tick in this many


def package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("limitrace")
    except PackageNotFoundError:
        return "0.0.0"


@dataclass
class Subscription:
    topic: str
    key: str
    message: type[Message]
    handler: Callable[[Any], None]
    max_hz: float | None = None  # [Hz, wall] ZenohBus drops faster samples before Python
    #: a tap (:meth:`Node.tap`): ``key`` is a pattern (``*`` one chunk, ``**`` any number)
    #: and the handler takes ``(key, payload, t_ns)`` undecoded
    raw: bool = False


@dataclass
class Timer:
    hz: float
    callback: Callable[[], None]
    wall: bool = False  # True: wall clock (health), False: bus clock
    main: bool = False  # its rate is reported as the node's loop rate
    next_due: float = 0.0
    fired: int = 0
    standby_due: int = 0  # ticks due while the node stood by (one in STANDBY_EVERY runs)

    @property
    def period(self) -> float:
        return 1.0 / self.hz


@dataclass
class Queryable:
    topic: str
    key: str
    request: type[Message]
    reply: type[Message]
    handler: Callable[[Any], Message]


@dataclass
class Publisher(Generic[M]):
    """Handle returned by :meth:`Node.publisher`; ``put`` stamps and sends."""

    node: Node
    topic: str
    key: str
    message: type[M]
    seq: int = field(default=0)

    def put(self, msg: M, *, stamp: float | None = None) -> None:
        if not isinstance(msg, self.message):
            raise TypeError(
                f"{self.topic} carries {self.message.__name__}, not {type(msg).__name__}"
            )
        h = msg.header
        h.stamp = self.node.now() if stamp is None else stamp
        h.seq = self.seq
        h.source = self.node.source
        h.instance = self.node.instance
        self.seq += 1
        payload = encode(msg)
        self.node.counters.get(self.topic).published += 1
        self.node._bus_required().publish(self.key, payload)

    @property
    def observed(self) -> bool:
        """Whether anyone subscribes to this topic now: a message that costs work to make
        and that nobody takes need not be made."""
        return self.node._bus_required().observed(self.key)


#: the first ready node of this process has frozen the heap (Node.publish_health)
_heap_frozen = False


class Node:
    """Base class of every service. Subclasses set ``name`` and declare in ``__init__``."""

    name: ClassVar[str] = ""
    #: one active instance at a time (hot swap); False for services that run side by side,
    #: like several dashboards, which never announce, retire or get filtered
    exclusive: ClassVar[bool] = True

    def __init__(
        self,
        *,
        car: str = DEFAULT_CAR,
        variant: str = "",
        instance: str | None = None,
        version: str | None = None,
        seed: int = 0,
        standby: bool = False,
    ) -> None:
        if not self.name:
            raise TypeError(f"{type(self).__name__} must set the class attribute 'name'")
        self.car = car
        base = version or package_version()
        self.version = f"{base}+{variant}" if variant else base
        self.instance = instance or secrets.token_hex(3)
        self.instance_given = instance is not None  # LocalBus replaces a random one
        self.source = f"{self.name}@{self.version}"
        self.log = logging.getLogger(self.name)
        self.rng = np.random.default_rng(seed)  # LocalBus reseeds it from the bus seed
        self.ready = True  # False until the node produces its outputs; reported in health
        self.stop_requested = False  # set by request_stop(); the bus then stops the node
        self.subscriptions: list[Subscription] = []
        self.publishers: dict[str, Publisher[Any]] = {}
        self.timers: list[Timer] = []
        self.queryables: list[Queryable] = []
        self.counters = TopicCounters()
        self.handler_times = HandlerTimes()
        self.loop_times: dict[str, LoopTimes] = {}  # named loops, reported in health
        self._drops = RateLimitedLog(self.log)
        self._bus: Bus | None = None
        self._wall_start = time.monotonic()
        self._loop_mark: tuple[float, int] = (0.0, 0)
        self._loop_hz = 0.0
        self._health = self.publisher(f"fleet/health/{self.name}")
        self.timer(HEALTH_HZ, self.publish_health, wall=True)
        # hot swap: who is active, per service (newest epoch), and this node's own role
        self.standby = standby
        self.active: ActiveInstance | None = None  # this node's announcement while active
        self.active_of: dict[str, ActiveInstance] = {}
        self._wall = time.monotonic  # [s] clock of the claim and retire delays (tests replace it)
        self._epoch_now = time.time  # [s] epochs of announcements (LocalBus: its own time)
        self._own_seen = time.monotonic()  # last announcement of any instance of this service
        self._retire_at: float | None = None
        self._announce = self.publisher(f"fleet/active/{self.name}")
        self.subscribe("fleet/active/*", self._on_active)
        if self.exclusive:  # only an exclusive service announces, claims or retires
            self.timer(ANNOUNCE_HZ, self._announce_tick, wall=True)

    # ---- declarations --------------------------------------------------------------
    def subscribe(
        self, name: str, handler: Callable[[Any], None], *, max_hz: float | None = None
    ) -> Subscription:
        """Call ``handler(msg)`` for every valid message on topic ``name``.

        ``max_hz``: the node needs at most this rate [Hz of wall time]; on Zenoh, faster
        samples are dropped by the session's downsampling before they reach Python (LocalBus
        delivers every one: it is the deterministic reference)."""
        if max_hz is not None and not max_hz > 0:
            raise ValueError(f"max_hz must be > 0, got {max_hz}")
        sub = Subscription(name, key(name, self.car), topic(name).message, handler, max_hz)
        self.subscriptions.append(sub)
        return sub

    def tap(self, pattern: str, handler: Callable[[str, bytes, int], None]) -> Subscription:
        """Call ``handler(key, payload, t_ns)`` for every sample whose key matches the key
        expression ``pattern`` (absolute, e.g. ``limitrace/ego/**``), undecoded: the
        recorder's input. ``t_ns`` is the arrival time [ns]: on Zenoh the Unix time the
        router stamped the sample with as it passed (its own clock, before the sample
        waited anywhere), on LocalBus the bus time. ZenohBus drains a tap in batches, at
        least every ``MAX_WAIT_S``, rather than waking the executor per sample: a recorder
        takes every sample of the fleet. Taps are not counted per topic and not filtered by
        the active instance."""
        sub = Subscription(pattern, pattern, Message, handler, raw=True)
        self.subscriptions.append(sub)
        return sub

    def publisher(self, name: str) -> Publisher[Any]:
        """The output handle for topic ``name`` (one per topic)."""
        if name not in self.publishers:
            t = topic(name)
            if t.kind != "pub":
                raise ValueError(f"{name} is a queryable, not a published topic")
            self.publishers[name] = Publisher(self, name, key(name, self.car), t.message)
        return self.publishers[name]

    def timer(
        self, hz: float, callback: Callable[[], None], *, main: bool = False, wall: bool = False
    ) -> Timer:
        """Call ``callback()`` at ``hz`` on the bus clock (``wall=True``: wall clock)."""
        if not hz > 0:
            raise ValueError(f"timer rate must be positive, got {hz}")
        t = Timer(hz, callback, wall=wall, main=main)
        self.timers.append(t)
        return t

    def queryable(self, name: str, handler: Callable[[Any], Message]) -> Queryable:
        """Answer queries on ``name``: ``handler(request) -> reply``."""
        t = topic(name)
        if t.kind != "query" or t.reply is None:
            raise ValueError(f"{name} is not a queryable topic")
        q = Queryable(name, key(name, self.car), t.message, t.reply, handler)
        self.queryables.append(q)
        return q

    # ---- services for handlers -----------------------------------------------------
    def now(self) -> float:
        """Bus time [s]: simulated time in the fleet and on LocalBus."""
        return self._bus_required().now()

    def query(self, name: str, request: Message, *, timeout: float = 1.0) -> Any | None:
        """Send a query on ``name`` and return the decoded reply, or None if none came."""
        t = topic(name)
        if t.reply is None:
            raise ValueError(f"{name} is not a queryable topic")
        payload = self._bus_required().query(key(name, self.car), encode(request), timeout)
        if payload is None:
            return None
        try:
            return decode(payload, t.reply)
        except DecodeError as exc:
            self._drops.warning(f"reply:{name}", f"bad reply on {name}: {exc}")
            return None

    def record_loop(self, name: str, ms: float) -> None:
        """One run of the named loop took ``ms`` [ms] (wall); reported in the next health."""
        lt = self.loop_times.get(name)
        if lt is None:
            lt = self.loop_times[name] = LoopTimes()
        lt.add_ms(ms)

    def set_clock_rate(self, rate: float) -> bool:
        """Ask the bus to run its clock at ``rate`` (the simulator's); False if it cannot."""
        return self._bus_required().set_rate(rate)

    def request_stop(self) -> None:
        """Ask the hosting bus to stop this node after the current handler."""
        self.stop_requested = True

    def on_start(self) -> None:
        """Called once after the bus is bound, before the first timer or message."""

    def on_stop(self) -> None:
        """Called once when the node stops."""

    # ---- called by the bus ------------------------------------------------------------
    def bind(self, bus: Bus) -> None:
        self._bus = bus

    def _bus_required(self) -> Bus:
        if self._bus is None:
            raise RuntimeError(f"{self.name} is not attached to a bus")
        return self._bus

    def deliver(self, sub: Subscription, payload: bytes, key: str = "", t_ns: int = 0) -> None:
        """Decode a payload for ``sub`` and run its handler, counting drops and errors (a
        tap's handler gets the sample's ``key``, the payload and its arrival ``t_ns``)."""
        if sub.raw:
            self._run(sub.topic, sub.handler, key, payload, t_ns)
            return
        st = self.counters.get(sub.topic)
        st.received += 1
        try:
            msg = decode(payload, sub.message)
        except DecodeError as exc:
            st.dropped += 1
            st.last_drop_reason = exc.reason.value
            self._drops.warning(f"drop:{sub.topic}", f"dropped a payload on {sub.topic}: {exc}")
            return
        if not self.from_active(sub.topic, msg):
            st.inactive += 1
            return
        self._run(sub.topic, sub.handler, msg)

    # ---- hot swap -----------------------------------------------------------------------
    def from_active(self, topic_name: str, msg: Message) -> bool:
        """Whether ``msg`` comes from the active instance of its service (fleet topics and
        services with no announcement yet: always)."""
        if topic_name.startswith("fleet/"):
            return True
        service = msg.header.source.partition("@")[0]
        a = self.active_of.get(service)
        return a is None or a.instance == msg.header.instance

    def on_start_role(self) -> None:
        """Called by the bus before ``on_start``: a node not in standby announces itself."""
        self._own_seen = self._wall()
        if self.exclusive and not self.standby:
            self._become_active(self._epoch_now())

    def _become_active(self, epoch: float) -> None:
        self.standby = False
        self.active = ActiveInstance(
            service=self.name, version=self.version, instance=self.instance, epoch=epoch
        )
        self.active_of[self.name] = self.active
        self.log.info("active (%s, epoch %.3f)", self.instance, epoch)
        self._announce.put(self.active)

    def _on_active(self, msg: ActiveInstance) -> None:
        if msg.header.source == NOMINATION_SOURCE and msg.instance != self.instance:
            # a nomination: consumers keep the old instance until the nominee, already at
            # full rate, announces itself (it may take a moment to read its nomination)
            return
        prev = self.active_of.get(msg.service)
        if prev is not None and msg.epoch < prev.epoch:
            return  # an older announcement (a late repeat of a replaced instance)
        if prev is not None and msg.instance != prev.instance:  # a switch, not a first sight
            self.log.info("%s: active instance %s (%s)", msg.service, msg.instance, msg.version)
        self.active_of[msg.service] = msg
        if msg.service != self.name or not self.exclusive:
            return
        self._own_seen = self._wall()
        if msg.instance == self.instance:
            if self.active is None or self.active.epoch != msg.epoch:
                self._become_active(msg.epoch)
        elif self.active is not None:
            self.log.info("replaced by %s (%s): retiring", msg.instance, msg.version)
            self.active = None
            self.standby = True
            self._retire_at = self._wall() + RETIRE_AFTER_S

    def _announce_tick(self) -> None:
        now = self._wall()
        if self.active is not None:
            self._announce.put(self.active)
        elif self._retire_at is not None:
            if now >= self._retire_at:
                self.request_stop()
        elif self.standby and now - self._own_seen > CLAIM_AFTER_S and not self._backlogged():
            self.log.warning("no active %s for %.0f s: claiming", self.name, CLAIM_AFTER_S)
            self._become_active(self._epoch_now())

    def _backlogged(self) -> bool:
        """Messages wait in this node's queue: an announcement may be among them (a node
        starved while it starts must not claim on the strength of its own backlog)."""
        backlog = getattr(self._bus, "backlog", None)
        return bool(backlog is not None and backlog() > 0)

    def fire(self, timer: Timer) -> None:
        if timer.main and self.standby and self.exclusive:
            timer.standby_due += 1
            if timer.standby_due % STANDBY_EVERY:
                return
        timer.fired += 1
        self._run("timer", timer.callback)

    def serve(self, q: Queryable, payload: bytes) -> bytes:
        """Answer one query; raises ``ValueError`` with a message for a bad request."""
        st = self.counters.get(q.topic)
        st.received += 1
        try:
            req = decode(payload, q.request)
        except DecodeError as exc:
            st.dropped += 1
            st.last_drop_reason = exc.reason.value
            raise ValueError(str(exc)) from None
        t0 = time.perf_counter()
        try:
            reply = q.handler(req)
        finally:
            self.handler_times.add(time.perf_counter() - t0)
        reply.header.stamp = self.now()
        reply.header.source = self.source
        reply.header.instance = self.instance
        return encode(reply)

    def _run(self, what: str, fn: Callable[..., None], *args: Any) -> None:
        t0 = time.perf_counter()
        try:
            fn(*args)
        except Exception as exc:
            self.counters.get(f"error:{what}").dropped += 1
            self.log.exception("handler for %s failed: %s", what, exc)
        finally:
            self.handler_times.add(time.perf_counter() - t0)

    # ---- health -----------------------------------------------------------------------
    def loop_hz(self) -> float:
        """Measured rate of the main timer (or the fastest bus timer) in bus time."""
        bus_timers = [t for t in self.timers if not t.wall]
        if not bus_timers:
            return 0.0
        main = next((t for t in bus_timers if t.main), max(bus_timers, key=lambda t: t.hz))
        now = self.now()
        t_mark, n_mark = self._loop_mark
        if now > t_mark:
            if t_mark > 0.0 or n_mark > 0:
                self._loop_hz = (main.fired - n_mark) / (now - t_mark)
            self._loop_mark = (now, main.fired)
        return self._loop_hz

    def health(self) -> Health:
        p50, p99 = self.handler_times.percentiles_ms()
        return Health(
            service=self.name,
            version=self.version,
            instance=self.instance,
            uptime_s=time.monotonic() - self._wall_start,
            loop_hz=self.loop_hz(),
            handler_p50_ms=p50,
            handler_p99_ms=p99,
            topics=self.counters.snapshot(),
            ready=self.ready,
            role="active" if self.active is not None or not self.exclusive else "standby",
            loops={name: lt.drain() for name, lt in self.loop_times.items()},
            cpu_s=time.process_time(),
        )

    def publish_health(self) -> None:
        global _heap_frozen
        if self.ready and not _heap_frozen:
            # what the warm-up built (compiled kernels, caches, the first solves) lives as long
            # as the process: out of the collector's sight too (see ZenohBus.run); once per
            # process, so that the garbage of later nodes (LocalBus trials) stays collectable
            gc.freeze()
            _heap_frozen = True
        self._health.put(self.health())
