"""ZenohBus: one process per node, talking over real Zenoh (DESIGN §3).

Zenoh delivers samples and queries on its own threads; this bus queues them and
runs every handler, timer and query on one executor thread, so node code is
single-threaded. Timers read the bus clock: in the fleet that is the
simulator's ``sim/clock`` (like ROS ``use_sim_time``); the simulator itself runs
on a scaled wall clock. A timer that falls behind skips the missed ticks rather
than bursting.

Every thread wake-up costs tens of µs on a small virtual machine, so the executor also
fires the timers (no ticker thread). Samples still reach the queue through zenoh-python's
own callback thread per subscription: a callback run directly on Zenoh's receiving thread
(``indirect=False``) can deadlock the session's shutdown, which holds the GIL while it
waits for that thread.
"""

from __future__ import annotations

import gc
import json
import logging
import math
import queue
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import zenoh

from schemas import Clock, DecodeError, decode, key
from schemas.topics import alive_key

from . import env
from .node import Node, Queryable, Subscription

__all__ = [
    "ScaledWallClock",
    "SimClock",
    "ZenohBus",
    "ZenohSettings",
    "config_document",
    "credentials_file",
    "identity_credentials",
    "ingress_limits",
    "read_credentials",
    "zenoh_config",
]

log = logging.getLogger("limitrace.zenoh")

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class ZenohSettings:
    """How a process joins the fleet. Environment: ``LIMITRACE_ZENOH_CONNECT`` (comma
    separated endpoints), ``LIMITRACE_ZENOH_MODE``, ``LIMITRACE_ZENOH_LISTEN``,
    ``LIMITRACE_ZENOH_CREDENTIALS`` (a ``user:password`` file) and ``LIMITRACE_ZENOH_CA``
    (the CA of ``tls/`` endpoints). A router also takes the users it admits, its access
    control and its TLS key pair (:mod:`services.fleet.security` makes them)."""

    connect: tuple[str, ...] = (DEFAULT_ROUTER,)  # endpoints to connect to
    listen: tuple[str, ...] = ()  # endpoints to listen on (router mode)
    mode: Literal["client", "peer", "router"] = "client"  # client: all traffic via the router
    credentials: str = ""  # file holding `user:password`; "" joins without authentication
    ca: str = ""  # CA certificate (PEM) the router's TLS certificate must chain to
    users_file: str = ""  # router: the `user:password` lines it admits ("" admits anyone)
    access_control: dict[str, Any] | None = None  # router: Zenoh's access_control section
    tls_key: str = ""  # router: private key (PEM) of its tls/ endpoints
    tls_cert: str = ""  # router: certificate (PEM) of its tls/ endpoints

    @classmethod
    def from_env(cls, **overrides: Any) -> ZenohSettings:
        values: dict[str, Any] = {
            "connect": env.zenoh_endpoints("connect") or cls.connect,
            "listen": env.zenoh_endpoints("listen") or cls.listen,
            "mode": env.zenoh_mode(cls.mode),
            "credentials": env.zenoh_credentials(),
            "ca": env.zenoh_ca(),
        }
        values.update({k: v for k, v in overrides.items() if v})
        if values["mode"] not in ("client", "peer", "router"):
            raise ValueError(f"zenoh mode must be client, peer or router, got {values['mode']!r}")
        return cls(**values)


def read_credentials(path: str) -> tuple[str, str]:
    """``(user, password)`` from a file holding ``user:password`` (one line); ValueError,
    naming the file, for anything else."""
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read().strip()
    except OSError as exc:
        raise ValueError(f"cannot read the Zenoh credentials {path}: {exc.strerror}") from None
    user, sep, password = text.partition(":")
    if not sep or not user or not password or "\n" in text:
        raise ValueError(f"{path} must hold one line `user:password`")
    return user, password


def credentials_file(folder: str | Path, identity: str) -> Path:
    """The file of ``identity``'s Zenoh credentials in a secrets folder."""
    return Path(folder) / f"zenoh_{identity}"


