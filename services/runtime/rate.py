"""The simulated clock's rate under ``sim_bridge --rate auto`` (DESIGN §5, "Time").

On a machine too small for the fleet, the simulator slows its clock instead of letting the
car race blind. The signals are lags in simulated time, one per loop:

* ``control``: a ``control/command`` computed from the ego state stamped t
  (``ControlCommand.state_stamp``) that reaches the simulator at simulated time t_arr lags by
  t_arr − t. That spans sensors → localizer → controller → actuators, so a starved localizer
  counts as much as a starved controller. The simulator's own lag (physics behind its clock)
  counts the same way.
* ``plan``: a ``plan/trajectory`` planned from the ego state stamped t lags by t_arr − t: the
  planning cycle with its world-model query. The control path runs at a real-time priority
  where the launcher may set one (docs/realtime.md), so a starved planner would not show in
  the control loop's lag.

A fleet that keeps up answers within a cycle or so; a starved one lets the lag grow. The law
is multiplicative decrease, slow increase: every ``period_s`` of wall time, if the
``quantile`` of the control loop's lags (the median of the plan loop's) exceeds its high mark
(two periods of that loop) the rate is multiplied by ``down``; if every loop that reported
stays below its low mark (one period) for ``calm_s`` the rate is multiplied by ``up``, never
above ``max_rate``. No lag sample (no controller yet, a pause) leaves the rate alone.

A stall that passes (a burst of CPU steal on the host, a new episode's warm-up) cuts the rate
several times in a row, and climbing back at ``up`` every ``calm_s`` would take minutes. So
the governor remembers the rate it ran at when the stall began (its "good" rate) and climbs
back to it fast, by ``recover_up`` every ``recover_calm_s`` of calm; only above it is the
climb slow. A stall that begins again within ``repeat_s`` of the previous one says the good
rate did not hold: it becomes one ``down`` step lower, so a fleet that cannot keep a rate
settles below it instead of swinging about it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

__all__ = ["Loop", "RateGovernor", "RateGovernorSettings"]

Loop = Literal["control", "plan"]


@dataclass(frozen=True)
class RateGovernorSettings:
    min_rate: float = 0.1  # [-] the slowest the clock goes
    max_rate: float = 1.0  # [-] the fastest (real time)
    period_s: float = 0.5  # [s] wall time between decisions
    quantile: float = 0.9  # [-] of the lags seen in one period
    lag_high_s: float = 0.04  # [s] simulated: above this the clock slows (2 control periods)
    lag_low_s: float = 0.02  # [s] simulated: below this for calm_s, it speeds up
    plan_lag_high_s: float = 0.2  # [s] simulated: the plan loop's high mark (2 plan periods)
    plan_lag_low_s: float = 0.1  # [s] simulated: its low mark
    # [-] of the plan loop's lags: its 5 or so samples a period make a high quantile their
    # worst one, and a single slow cycle (a garbage collection, a timed-out query) would slow
    # the clock for the minute it takes to climb back; the median says it is behind for good
    plan_quantile: float = 0.5
    # [s] wall: the plan loop counts this long after its first sample, not before: a fresh
    # fleet's first plans wait on the world model's warm-up (imports, compiles)
    plan_warmup_s: float = 10.0
    calm_s: float = 4.0  # [s] wall time with low lags before each speed-up
    down: float = 0.75  # [-] factor per slow-down
    up: float = 1.05  # [-] factor per speed-up
    recover_up: float = 1.25  # [-] factor per speed-up back towards the rate before a stall
    recover_calm_s: float = 1.0  # [s] wall time with low lags before each such speed-up
    repeat_s: float = 30.0  # [s] wall: a stall this soon after the last lowers the good rate

    def __post_init__(self) -> None:
        if not 0 < self.min_rate <= self.max_rate:
            raise ValueError("need 0 < min_rate <= max_rate")
        if not (
            0 < self.lag_low_s < self.lag_high_s and 0 < self.plan_lag_low_s < self.plan_lag_high_s
        ):
            raise ValueError(
                "need 0 < lag_low_s < lag_high_s and 0 < plan_lag_low_s < plan_lag_high_s"
            )
        if not (0 < self.down < 1 < self.up and self.recover_up > 1):
            raise ValueError("need 0 < down < 1 < up and recover_up > 1")
        if not (self.recover_calm_s >= 0 and self.repeat_s >= 0):
            raise ValueError("need recover_calm_s >= 0 and repeat_s >= 0")
        if not (self.period_s > 0 and self.calm_s >= 0 and 0 < self.quantile <= 1):
            raise ValueError("need period_s > 0, calm_s >= 0, 0 < quantile <= 1")
        if not 0 < self.plan_quantile <= 1:
            raise ValueError("need 0 < plan_quantile <= 1")


@dataclass
class RateGovernor:
    """Decides the clock rate from lag samples; pure logic, wall times passed in."""

    settings: RateGovernorSettings = field(default_factory=RateGovernorSettings)
    rate: float = 1.0  # [-] the current decision
    _lags: dict[str, list[float]] = field(default_factory=lambda: {"control": [], "plan": []})
    _next: float = -math.inf  # [s] wall time of the next decision
    _calm_since: float | None = None
    _plan_since: float | None = None  # [s] wall time of the first plan sample
    _good: float = 1.0  # [-] the rate a stall began at: the fast climb goes back to it
    _stall_at: float = -math.inf  # [s] wall time the last stall began
    _stalled: bool = False  # the last decision was a slow-down

    def __post_init__(self) -> None:
        st = self.settings
        self.rate = min(max(self.rate, st.min_rate), st.max_rate)
        self._good = self.rate

    def lag(self, lag_s: float, loop: Loop = "control") -> None:
        """One lag sample [s, simulated] of ``loop``."""
        if math.isfinite(lag_s):
            self._lags[loop].append(lag_s)

    def _judge(self, loop: str, lags: list[float]) -> tuple[float, float, float]:
        """(the loop's lag quantile, its low mark, its high mark) [s, simulated]."""
        st = self.settings
        if loop == "plan":
            return float(np.quantile(lags, st.plan_quantile)), st.plan_lag_low_s, st.plan_lag_high_s
        return float(np.quantile(lags, st.quantile)), st.lag_low_s, st.lag_high_s

    def update(self, wall: float) -> float | None:
        """The new rate if it changes at wall time ``wall`` [s], else None."""
        st = self.settings
        if wall < self._next:
            return None
        if self._next == -math.inf:  # the first call starts the first period
            self._next = wall + st.period_s
            return None
        self._next = wall + st.period_s
        if self._lags["plan"]:
            if self._plan_since is None:
                self._plan_since = wall
            if wall - self._plan_since < st.plan_warmup_s:
                self._lags["plan"].clear()
        # each loop that reported: its lag quantile against its marks (low, high)
        seen = [self._judge(loop, lags) for loop, lags in self._lags.items() if lags]
        if not seen:
            return None
        for lags in self._lags.values():
            lags.clear()
        new = self.rate
        if any(q > high for q, _, high in seen):
            if not self._stalled:  # a stall begins
                soon = wall - self._stall_at < st.repeat_s
                self._good = max(st.min_rate, self.rate * st.down) if soon else self.rate
                self._stall_at = wall
            self._stalled = True
            new = max(st.min_rate, self.rate * st.down)
            self._calm_since = None
        elif all(q < low for q, low, _ in seen):
            self._stalled = False
            recovering = self.rate < self._good
            wait = st.recover_calm_s if recovering else st.calm_s
            if self._calm_since is None:
                self._calm_since = wall
            elif wall - self._calm_since >= wait:
                if recovering:
                    new = min(self._good, self.rate * st.recover_up)
                else:
                    new = min(st.max_rate, self.rate * st.up)
                self._calm_since = wall
        else:
            self._stalled = False
            self._calm_since = None
        if new == self.rate:
            return None
        self.rate = new
        return new
