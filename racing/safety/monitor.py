"""The safety monitor (S9): events in, one :class:`SafetyDecision` out per evaluation.

The host (the ``safety_monitor`` service, a test, a benchmark) feeds events with explicit
simulated times and calls :meth:`SafetyMonitor.evaluate` on its timer; nothing here reads
a clock. Four automatic checks are merged by priority (S9.4, :func:`.logic.merge`), then
combined with the operator's request under hysteresis (:mod:`.arbiter`):

- **dropout** (S9.1, eq. supp_safety_dropout_logic). The flags come from the sensor
  messages themselves, so they hold when the localizer is dead: s = 1 while the newest
  *valid* measurement is younger than the sensor's timeout (age = now − t_meas, so a late
  message counts as silent). s_IMU ← ``imu``, s_GNSS ← ``gnss`` (the position; the heading
  stream is not required), s_LiDAR ← ``lidar_pose``, s_whl ← ``wheels``, s_Kis ←
  ``optical_speed``. Valid: finite values, a GNSS fix other than ``none``, a LiDAR match
  fitness ≥ ``lidar_min_fitness``, four wheel speeds. With ``use_localizer_availability``
  the localizer's own flags (state/residuals) are ANDed in while that stream is fresh.
- **velocity** (S9.2, eq. supp_speed_consistency_emergency). e_kw is sampled at each
  optical-speed message, paired with the newest wheel speeds; e_ke at each residuals
  message (v^est = ``Residuals.v_est``), paired with the newest optical speed. A pair whose
  measurement times differ by more than ``pair_max_dt_s`` is not sampled (at 3 g a 20 ms
  gap is already 0.6 m/s of mismatch).
- **residual** (S9.3, eqs. supp_residual_indicators, supp_residual_based_mode) over the
  channels of state/residuals that have thresholds; each channel sample is counted once
  (by its ``t_meas``), rejected (gated) ones included, since a gated innovation is exactly
  the evidence the check looks for. Not in the paper: no residuals for
  ``timeout_residuals_s`` → Emergency stop, since the consistency can no longer be checked.
- **fleet** (not in the paper, :mod:`.fleet`): critical services missing → Emergency
  stop, degrading ones → Degradation.

Windows are stamped with the host's event times (which never decrease), not with the
measurements' times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from schemas import (
    Gnss,
    GnssFix,
    Header,
    Imu,
    LidarPose,
    Message,
    Mode,
    OpticalSpeed,
    Residuals,
    SafetyMode,
    SafetyRequest,
    WheelSpeeds,
)
from schemas.sim import SENSOR_NAMES

from .arbiter import ModeArbiter, Source
from .fleet import ServiceSeen, fleet_check
from .logic import (
    ChannelTest,
    CheckResult,
    dropout_mode,
    e_ke,
    e_kw,
    merge,
    residual_indicators,
    residual_magnitude,
    residual_mode,
    v_whl,
    velocity_mode,
)
from .settings import SafetySettings
from .window import WindowedExceedance

__all__ = ["Availability", "SafetyDecision", "SafetyMonitor"]

# the flags of eq. supp_safety_dropout_logic: (flag, sensor topic, SensorAvailability field)
_FLAGS = (
    ("s_imu", "imu", "imu"),
    ("s_gnss", "gnss", "gnss"),
    ("s_lidar", "lidar_pose", "lidar"),
    ("s_whl", "wheels", "wheels"),
    ("s_kis", "optical_speed", "kis"),
)


@dataclass(frozen=True)
class Availability:
    """The availability flags s of S9.1 (True = valid and up to date)."""

    s_imu: bool = False
    s_gnss: bool = False
    s_lidar: bool = False
    s_whl: bool = False
    s_kis: bool = False

    @property
    def s_pos(self) -> bool:
        """s_pos = s_GNSS ∨ s_LiDAR."""
        return self.s_gnss or self.s_lidar


@dataclass(frozen=True)
class SafetyDecision:
    """What the monitor decided at time ``t``, and why."""

    t: float  # [s] evaluation time
    mode: Mode  # Mode_final after hysteresis
    reasons: tuple[str, ...]  # human-readable, e.g. "dropout: wheels (silent 0.15 s)"
    source: Source  # who demands the mode: automatic | operator | both | none
    since: float  # [s] when the current mode began
    automatic: Mode  # merge of the four checks alone
    operator: Mode | None  # the operator's standing request (None: none)
    armed: bool  # the start-up Emergency stop is over
    dropout: CheckResult  # S9.1
    velocity: CheckResult  # S9.2
    residual: CheckResult  # S9.3
    fleet: CheckResult  # missing services
    availability: Availability  # the flags behind ``dropout``

    def message_fields(self) -> dict[str, Any]:
        """The body fields of a :class:`schemas.SafetyMode` message."""
        return {
            "mode": self.mode,
            "reasons": list(self.reasons),
            "source": self.source,
            "since": self.since,
            "automatic": self.automatic,
            "operator": self.operator,
        }

    def to_message(self, header: Header | None = None) -> SafetyMode:
        """A :class:`schemas.SafetyMode` stamped with ``header`` (default: ``stamp = t``)."""
        return SafetyMode(header=header or Header(stamp=self.t), **self.message_fields())


def _finite(*values: Any) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(v, dtype=np.float64)))) for v in values)


def _fresh(t: float, t_last: float | None, timeout_s: float) -> bool:
    return t_last is not None and t - t_last <= timeout_s


def _describe(name: str, w: WindowedExceedance, t: float, unit: str) -> str:
    """ "e_kw 8.1 m/s > 7 (60% of 0.3 s)" """
    return f"{name} {w.last_e:.2f} {unit} > {w.delta:g} ({w.ratio(t):.0%} of {w.W_s:g} s)"


class SafetyMonitor:
    """The safety monitor of S9 over plain events (see the module docstring).

    Example::

        mon = SafetyMonitor(SafetySettings())
        mon.on_sensor("imu", t, imu_msg)            # every sensor message, on arrival
        mon.on_residuals(t, residuals)              # state/residuals
        mon.on_service("localizer", t, healthy=True)  # fleet/health/{service}
        mon.on_request(t, request, verified=check.ok)  # safety/request
        decision = mon.evaluate(t)                  # on the 50 Hz timer
        publish(decision.to_message())
    """

    def __init__(self, settings: SafetySettings | None = None) -> None:
        st = settings or SafetySettings()
        self.settings = st
        self._timeouts = {
            "imu": st.timeout_imu_s,
            "gnss": st.timeout_gnss_s,
            "lidar_pose": st.timeout_lidar_s,
            "wheels": st.timeout_wheels_s,
            "optical_speed": st.timeout_kis_s,
        }
        self._t_valid: dict[str, float] = {}  # [s] newest valid measurement per sensor
        # velocity consistency: newest (t_meas [s], value) of each speed source
        self._kis: tuple[float, float, float] | None = None  # (t, v_x^Kis, |v^Kis|)
        self._whl: tuple[float, float, float] | None = None  # (t, v^whl, mean |ω| R)
        self._est: tuple[float, float] | None = None  # (stamp, v^est)
        self._w_kw = self._window(st.delta_kw, st.W_vel_s, st.rho_vel)
        self._w_ke = self._window(st.delta_ke, st.W_vel_s, st.rho_vel)
        # residual consistency
        self._t_residuals: float | None = None  # [s] newest residuals message
        self._loc_availability: dict[str, bool] = {}
        self._res: dict[str, tuple[str, WindowedExceedance, WindowedExceedance]] = {}
        self._res_t_meas: dict[str, float] = {}
        self.unchecked_channels: set[str] = set()  # residual channels without thresholds
        # fleet and operator
        self._services: dict[str, ServiceSeen] = {}
        self._request: SafetyRequest | None = None
        self.requests_refused = 0  # unverified or out-of-order requests
        self._arbiter = ModeArbiter(
            relax_hold_s=st.relax_hold_s,
            arm_hold_s=st.arm_hold_s,
            estop_latch=st.estop_latch,
            v_standstill=st.v_standstill,
        )
        self._t = -math.inf

    def restarted(self) -> SafetyMonitor:
        """A monitor for a new simulated episode (the car teleported to a new grid).

        What the teleport changes starts again: the velocity and residual windows, the
        estimate's speed and the arbiter, which arms anew (S9.4 start-up). What it does not
        change is kept: when each sensor and service was last seen alive (a sensor does not
        go silent because the car moved), the newest residuals' stamp, and a standing
        operator request (an operator's Emergency stop outlives the episode)."""
        new = SafetyMonitor(self.settings)
        new._t_valid = dict(self._t_valid)
        new._services = dict(self._services)
        new._t_residuals = self._t_residuals
        new._request = self._request
        new.requests_refused = self.requests_refused
        return new

    def _window(self, delta: float, W_s: float, rho: float) -> WindowedExceedance:
        return WindowedExceedance(delta, W_s=W_s, rho=rho, min_samples=self.settings.min_samples)

    # ---- events ---------------------------------------------------------------------------

    def on_sensor(self, name: str, t: float, msg: Message | None = None) -> None:
        """A message of sensor ``name`` (one of :data:`schemas.SENSOR_NAMES`) arrived at t [s].

        ``msg`` None: it arrived but its content is unknown (counts as valid, stamped t).
        """
        if name not in SENSOR_NAMES:
            raise ValueError(f"unknown sensor {name!r}; known: {', '.join(SENSOR_NAMES)}")
        if msg is not None and not self._valid(msg):
            return
        t_meas = min(getattr(msg, "t_meas", t), t)
        self._t_valid[name] = max(t_meas, self._t_valid.get(name, -math.inf))
        st = self.settings
        if isinstance(msg, WheelSpeeds):
            w = np.asarray(msg.omega, dtype=np.float64)
            self._whl = (t_meas, v_whl(w, msg.radius), float(np.mean(np.abs(w))) * msg.radius)
        elif isinstance(msg, OpticalSpeed):
            self._kis = (t_meas, msg.vx, math.hypot(msg.vx, msg.vy))
            if self._whl is not None and abs(t_meas - self._whl[0]) <= st.pair_max_dt_s:
                self._w_kw.push(t, e_kw(msg.vx, self._whl[1]))

    def _valid(self, msg: Message) -> bool:
        if isinstance(msg, Imu):
            return _finite(msg.acc, msg.gyro)
        if isinstance(msg, Gnss):
            return msg.fix != GnssFix.none and _finite(msg.p)
        if isinstance(msg, LidarPose):
            return _finite(msg.p, msg.psi) and msg.fitness >= self.settings.lidar_min_fitness
        if isinstance(msg, WheelSpeeds):
            return np.shape(msg.omega) == (4,) and _finite(msg.omega) and msg.radius > 0
        if isinstance(msg, OpticalSpeed):
            return _finite(msg.vx, msg.vy)
        return True

    def on_residuals(self, t: float, residuals: Residuals) -> None:
        """A state/residuals message arrived at t [s]."""
        st = self.settings
        stamp = min(residuals.header.stamp, t)
        if self._t_residuals is None or stamp > self._t_residuals:
            self._t_residuals = stamp
        self._loc_availability = residuals.availability.model_dump()
        if math.isfinite(residuals.v_est):
            self._est = (stamp, residuals.v_est)
        if self._kis is not None and abs(stamp - self._kis[0]) <= st.pair_max_dt_s:
            self._w_ke.push(t, e_ke(self._kis[1], residuals.v_est))  # NaN v^est: exceeded
        for ch in residuals.channels:
            th = st.residual_thresholds.get(ch.name)
            if th is None:
                self.unchecked_channels.add(ch.name)
                continue
            if ch.t_meas <= self._res_t_meas.get(ch.name, -math.inf):
                continue  # this sample was counted already
            self._res_t_meas[ch.name] = ch.t_meas
            entry = self._res.get(ch.name)
            if entry is None:  # the group is the one the channel first came with
                w_d = self._window(th.delta_d, st.W_res_s, st.rho_res)
                w_c = self._window(th.delta_c, st.W_res_s, st.rho_res)
                entry = self._res[ch.name] = (ch.group, w_d, w_c)
            r = residual_magnitude(ch.innovation, wrap_angle=th.wrap_angle, axes=th.axes)
            entry[1].push(t, r)
            entry[2].push(t, r)

    def on_service(self, name: str, t_seen: float, healthy: bool = True) -> None:
        """Service ``name`` was seen at t_seen [s] (health message or liveliness)."""
        old = self._services.get(name, ServiceSeen())
        self._services[name] = ServiceSeen(t_seen, healthy, old.t_lost)

    def on_service_lost(self, name: str, t: float) -> None:
        """The liveliness token of service ``name`` went away at t [s]."""
        old = self._services.get(name, ServiceSeen())
        self._services[name] = ServiceSeen(old.t_seen, old.healthy, t)

    def on_request(self, t: float, req: SafetyRequest, verified: bool) -> bool:
        """An operator request arrived at t [s]; ``verified`` from
        :func:`racing.safety.verify_request`. Returns whether it now stands.

        The newest verified request stands until another replaces it (``mode = None``
        clears it); one stamped before the standing one is ignored (late delivery).
        """
        current = self._request
        if not verified or (current is not None and req.header.stamp < current.header.stamp):
            self.requests_refused += 1
            return False
        self._request = req
        return True

    # ---- evaluation -----------------------------------------------------------------------

    def evaluate(self, t: float) -> SafetyDecision:
        """The decision at time t [s] (times that go back are taken as the newest seen)."""
        t = self._t = max(t, self._t)
        availability, dropout = self._dropout(t)
        velocity = self._velocity(t)
        residual = self._residual(t)
        st = self.settings
        fleet = fleet_check(
            self._services,
            t,
            timeout_s=st.fleet_timeout_s,
            critical=st.fleet_critical,
            degrading=st.fleet_degrading,
        )
        automatic = merge(dropout.mode, velocity.mode, residual.mode, fleet.mode)
        req = self._request
        operator = req.mode if req is not None else None
        arb = self._arbiter.update(t, automatic, operator, self._speed(t))
        reasons: list[str] = [] if arb.armed else ["waiting for sensors"]
        for check in (dropout, velocity, residual, fleet):
            reasons.extend(check.reasons)
        if req is not None and operator is not None and operator > Mode.normal:
            why = req.reason or f"requested {operator.name}"
            reasons.append(f"operator: {req.operator}: {why}")
        if arb.hold:
            reasons.append(arb.hold)
        return SafetyDecision(
            t=t,
            mode=arb.mode,
            reasons=tuple(reasons),
            source=arb.source,
            since=arb.since,
            automatic=automatic,
            operator=operator,
            armed=arb.armed,
            dropout=dropout,
            velocity=velocity,
            residual=residual,
            fleet=fleet,
            availability=availability,
        )

    def _dropout(self, t: float) -> tuple[Availability, CheckResult]:
        use_loc = self.settings.use_localizer_availability and _fresh(
            t, self._t_residuals, self.settings.timeout_residuals_s
        )
        flags: dict[str, bool] = {}
        reasons = []
        for flag, sensor, loc_field in _FLAGS:
            t_last = self._t_valid.get(sensor)
            ok = _fresh(t, t_last, self._timeouts[sensor])
            if t_last is None:
                reasons.append(f"dropout: {sensor} (never seen)")
            elif not ok:
                reasons.append(f"dropout: {sensor} (silent {t - t_last:.2f} s)")
            elif use_loc and not self._loc_availability.get(loc_field, False):
                ok = False
                reasons.append(f"dropout: {sensor} (localizer reports unavailable)")
            flags[flag] = ok
        a = Availability(**flags)
        mode = dropout_mode(a.s_imu, a.s_gnss, a.s_lidar, a.s_whl, a.s_kis)
        return a, CheckResult(mode, tuple(reasons))

    def _velocity(self, t: float) -> CheckResult:
        kw, ke = self._w_kw.holds(t), self._w_ke.holds(t)
        reasons = [
            "velocity: " + _describe(name, w, t, "m/s")
            for name, w, over in (("e_kw", self._w_kw, kw), ("e_ke", self._w_ke, ke))
            if over
        ]
        return CheckResult(velocity_mode(kw, ke), tuple(reasons))

    def _residual(self, t: float) -> CheckResult:
        st = self.settings
        if not _fresh(t, self._t_residuals, st.timeout_residuals_s):
            silent = "yet" if self._t_residuals is None else f"for {t - self._t_residuals:.2f} s"
            return CheckResult(Mode.emergency_stop, (f"residual: no state/residuals {silent}",))
        tests = []
        reasons = []
        for name, (group, w_d, w_c) in self._res.items():
            test = ChannelTest(name, group, w_d.holds(t), w_c.holds(t))
            tests.append(test)
            unit = st.residual_thresholds[name].unit
            if test.over_c:
                reasons.append(f"residual: {name} critical, " + _describe("|r|", w_c, t, unit))
            elif test.over_d:
                reasons.append(f"residual: {name} degraded, " + _describe("|r|", w_d, t, unit))
        ind = residual_indicators(tests)
        mode = residual_mode(ind.D_res, ind.C_kis, ind.C_gnss, ind.C_lidar)
        return CheckResult(mode, tuple(reasons))

    def _speed(self, t: float) -> float | None:
        """The largest speed [m/s] of the fresh speed sources (None if none is fresh)."""
        st = self.settings
        speeds = []
        if self._kis is not None and _fresh(t, self._kis[0], st.timeout_kis_s):
            speeds.append(self._kis[2])
        if self._whl is not None and _fresh(t, self._whl[0], st.timeout_wheels_s):
            speeds.append(self._whl[2])
        if self._est is not None and _fresh(t, self._est[0], st.timeout_residuals_s):
            speeds.append(abs(self._est[1]))
        return max(speeds) if speeds else None