def identity_credentials(identity: str, environ: Mapping[str, str] | None = None) -> str:
    """The credentials file a process of ``identity`` joins with: ``LIMITRACE_ZENOH_CREDENTIALS``
    if set, else ``zenoh_{identity}`` in ``LIMITRACE_SECRETS`` if that is set (``limitrace
    up`` and compose set it), else "" (no authentication: the router of a test or a bench).
    FileNotFoundError if the secrets folder holds no file for ``identity``."""
    explicit = env.zenoh_credentials(environ)
    if explicit:
        return explicit
    folder = env.secrets_dir("", environ)
    if not folder:
        return ""
    path = credentials_file(folder, identity)
    if not path.is_file():
        raise FileNotFoundError(f"no Zenoh credentials for {identity!r} in {folder}")
    return str(path)


def config_document(
    settings: ZenohSettings, *, max_hz: dict[str, float] | None = None
) -> dict[str, Any]:
    """A Zenoh configuration as a JSON5 document: multicast scouting off (containers carry
    no multicast), the session's credentials (read from their file) and TLS trust, and for a
    router the users it admits, its access control and its TLS key pair (docs/security.md).
    The one source of every configuration the project writes: the sessions' own
    (:func:`zenoh_config`), compose's router's and ``limitrace zenoh-config``'s.

    ``max_hz``: key expression → the most samples per second this session takes (ingress
    downsampling, in Zenoh's own threads: a dropped sample never reaches Python)."""
    doc: dict[str, Any] = {"mode": settings.mode, "scouting": {"multicast": {"enabled": False}}}
    if settings.connect and settings.mode != "router":
        doc["connect"] = {"endpoints": list(settings.connect)}
    if settings.listen:
        doc["listen"] = {"endpoints": list(settings.listen)}
    transport: dict[str, Any] = {}
    usrpwd: dict[str, str] = {}
    if settings.credentials:
        usrpwd["user"], usrpwd["password"] = read_credentials(settings.credentials)
    if settings.users_file:
        usrpwd["dictionary_file"] = settings.users_file
    if usrpwd:
        transport["auth"] = {"usrpwd": usrpwd}
    tls = {
        "root_ca_certificate": settings.ca,
        "listen_private_key": settings.tls_key,
        "listen_certificate": settings.tls_cert,
    }
    if any(tls.values()):
        transport["link"] = {"tls": {k: v for k, v in tls.items() if v}}
    if transport:
        doc["transport"] = transport
    if settings.access_control is not None:
        doc["access_control"] = settings.access_control
    if max_hz:
        rules = [{"key_expr": k, "freq": hz} for k, hz in sorted(max_hz.items())]
        doc["downsampling"] = [{"messages": ["put"], "flows": ["ingress"], "rules": rules}]
    return doc


def zenoh_config(
    settings: ZenohSettings, *, max_hz: dict[str, float] | None = None
) -> zenoh.Config:
    """The session's Zenoh config: :func:`config_document`."""
    return zenoh.Config.from_json5(json.dumps(config_document(settings, max_hz=max_hz)))


class ScaledWallClock:
    """Simulated time that runs at ``rate`` × wall time; the simulator's own clock."""

    def __init__(self, rate: float = 1.0, start: float = 0.0) -> None:
        self._lock = threading.Lock()
        self._t0, self._w0, self._rate = start, time.monotonic(), rate

    @property
    def rate(self) -> float:
        return self._rate

    def now(self) -> float:
        with self._lock:
            return self._t0 + (time.monotonic() - self._w0) * self._rate

    def set_rate(self, rate: float) -> None:
        if rate < 0:
            raise ValueError("rate must be >= 0")
        with self._lock:
            w = time.monotonic()
            self._t0 += (w - self._w0) * self._rate
            self._w0, self._rate = w, rate

    def wall_delay(self, t: float) -> float:
        """Wall seconds until bus time ``t`` (inf while paused)."""
        dt = t - self.now()
        if dt <= 0:
            return 0.0
        return math.inf if self._rate <= 0 else dt / self._rate


