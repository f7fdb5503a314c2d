"""LocalBus: every node in one process, driven by simulated time (DESIGN §3).

Timers fire at exact simulated instants; a published payload is delivered to
every subscriber after the configured latency (default 0), in publication
order; queries are answered synchronously. Events at the same instant run in
the order they were scheduled, so a run is a pure function of the nodes and the
seed. Payloads go through the real codec, so LocalBus exercises the wire
contract exactly as the fleet does.
"""

from __future__ import annotations

import heapq
import itertools
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from .node import Node, Queryable, Subscription, Timer

__all__ = ["LocalBus", "TraceEntry"]

log = logging.getLogger("limitrace.localbus")


def _chunks_match(pattern: list[str], chunks: list[str]) -> bool:
    """Zenoh's key-expression match: ``*`` is one chunk, ``**`` any number (zero included)."""
    if "**" in pattern:
        i = pattern.index("**")
        head, tail = pattern[:i], pattern[i + 1 :]
        return any(
            _chunks_match(head, chunks[:i]) and _chunks_match(tail, chunks[j:])
            for j in range(i, len(chunks) + 1)
        )
    return len(pattern) == len(chunks) and all(
        p in ("*", c) for p, c in zip(pattern, chunks, strict=True)
    )


@dataclass(frozen=True)
class TraceEntry:
    """One delivered payload, for reproducibility checks."""

    t: float  # [s] delivery time
    key: str
    receiver: str
    payload: bytes


class LocalBus:
    """Deterministic in-process bus.

    Args:
        seed: seeds the latency jitter and each node's ``rng`` (``np.random.Generator``).
        latency_s: delivery delay [s] for every topic, or a dict key → delay.
        jitter_s: extra uniform random delay in [0, jitter_s] [s].
        trace: keep a :class:`TraceEntry` of every delivery in ``self.trace``.
    """

    def __init__(
        self,
        *,
        seed: int = 0,
        latency_s: float | dict[str, float] = 0.0,
        jitter_s: float = 0.0,
        trace: bool = False,
    ) -> None:
        self.seed = seed
        self._latency = latency_s
        self._jitter = jitter_s
        self._rng = np.random.default_rng(seed)
        self._t = 0.0
        self._events: list[tuple[float, int, Callable[[], None]]] = []
        self._order = itertools.count()
        self._subs: dict[str, list[tuple[Node, Subscription]]] = {}
        self._matches: dict[str, list[tuple[Node, Subscription]]] = {}  # key → subscribers
        self._queryables: dict[str, tuple[Node, Queryable]] = {}
        self.nodes: list[Node] = []
        self.trace: list[TraceEntry] | None = [] if trace else None

    # ---- Bus protocol ---------------------------------------------------------------
    def now(self) -> float:
        return self._t

    def _subscribers(self, key: str) -> list[tuple[Node, Subscription]]:
        """Subscriptions matching ``key``; a ``*`` chunk matches any one chunk (Zenoh's)."""
        hit = self._matches.get(key)
        if hit is None:
            chunks = key.split("/")
            hit = [
                entry
                for pattern, entries in self._subs.items()
                if _chunks_match(pattern.split("/"), chunks)
                for entry in entries
            ]
            self._matches[key] = hit
        return hit

    def publish(self, key: str, payload: bytes) -> None:
        for node, sub in self._subscribers(key):
            delay = self._delay(key)
            self._schedule(self._t + delay, self._delivery(node, sub, payload, key))

    def observed(self, key: str) -> bool:
        return bool(self._subscribers(key))

    def query(self, key: str, payload: bytes, timeout: float) -> bytes | None:
        entry = self._queryables.get(key)
        if entry is None:
            return None
        node, q = entry
        try:
            return node.serve(q, payload)
        except Exception as exc:
            node.log.warning("query on %s failed: %s", q.topic, exc)
            return None

    def set_rate(self, rate: float) -> bool:
        """LocalBus runs as fast as it can; a rate does not apply."""
        return False

    # ---- hosting ----------------------------------------------------------------------
    def add(self, node: Node) -> Node:
        """Bind ``node`` and schedule its timers from the current time."""
        node.bind(self)
        node.rng = np.random.default_rng([self.seed, len(self.nodes)])
        if not node.instance_given:
            node.instance = f"local{len(self.nodes)}"  # reproducible payloads
        self.nodes.append(node)
        for sub in node.subscriptions:
            self._subs.setdefault(sub.key, []).append((node, sub))
        self._matches.clear()
        for q in node.queryables:
            if q.key in self._queryables:
                raise ValueError(f"two queryables on {q.key}")
            self._queryables[q.key] = (node, q)
        node._epoch_now = self.now  # reproducible announcements
        node.on_start_role()
        node.on_start()
        for timer in node.timers:
            timer.next_due = self._t + timer.period
            self._schedule(timer.next_due, self._tick(node, timer))
        return node

    def add_all(self, nodes: Iterable[Node]) -> None:
        for n in nodes:
            self.add(n)

    def remove(self, node: Node) -> None:
        """Detach a node: no more deliveries, timers or queries for it."""
        node.on_stop()
        self.nodes.remove(node)
        for subs in self._subs.values():
            subs[:] = [(n, s) for n, s in subs if n is not node]
        self._queryables = {k: v for k, v in self._queryables.items() if v[0] is not node}

    def call_at(self, t: float, fn: Callable[[], None]) -> None:
        """Run ``fn`` at simulated time ``t`` (for tests and scripted scenarios)."""
        self._schedule(max(t, self._t), fn)

    def run_until(self, t_end: float) -> None:
        """Process every event up to and including ``t_end``; the clock ends at ``t_end``."""
        while self._events and self._events[0][0] <= t_end:
            t, _, fn = heapq.heappop(self._events)
            self._t = t
            fn()
        self._t = max(self._t, t_end)

    def run_for(self, dt: float) -> None:
        self.run_until(self._t + dt)

    def stop(self) -> None:
        for node in list(self.nodes):
            self.remove(node)

    # ---- internals --------------------------------------------------------------------
    def _schedule(self, t: float, fn: Callable[[], None]) -> None:
        heapq.heappush(self._events, (t, next(self._order), fn))

    def _delay(self, key: str) -> float:
        base = self._latency.get(key, 0.0) if isinstance(self._latency, dict) else self._latency
        if self._jitter > 0.0:
            base += float(self._rng.uniform(0.0, self._jitter))
        return base

    def _delivery(
        self, node: Node, sub: Subscription, payload: bytes, key: str
    ) -> Callable[[], None]:
        def run() -> None:
            if node not in self.nodes:
                return
            if self.trace is not None:
                self.trace.append(TraceEntry(self._t, sub.key, node.name, payload))
            node.deliver(sub, payload, key, round(self._t * 1e9))

        return run

    def _tick(self, node: Node, timer: Timer) -> Callable[[], None]:
        start = self._t
        k = itertools.count(2)

        def run() -> None:
            if node not in self.nodes:
                return
            node.fire(timer)
            # the next instant from the tick count, not by adding periods, so no drift
            timer.next_due = start + next(k) * timer.period
            self._schedule(timer.next_due, run)

        return run
