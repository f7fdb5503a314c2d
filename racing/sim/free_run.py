"""The free-run counterfactual of a scenario: what the ego could have made of it alone.

The interaction metrics of ``bench scenarios`` (S8.3; docs/planner.md) compare each trial
with one question: had the ego ignored everyone and driven a free lap from its start state,
where would it be, and where would the opponents be? :func:`free_run` answers it without
physics. The ego follows the racing line's speed profile v_ref(s; E0): from its start speed
v0 it accelerates at E0's a_x,acc(v) (brakes at a_x,dec(v)) until it meets the profile, then
drives the profile. The opponents are the scenario's own (:func:`scenario_opponents`),
reacting to this ghost ego as they react to the real one. An upper bound in practice: the
profile is the minimum-time one and the ghost starts on it at once.

* **reachable overtakes**: the opponents ahead at the start that would be behind the ghost
  at the horizon (by more than a car length and a metre, the referee's overtake test);
* **free average speed** over a stretch d: d divided by the ghost's time to cover it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from racing.track import Track
from racing.vehicle.envelope import Envelope

from .opponents import OpponentSettings
from .scenario import Scenario
from .simulator import scenario_opponents

__all__ = ["FreeRun", "free_run"]

FloatArray = npt.NDArray[np.float64]
Profile = Callable[[npt.ArrayLike], FloatArray]


@dataclass(frozen=True)
class FreeRun:
    """The ghost ego and the opponents over the scenario's horizon, every ``dt``."""

    t: FloatArray  # (n,) [s] from the start
    s: FloatArray  # (n,) [m] the ghost's progress along the centerline, from its start
    v: FloatArray  # (n,) [m/s] its speed
    opponents_ds: FloatArray  # (n, J) [m] each opponent's progress minus the ghost's
    clear_m: float  # [m] an opponent this far behind has been passed

    @property
    def reachable(self) -> int:
        """Opponents ahead at the start and passed by the ghost at the horizon."""
        if self.opponents_ds.shape[1] == 0:
            return 0
        start, end = self.opponents_ds[0], self.opponents_ds[-1]
        return int(np.sum((start > 0.0) & (end < -self.clear_m)))

    def v_avg(self, distance_m: float) -> float:
        """[m/s] the ghost's average speed over its first ``distance_m`` of track (the
        whole run's average where the run is shorter)."""
        d = min(max(float(distance_m), 0.0), float(self.s[-1]))
        if d <= 0.0:
            return float(self.v[0])
        t = float(np.interp(d, self.s, self.t))
        return d / t if t > 0.0 else float(self.v[0])


def free_run(
    track: Track,
    scenario: Scenario,
    v_ref: Profile,
    l_ref: Profile,
    envelope: Envelope,
    *,
    opponents: OpponentSettings | None = None,
    horizon_s: float | None = None,
    dt: float = 0.01,
    clear_m: float = 6.0,
) -> FreeRun:
    """The free run of ``scenario`` (module docstring).

    Args:
        v_ref, l_ref: the racing line's speed [m/s] and offset [m] at centerline s [m].
        envelope: E0, whose a_x limits the ghost accelerates and brakes with.
        opponents: the simulator's opponent settings.
        horizon_s: [s] how long (default: the scenario's horizon).
        dt: [s] step; the simulator's referee runs at 100 Hz.
        clear_m: [m] the overtake margin (the referee's ego length + 1 m).
    """
    T = scenario.horizon_s if horizon_s is None else horizon_s
    if not (math.isfinite(T) and T > 0.0):
        raise ValueError(f"the free run needs a finite horizon, got {T}")
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt}")
    n = round(T / dt) + 1
    ops = scenario_opponents(track, scenario, opponents)
    J = ops.n if ops is not None else 0
    t = np.arange(n, dtype=np.float64) * dt
    s = np.zeros(n)
    v = np.zeros(n)
    ds = np.zeros((n, J))
    s_k, v_k = float(scenario.s0), max(float(scenario.v0), 0.0)
    for k in range(n):
        s[k], v[k] = s_k - scenario.s0, v_k
        if ops is not None:
            ds[k] = ops.s - s_k
            ops.step(dt, s_k, float(l_ref(s_k % track.L)), v_k)
        target = float(v_ref(s_k % track.L))
        a_acc, a_dec, _, _ = envelope.limits_at(max(v_k, 1.0))
        up = v_k < target
        v_next = min(target, v_k + a_acc * dt) if up else max(target, v_k - a_dec * dt)
        s_k += 0.5 * (v_k + v_next) * dt
        v_k = v_next
    return FreeRun(t=t, s=s, v=v, opponents_ds=ds, clear_m=clear_m)