class SimClock:
    """Bus time from ``sim/clock`` messages, extrapolated between them (DESIGN §5, "Time").

    The bus hands the clock messages to :meth:`update` on its executor, in order with the
    data, so a node's time advances with what it has processed: a starved node sees time
    slow down, never its inputs go silent. Between messages time runs on at the clock's
    rate, at most ``max_ahead_s`` simulated seconds past the last stamp, so a stalled, slowed
    or dead simulator holds time still instead of letting deadlines expire. Time never goes
    back, except for a reset (a stamp more than 1 s behind the last).
    Before the first message, time is 0 and bus timers do not fire.
    """

    def __init__(self, max_ahead_s: float = 0.03) -> None:
        self._lock = threading.Lock()
        self._stamp: float | None = None
        self._wall = 0.0
        self._rate = 0.0
        self._max = max_ahead_s  # [s] simulated
        self._floor = -math.inf  # the last time returned: now() is monotonic

    def update(self, msg: Clock) -> None:
        with self._lock:
            stamp = msg.header.stamp
            if self._stamp is not None and stamp < self._stamp - 1.0:
                log.info("sim clock went back from %.3f to %.3f s (reset)", self._stamp, stamp)
                self._floor = -math.inf
            self._stamp = stamp
            self._wall = time.monotonic()
            self._rate = msg.rate if msg.running else 0.0

    @property
    def rate(self) -> float:
        return self._rate

    def now(self) -> float:
        with self._lock:
            if self._stamp is None:
                return 0.0
            ahead = min((time.monotonic() - self._wall) * self._rate, self._max)
            self._floor = max(self._floor, self._stamp + ahead)
            return self._floor

    def wall_delay(self, t: float) -> float:
        with self._lock:
            if self._stamp is None or self._rate <= 0:
                return math.inf
            if t > self._stamp + self._max:
                return math.inf  # beyond what this clock extrapolates: the next message
        dt = t - self.now()
        return 0.0 if dt <= 0 else dt / self._rate


def ingress_limits(node: Node) -> dict[str, float]:
    """Key → max rate [Hz] of a node's rate-capped subscriptions; a key that any subscription
    wants at full rate is not capped."""
    out: dict[str, float] = {}
    full = {s.key for s in node.subscriptions if s.max_hz is None}
    for s in node.subscriptions:
        if s.max_hz is not None and s.key not in full:
            out[s.key] = max(out.get(s.key, 0.0), s.max_hz)
    return out


_DELIVER, _SERVE, _CLOCK, _WAKE = 0, 1, 2, 3
MAX_WAIT_S = 0.05  # [s] wall: the executor looks at its timers and taps at least this often
#: [samples] a tap's FIFO, ~25 s of the whole fleet: while it is full, Zenoh's receiving thread
#: waits and the router, behind it, drops samples for this session
TAP_CAPACITY = 16384


def _arrival_ns(sample: zenoh.Sample) -> int:
    """[ns, Unix] when a sample arrived: the timestamp the router gave it as it passed (Zenoh
    routers stamp every sample by default), else now."""
    ts = sample.timestamp
    if ts is None:
        return time.time_ns()
    return int(ts.get_time_as_ntp64().as_nanos())


