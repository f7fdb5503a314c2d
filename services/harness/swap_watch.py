"""What the consumers of a hot-swapped service see (DESIGN §5): an observer on the router
that records ``control/command``, ``plan/trajectory`` and every switch of their active
instance in arrival order, and the replay of that record as a consumer takes it
(:meth:`services.runtime.Node.from_active`): accepted, missed and interleaved cycles, gaps.

``limitrace bench hot-swap`` reports it; the swap tests assert on it.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from schemas import ActiveInstance, ControlCommand, DecodeError, Trajectory, decode, key
from services.fleet.swap import variant_of
from services.runtime import ZenohSettings, zenoh_config
from services.runtime.node import NOMINATION_SOURCE

__all__ = [
    "AFTER_SWITCH_S",
    "RESET_S",
    "TOPICS",
    "Observer",
    "Record",
    "Sample",
    "StreamStats",
    "analyse",
]

#: topic → (the service that publishes it, its period [s, simulated])
TOPICS = {"control/command": ("controller", 0.02), "plan/trajectory": ("planner", 0.1)}
AFTER_SWITCH_S = 3.0  # [s] wall time after a switch that counts as "during the swap"
RESET_S = 5.0  # [s] simulated: a stamp this much older than the last is a clock reset
SERVICES = {s for s, _ in TOPICS.values()}


@dataclass(frozen=True)
class Sample:
    wall: float  # [s] arrival, monotonic
    stamp: float  # [s] header stamp (simulated time)
    service: str
    instance: str


@dataclass
class Record:
    """Everything the observer saw, in arrival order."""

    events: list[tuple[str, Any]] = field(default_factory=list)  # (topic, Sample | Active)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, topic_name: str, item: Any) -> None:
        with self.lock:
            self.events.append((topic_name, item))


@dataclass
class StreamStats:
    accepted: int = 0
    missed: int = 0  # gaps > 1.5 periods
    max_gap_s: float = 0.0
    missed_swap: int = 0  # in the AFTER_SWITCH_S after a switch
    #: of those, by the switch they followed: "service→variant" (e.g. "controller→cilqr")
    missed_after: Counter[str] = field(default_factory=Counter)
    #: every miss: (the observer's monotonic wall time of the message after the gap, the
    #: gap [s, simulated], the last switch before it or "before the swaps")
    misses: list[tuple[float, float, str]] = field(default_factory=list)
    max_gap_swap_s: float = 0.0
    interleaved: int = 0  # taken from a replaced instance after its replacement
    stale: int = 0  # from the active instance but older than one already taken: ignored
    skipped_old: int = 0  # from a replaced instance after the switch, skipped
    baseline_missed: int = 0  # before the first switch
    baseline_max_gap_s: float = 0.0


def analyse(events: list[tuple[str, Any]], t0: float = -math.inf) -> dict[str, StreamStats]:
    """Replay ``events`` as a consumer would (:meth:`services.runtime.Node.from_active`);
    gaps count from wall time ``t0`` on (the start-up before it is not the baseline)."""
    active: dict[str, ActiveInstance] = {}
    retired: dict[str, set[str]] = {s: set() for s, _ in TOPICS.values()}
    switches: list[tuple[float, str]] = []  # (the observer's wall time, "service→variant")
    last: dict[str, Sample] = {}
    out = {t: StreamStats() for t in TOPICS}
    for name, item in events:
        if isinstance(item, ActiveInstance):
            if item.header.source == NOMINATION_SOURCE:
                continue  # consumers switch on the nominee's own announcement
            prev = active.get(item.service)
            if prev is not None and item.epoch < prev.epoch:
                continue
            if prev is not None and prev.instance != item.instance:
                retired.setdefault(item.service, set()).add(prev.instance)
                switches.append((item.header.stamp, f"{item.service}→{variant_of(item.version)}"))
            active[item.service] = item
            continue
        service, period = TOPICS[name]
        a = active.get(service)
        st = out[name]
        if a is not None and a.instance != item.instance:
            if item.instance in retired.get(service, ()):
                st.skipped_old += 1  # would interleave without the active-instance rule
            continue  # a standby's or a replaced instance's message: the consumer skips it
        prev_s = last.get(name)
        if prev_s is not None and prev_s.stamp - RESET_S < item.stamp < prev_s.stamp:
            st.stale += 1  # older than one taken: the simulator ignores it (a late backlog)
            continue
        st.accepted += 1
        if item.instance in retired.get(service, ()):
            st.interleaved += 1
        last[name] = item
        if prev_s is None or item.wall < t0:
            continue
        gap = item.stamp - prev_s.stamp
        if gap <= 0:  # a new episode restarted the clock
            continue
        missed = gap > 1.5 * period
        st.missed += missed
        if missed:
            st.misses.append((item.wall, gap, switches[-1][1] if switches else "before the swaps"))
        st.max_gap_s = max(st.max_gap_s, gap)
        if not switches:
            st.baseline_missed += missed
            st.baseline_max_gap_s = max(st.baseline_max_gap_s, gap)
        elif item.wall - switches[-1][0] <= AFTER_SWITCH_S:
            st.missed_swap += missed
            st.missed_after[switches[-1][1]] += missed
            st.max_gap_swap_s = max(st.max_gap_swap_s, gap)
    return out


class Observer:
    """An observer on the router: what the consumers of the swapped services see (arrival
    order, sender instance) and every switch of their active instance."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        from services.fleet.security import ADMIN, admitted

        # the admin identity: a test or a bench asks the launcher for swaps on this session
        settings = admitted(ZenohSettings(connect=(endpoint,)), ADMIN)
        self.session = zenoh.open(zenoh_config(settings))
        self.record = Record()
        subs = [
            self.session.declare_subscriber(key(name), self._sample(name, cls))
            for name, cls in (("control/command", ControlCommand), ("plan/trajectory", Trajectory))
        ]
        subs.append(self.session.declare_subscriber(key("fleet/active/*"), self._active))
        self.subs = subs

    def _sample(self, name: str, cls: type) -> Any:
        def cb(sample: Any) -> None:
            try:
                m = decode(bytes(sample.payload.to_bytes()), cls)
            except DecodeError:
                return
            h = m.header
            svc = h.source.partition("@")[0]
            self.record.add(name, Sample(time.monotonic(), h.stamp, svc, h.instance))

        return cb

    def _active(self, sample: Any) -> None:
        try:
            a = decode(bytes(sample.payload.to_bytes()), ActiveInstance)
        except DecodeError:
            return
        if a.service in SERVICES:
            a.header.stamp = time.monotonic()  # when the observer took the switch
            self.record.add("fleet/active", a)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()
