"""The simulated clock's rate under ``sim_bridge --rate auto`` (DESIGN §5, "Time").

On a machine too small for the fleet, the simulator slows its clock instead of letting the
car race blind. The signal is the lag of the whole control loop in simulated time: a
``control/command`` computed from the ego state stamped t (``ControlCommand.state_stamp``)
that reaches the simulator at simulated time t_arr lags by t_arr − t. That spans sensors →
localizer → controller → actuators, so a starved localizer counts as much as a starved
controller. A fleet that keeps up answers within a cycle or so; a starved one lets the lag
grow. The simulator's own lag (physics behind its clock) counts the same way.

The law is multiplicative decrease, slow increase: every ``period_s`` of wall time, if the
``quantile`` of the lags seen exceeds ``lag_high_s`` the rate is multiplied by ``down``; if it
stays below ``lag_low_s`` for ``calm_s`` the rate is multiplied by ``up``, never above
``max_rate``. No lag sample (no controller yet, a pause) leaves the rate alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["RateGovernor", "RateGovernorSettings"]


@dataclass(frozen=True)
class RateGovernorSettings:
    min_rate: float = 0.1  # [-] the slowest the clock goes
    max_rate: float = 1.0  # [-] the fastest (real time)
    period_s: float = 0.5  # [s] wall time between decisions
    quantile: float = 0.9  # [-] of the lags seen in one period
    lag_high_s: float = 0.04  # [s] simulated: above this the clock slows (2 control periods)
    lag_low_s: float = 0.02  # [s] simulated: below this for calm_s, it speeds up
    calm_s: float = 4.0  # [s] wall time with low lags before each speed-up
    down: float = 0.75  # [-] factor per slow-down
    up: float = 1.05  # [-] factor per speed-up

    def __post_init__(self) -> None:
        if not 0 < self.min_rate <= self.max_rate:
            raise ValueError("need 0 < min_rate <= max_rate")
        if not 0 < self.lag_low_s < self.lag_high_s:
            raise ValueError("need 0 < lag_low_s < lag_high_s")
        if not (0 < self.down < 1 < self.up):
            raise ValueError("need 0 < down < 1 < up")
        if not (self.period_s > 0 and self.calm_s >= 0 and 0 < self.quantile <= 1):
            raise ValueError("need period_s > 0, calm_s >= 0, 0 < quantile <= 1")


@dataclass
class RateGovernor:
    """Decides the clock rate from lag samples; pure logic, wall times passed in."""

    settings: RateGovernorSettings = field(default_factory=RateGovernorSettings)
    rate: float = 1.0  # [-] the current decision
    _lags: list[float] = field(default_factory=list)
    _next: float = -math.inf  # [s] wall time of the next decision
    _calm_since: float | None = None

    def __post_init__(self) -> None:
        st = self.settings
        self.rate = min(max(self.rate, st.min_rate), st.max_rate)

    def lag(self, lag_s: float) -> None:
        """One lag sample [s, simulated]."""
        if math.isfinite(lag_s):
            self._lags.append(lag_s)

    def update(self, wall: float) -> float | None:
        """The new rate if it changes at wall time ``wall`` [s], else None."""
        st = self.settings
        if wall < self._next:
            return None
        if self._next == -math.inf:  # the first call starts the first period
            self._next = wall + st.period_s
            return None
        self._next = wall + st.period_s
        if not self._lags:
            return None
        q = float(np.quantile(self._lags, st.quantile))
        self._lags.clear()
        new = self.rate
        if q > st.lag_high_s:
            new = max(st.min_rate, self.rate * st.down)
            self._calm_since = None
        elif q < st.lag_low_s:
            if self._calm_since is None:
                self._calm_since = wall
            elif wall - self._calm_since >= st.calm_s:
                new = min(st.max_rate, self.rate * st.up)
                self._calm_since = wall
        else:
            self._calm_since = None
        if new == self.rate:
            return None
        self.rate = new
        return new