class ZenohBus:
    """Hosts one node on a Zenoh session.

    Args:
        settings: endpoints and mode.
        clock: ``"sim"`` to follow ``sim/clock``; ``"wall"`` for a scaled wall clock
            (the simulator's), at ``rate``.
        session: an already open session to reuse (tests, the launcher's router).
        max_hz: key expression → samples per second the session takes at most
            (:func:`ingress_limits` of the node it will host).
    """

    def __init__(
        self,
        settings: ZenohSettings | None = None,
        *,
        clock: Literal["sim", "wall"] = "sim",
        rate: float = 1.0,
        session: zenoh.Session | None = None,
        max_hz: dict[str, float] | None = None,
    ) -> None:
        self.settings = settings or ZenohSettings.from_env()
        self._own_session = session is None
        self.session = session or zenoh.open(zenoh_config(self.settings, max_hz=max_hz))
        self.clock: ScaledWallClock | SimClock = (
            ScaledWallClock(rate) if clock == "wall" else SimClock()
        )
        self._queue: queue.SimpleQueue[tuple[int, Any, Any]] = queue.SimpleQueue()
        self._pubs: dict[str, Any] = {}
        self._declared: list[Any] = []
        self._taps: list[tuple[Subscription, Any]] = []

    # ---- Bus protocol -------------------------------------------------------------------
    def now(self) -> float:
        return self.clock.now()

    def _publisher(self, key_expr: str) -> Any:
        pub = self._pubs.get(key_expr)
        if pub is None:
            pub = self._pubs[key_expr] = self.session.declare_publisher(key_expr)
        return pub

    def publish(self, key_expr: str, payload: bytes) -> None:
        self._publisher(key_expr).put(payload)

    def observed(self, key_expr: str) -> bool:
        """Zenoh's matching status: a subscriber anywhere on the network matches (~2 µs)."""
        return bool(self._publisher(key_expr).matching_status.matching)

    def query(self, key_expr: str, payload: bytes, timeout: float) -> bytes | None:
        for reply in self.session.get(key_expr, payload=payload, timeout=timeout):
            if reply.ok is not None:
                return bytes(reply.ok.payload.to_bytes())
            log.warning("query %s answered with an error: %s", key_expr, _err_text(reply))
        return None

    def wake(self) -> None:
        """Wake the executor, which then looks at its stop event; safe in a signal handler.

        Set the stop event, then call this: in CPython 3.11 a signal that interrupts
        ``SimpleQueue.get(timeout=…)`` and whose handler outlasts the timeout leaves the
        wait unbounded (the timeout it recomputes is negative), so a node with no input
        would never see the event. ``SimpleQueue.put`` is reentrant and ends that wait."""
        self._queue.put((_WAKE, None, None))

    def backlog(self) -> int:
        """Items waiting for the executor (samples, clock updates, queries)."""
        return self._queue.qsize()

    def set_rate(self, rate: float) -> bool:
        """Set the rate of a scaled wall clock (``clock="wall"``); False on a sim clock."""
        if isinstance(self.clock, ScaledWallClock):
            self.clock.set_rate(rate)
            return True
        return False

    # ---- hosting ------------------------------------------------------------------------
    def run(self, node: Node, stop: threading.Event) -> None:
        """Bind ``node``, serve it until ``stop`` is set, then undeclare everything."""
        node.bind(self)
        if isinstance(self.clock, SimClock):
            self._declared.append(
                self.session.declare_subscriber(key("sim/clock", node.car), self._on_clock)
            )
        taps: list[tuple[Subscription, Any]] = []
        for sub in node.subscriptions:
            if sub.raw:  # a tap: a FIFO the executor drains, no thread wake-up per sample
                zsub = self.session.declare_subscriber(
                    sub.key, zenoh.handlers.FifoChannel(TAP_CAPACITY)
                )
                taps.append((sub, zsub))
                self._declared.append(zsub)
                continue
            self._declared.append(self.session.declare_subscriber(sub.key, self._sample_cb(sub)))
        self._taps = taps
        for q in node.queryables:
            self._declared.append(self.session.declare_queryable(q.key, self._query_cb(q)))
        for pub_key in (p.key for p in node.publishers.values()):
            self._pubs[pub_key] = self.session.declare_publisher(pub_key)
        token = self.session.liveliness().declare_token(
            alive_key(node.name, node.version, node.instance, node.car)
        )
        node.on_start_role()
        node.on_start()
        # The start-up heap (numpy, numba, torch, pydantic: ~300k objects) lives as long as
        # the process. A full collection walks all of it, ~170 ms here, at a moment the
        # collector picks, in the middle of a control cycle; frozen, it walks only what the
        # node allocates from now on. One collection first, while nothing waits on the node.
        gc.collect()
        gc.freeze()
        log.info("%s %s (%s) up", node.name, node.version, node.instance)
        try:
            self._executor(node, stop)
        finally:
            stop.set()
            try:
                node.on_stop()
            finally:
                token.undeclare()
                for obj in self._declared:
                    obj.undeclare()
                for pub in self._pubs.values():
                    pub.undeclare()
                self._declared.clear()
                self._pubs.clear()
                self._taps = []

    def close(self) -> None:
        if self._own_session:
            self.session.close()

    # ---- internals ------------------------------------------------------------------------
    def _on_clock(self, sample: zenoh.Sample) -> None:
        # through the executor's queue: time advances in order with the data (SimClock)
        self._queue.put((_CLOCK, None, bytes(sample.payload.to_bytes())))

    def _update_clock(self, payload: bytes) -> None:
        try:
            msg = decode(payload, Clock)
        except DecodeError as exc:
            log.warning("bad sim/clock payload: %s", exc)
            return
        assert isinstance(self.clock, SimClock)
        self.clock.update(msg)

    def _sample_cb(self, sub: Subscription) -> Any:
        put = self._queue.put

        def cb(sample: zenoh.Sample) -> None:
            put((_DELIVER, sub, bytes(sample.payload.to_bytes())))

        return cb

    def _query_cb(self, q: Queryable) -> Any:
        put = self._queue.put

        def cb(query: zenoh.Query) -> None:
            put((_SERVE, q, query))

        return cb

    def _executor(self, node: Node, stop: threading.Event) -> None:
        """Serve the queue in order and fire the timers that are due between items."""
        get = self._queue.get
        wall = ScaledWallClock(1.0)
        timers = [(t, wall if t.wall else self.clock) for t in node.timers]
        for t, clk in timers:
            t.next_due = clk.now() + t.period
        taps = self._taps
        while not stop.is_set() and not node.stop_requested:
            wait = MAX_WAIT_S
            for sub, zsub in taps:
                while (sample := zsub.try_recv()) is not None:
                    node.deliver(
                        sub,
                        bytes(sample.payload.to_bytes()),
                        str(sample.key_expr),
                        _arrival_ns(sample),
                    )
            for t, clk in timers:
                now = clk.now()
                if now >= t.next_due:
                    node.fire(t)
                    missed = math.floor((now - t.next_due) / t.period)
                    t.next_due += (missed + 1) * t.period  # skip missed ticks, no burst
                elif now < t.next_due - 2.0 * t.period - 1.0:
                    t.next_due = now + t.period  # the clock went back (a reset)
                wait = min(wait, clk.wall_delay(t.next_due))
            try:
                kind, what, data = get(timeout=wait) if wait > 0 else get(block=False)
            except queue.Empty:
                continue
            if kind == _DELIVER:
                node.deliver(what, data)
            elif kind == _CLOCK:
                self._update_clock(data)
            elif kind == _SERVE:
                self._answer(node, what, data)
            # _WAKE: nothing to do but look at the stop event again

    def _answer(self, node: Node, q: Queryable, query: zenoh.Query) -> None:
        payload = bytes(query.payload.to_bytes()) if query.payload is not None else b""
        try:
            try:
                reply = node.serve(q, payload)
            except Exception as exc:
                query.reply_err(str(exc).encode())
                return
            query.reply(query.key_expr, reply)
        finally:
            # finalise now: a querier that waits for the end of the replies would otherwise
            # wait until this object is garbage (the executor's next queue item)
            query.drop()


def _err_text(reply: zenoh.Reply) -> str:
    err = reply.err
    if err is None:
        return ""
    try:
        return bytes(err.payload.to_bytes()).decode(errors="replace")
    except Exception:
        return "?"
