"""Mode_final from the automatic checks and the operator, with hysteresis (S9.4; DESIGN §6).

The target is ``max(automatic, operator)`` (eq. for Mode_final of S9.4 with the operator's
standing request as one more input; a cleared request counts as Normal). The output mode
follows it with these rules:

- **Escalation is immediate.** A target above the mode becomes the mode at once, whoever
  asks — so the operator can always make the mode more conservative.
- **Relaxation is slow and one level at a time.** The target must stay below the mode
  for ``relax_hold_s`` before the mode drops by one level; the hold then starts again, so
  Emergency stop → Normal takes at least 2 · ``relax_hold_s`` and passes through
  Degradation. A signal toggling around a threshold therefore escalates once and stays.
  Relaxing needs both the automatic checks and the operator's request below the mode: a
  request for Normal cannot override the checks, and cleared checks cannot override a
  standing request.
- **An Emergency stop at speed does not end mid-braking.** With ``estop_latch`` it relaxes
  only when, in addition, the car is at standstill (every fresh speed source below
  ``v_standstill``; no fresh source means not known to be stopped). Re-accelerating out
  of a half-finished stop after a transient fault would be worse than finishing it.
- **Start-up.** Before the checks have passed once the mode is Emergency stop ("waiting
  for sensors"). When the automatic result has been below Emergency stop for
  ``arm_hold_s`` the arbiter *arms* and takes the target directly (no one-level rule, no
  standstill latch: nothing has failed, and the simulator starts its episodes rolling).
  From then on every rule above applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from schemas import Mode

from .logic import merge

__all__ = ["Arbitration", "ModeArbiter", "Source"]

Source = Literal["automatic", "operator", "both", "none"]

_EPS = 1e-9  # [s] slack on hold times, so 50 Hz timer stamps like 1.2 − 1.0 still count


@dataclass(frozen=True)
class Arbitration:
    """The arbiter's answer at one instant."""

    mode: Mode  # Mode_final after hysteresis
    since: float  # [s] when this mode began
    source: Source  # who holds the mode there (see ModeArbiter.update)
    target: Mode  # max(automatic, operator) before hysteresis
    armed: bool  # the start-up Emergency stop is over
    hold: str | None = None  # why the mode is above the target, if it is


def _source(automatic: Mode, operator: Mode | None, level: Mode) -> Source:
    auto = automatic >= level
    op = operator is not None and operator >= level
    if auto and op:
        return "both"
    if auto:
        return "automatic"
    return "operator" if op else "none"


class ModeArbiter:
    """Stateful hysteresis over the target mode; feed it non-decreasing times."""

    def __init__(
        self,
        *,
        relax_hold_s: float,
        arm_hold_s: float,
        estop_latch: bool = True,
        v_standstill: float = 0.5,
    ) -> None:
        self.relax_hold_s = relax_hold_s  # [s]
        self.arm_hold_s = arm_hold_s  # [s]
        self.estop_latch = estop_latch
        self.v_standstill = v_standstill  # [m/s]
        self.mode = Mode.emergency_stop
        self.since = math.nan  # [s] set by the first update
        self.armed = False
        self._cause: Source = "automatic"  # who raised or last held the mode
        self._below_since: float | None = None  # [s] target below the mode since
        self._clear_since: float | None = None  # [s] start-up: automatic clear since

    def _set(self, t: float, mode: Mode) -> None:
        if mode != self.mode:
            self.since = t
        self.mode = mode

    def update(
        self, t: float, automatic: Mode, operator: Mode | None, speed: float | None
    ) -> Arbitration:
        """The mode at time t [s] given the automatic result, the operator's standing
        request (None: none) and the car's speed [m/s] (None: unknown).

        ``source`` says who demands the current mode: "automatic", "operator", "both"; while
        hysteresis holds the mode above both, the one who demanded it last; "none" in
        Normal.
        """
        target = merge(automatic, operator if operator is not None else Mode.normal)
        if math.isnan(self.since):
            self.since = t
        hold = None
        if not self.armed:
            self._arm(t, automatic, target)
        elif target > self.mode:
            self._set(t, target)
            self._below_since = None
        elif target < self.mode:
            hold = self._relax(t, target, speed)
        else:
            self._below_since = None
        source = _source(automatic, operator, self.mode) if self.mode > Mode.normal else "none"
        if source != "none":
            self._cause = source
        elif self.mode > Mode.normal:
            source = self._cause
        return Arbitration(self.mode, self.since, source, target, self.armed, hold)

    def _arm(self, t: float, automatic: Mode, target: Mode) -> None:
        if automatic >= Mode.emergency_stop:
            self._clear_since = None
            return
        if self._clear_since is None:
            self._clear_since = t
        if t - self._clear_since >= self.arm_hold_s - _EPS:
            self.armed = True
            self._set(t, target)

    def _relax(self, t: float, target: Mode, speed: float | None) -> str | None:
        if self._below_since is None:
            self._below_since = t
        left = self.relax_hold_s - (t - self._below_since)
        stopped = speed is not None and speed <= self.v_standstill
        if self.mode == Mode.emergency_stop and self.estop_latch and not stopped:
            v = "unknown" if speed is None else f"{speed:.1f} m/s"
            return f"hold: emergency_stop until standstill (speed {v})"
        if left > _EPS:
            return f"hold: {self.mode.name} for {left:.1f} s more"
        self._set(t, Mode(self.mode - 1))
        if target >= self.mode:
            self._below_since = None
            return None
        self._below_since = t
        return f"hold: {self.mode.name} for {self.relax_hold_s:.1f} s more"
