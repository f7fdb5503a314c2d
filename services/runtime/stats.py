"""Health bookkeeping shared by both buses: counters, handler times, drop logging."""

from __future__ import annotations

import logging
import time
from collections import deque

import numpy as np

from schemas import TopicStats

__all__ = ["LOOP_SAMPLES", "HandlerTimes", "LoopTimes", "RateLimitedLog", "TopicCounters"]

LOOP_SAMPLES = 4000  # [-] most durations of one loop carried by one health report


class HandlerTimes:
    """Wall durations of the last ``window`` handler runs, for p50/p99."""

    def __init__(self, window: int = 2000) -> None:
        self._d: deque[float] = deque(maxlen=window)

    def add(self, seconds: float) -> None:
        self._d.append(seconds)

    def percentiles_ms(self) -> tuple[float, float]:
        if not self._d:
            return 0.0, 0.0
        p50, p99 = np.percentile(np.fromiter(self._d, float), [50.0, 99.0])
        return float(p50) * 1e3, float(p99) * 1e3


class LoopTimes:
    """Durations [ms] of one named loop since the last :meth:`drain` (health reports)."""

    def __init__(self, limit: int = LOOP_SAMPLES) -> None:
        self._d: deque[float] = deque(maxlen=limit)

    def add_ms(self, ms: float) -> None:
        self._d.append(ms)

    def drain(self) -> np.ndarray:
        """(n,) float32 [ms], oldest first; empties the buffer."""
        out = np.fromiter(self._d, np.float32, len(self._d))
        self._d.clear()
        return out


class TopicCounters:
    """Received, dropped and published counts per topic."""

    def __init__(self) -> None:
        self._stats: dict[str, TopicStats] = {}

    def get(self, topic: str) -> TopicStats:
        st = self._stats.get(topic)
        if st is None:
            st = self._stats[topic] = TopicStats()
        return st

    def snapshot(self) -> dict[str, TopicStats]:
        return {k: v.model_copy() for k, v in self._stats.items()}


class RateLimitedLog:
    """Log a recurring problem at most once per ``period_s`` per key, with a count."""

    def __init__(self, logger: logging.Logger, period_s: float = 5.0) -> None:
        self._log = logger
        self._period = period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, key: str, msg: str) -> None:
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self._period:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return
        n = self._suppressed.pop(key, 0)
        self._last[key] = now
        suffix = f" (+{n} more since last report)" if n else ""
        self._log.warning("%s%s", msg, suffix)
