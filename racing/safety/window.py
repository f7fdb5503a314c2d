"""The window-based Boolean comparison e >^{W,ρ} δ of S9.2.

"For a signal e and threshold δ, the statement e >^{W,ρ} δ is true when the proportion of
samples in sliding window W satisfying e > δ exceeds the ratio ρ." Here W is a length of
time: the window at time t holds the samples stamped in (t − W, t], however irregularly
they arrived, and every sample weighs the same. A window holding fewer than
``min_samples`` samples is never true, so the first sample after a gap cannot fire on its
own. A NaN sample counts as exceeding: a broken value is no evidence of consistency.

Each push and each query costs O(1) amortised: samples enter at the back of a deque and
leave at the front, and a running count of exceeding samples is kept.
"""

from __future__ import annotations

import math
from collections import deque

__all__ = ["WindowedExceedance"]


class WindowedExceedance:
    """e >^{W,ρ} δ over the last ``W_s`` seconds (S9.2).

    Times must not decrease; a sample older than the newest one is stamped with the newest
    time (so the window stays ordered).
    """

    def __init__(self, delta: float, *, W_s: float, rho: float, min_samples: int = 1) -> None:
        if not W_s > 0:
            raise ValueError(f"window W_s must be > 0, got {W_s}")
        if not 0 <= rho < 1:
            raise ValueError(f"ratio rho must be in [0, 1), got {rho}")
        if min_samples < 1:
            raise ValueError(f"min_samples must be >= 1, got {min_samples}")
        self.delta = delta  # δ, in the unit of e
        self.W_s = W_s  # [s] W
        self.rho = rho  # [-] ρ
        self.min_samples = min_samples
        self.last_e = math.nan  # the newest sample of e
        self._samples: deque[tuple[float, bool]] = deque()  # (t [s], e > δ)
        self._n_over = 0
        self._t_last = -math.inf

    def push(self, t: float, e: float) -> None:
        """Add the sample e at time t [s]."""
        t = max(t, self._t_last)
        self._t_last = t
        over = e > self.delta or math.isnan(e)
        self._samples.append((t, over))
        self._n_over += over
        self.last_e = e
        self._evict(t)

    def _evict(self, t: float) -> None:
        t_min = t - self.W_s
        samples = self._samples
        while samples and samples[0][0] <= t_min:
            _, over = samples.popleft()
            self._n_over -= over

    def count(self, t: float) -> int:
        """Number of samples in (t − W, t]."""
        self._evict(t)
        return len(self._samples)

    def ratio(self, t: float) -> float:
        """Share [-] of the samples in (t − W, t] with e > δ (0 for an empty window)."""
        n = self.count(t)
        return self._n_over / n if n else 0.0

    def holds(self, t: float) -> bool:
        """e >^{W,ρ} δ at time t [s]."""
        n = self.count(t)
        return n >= self.min_samples and self._n_over > self.rho * n

    def clear(self) -> None:
        self._samples.clear()
        self._n_over = 0
        self.last_e = math.nan
