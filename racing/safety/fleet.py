"""Missing services (an addition to S9 for the fleet; DESIGN §5–6).

The paper's monitor watches sensors and the estimator; in the fleet a service can also
stop. These rules are the project's, not the paper's:

- a *critical* service (default: localizer, controller) that is missing or unhealthy →
  Emergency stop: without a state estimate nothing downstream is valid, and without a
  controller nobody executes a plan (the simulator's command timeout brakes the car
  anyway, but the mode says why);
- a *degrading* service (default: planner) that is missing or unhealthy → Degradation:
  the controller can still follow the last trajectory or the racing line, conservatively.

A service is *missing* when it was never seen, when its liveliness token went (``t_lost``
after the last sighting) or when its last health message is older than the timeout.
*Unhealthy* is the host's judgement from the Health message (``status == "error"``, not
``ready``). Services are named, not instances: during a hot swap the host reports the
active instance (DESIGN §5).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from schemas import Mode

from .logic import CheckResult

__all__ = ["ServiceSeen", "fleet_check"]


@dataclass(frozen=True)
class ServiceSeen:
    """What the monitor last heard of one service."""

    t_seen: float | None = None  # [s] last health message or liveliness sighting
    healthy: bool = False  # the host's verdict on that health message
    t_lost: float | None = None  # [s] its liveliness token went away


def _problem(seen: ServiceSeen | None, t: float, timeout_s: float) -> str | None:
    if seen is None or seen.t_seen is None:
        return "missing (never seen)"
    if seen.t_lost is not None and seen.t_lost >= seen.t_seen:
        return "missing (liveliness lost)"
    if t - seen.t_seen > timeout_s:
        return f"missing (silent {t - seen.t_seen:.1f} s)"
    if not seen.healthy:
        return "unhealthy"
    return None


def fleet_check(
    services: Mapping[str, ServiceSeen],
    t: float,
    *,
    timeout_s: float,
    critical: Iterable[str],
    degrading: Iterable[str],
) -> CheckResult:
    """Mode from missing or unhealthy services at time t [s] (see the module docstring).

    Reasons read ``"fleet: localizer missing (never seen)"``, ``"fleet: planner unhealthy"``.
    """
    mode = Mode.normal
    reasons = []
    for names, level in ((critical, Mode.emergency_stop), (degrading, Mode.degradation)):
        for name in names:
            problem = _problem(services.get(name), t, timeout_s)
            if problem is not None:
                mode = max(mode, level)
                reasons.append(f"fleet: {name} {problem}")
    return CheckResult(Mode(mode), tuple(reasons))
