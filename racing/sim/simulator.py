"""The racing simulator (S8.3): the ego plant, opponents, sensors and the episode referee.

One :meth:`Simulator.step` advances the physics by ``dt`` (the plant's, 1/400 s by default);
opponents and the outcome checks run at ``check_hz``. The episode ends at the first of:
the horizon (success), a collision (the ego's and an opponent's oriented boxes overlap), a
track-boundary violation (a wheel's contact point beyond an edge) or an unrecoverable
instability (defined in :class:`OutcomeSettings`; docs/simulator.md). When commands stop
arriving for ``cmd_timeout_s`` the car brakes and the episode records it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from racing.geometry import wrap_angle
from racing.track import Track
from racing.vehicle import VehicleParams
from schemas import Episode, EpisodeStatus, GroundTruth, Message, SensorFault, VehicleTruth

from .opponents import Opponents, OpponentSettings
from .scenario import Scenario
from .sensors import BoxTruth, SensorSettings, SensorSuite, TruthFrame
from .vehicle import Vehicle, VehicleStepResult

__all__ = [
    "Box",
    "OutcomeSettings",
    "Rect",
    "SimSettings",
    "Simulator",
    "boxes_overlap",
    "scenario_opponents",
]


def scenario_opponents(
    track: Track, scenario: Scenario, settings: OpponentSettings | None = None
) -> Opponents | None:
    """The scenario's opponents at its start (None without any), as the simulator runs
    them: each at the ego's s0 + Δs with its offset, speed, pace, line and behaviour."""
    ops = scenario.opponents
    if not ops:
        return None
    return Opponents(
        track,
        s0=np.array([scenario.s0 + o.ds for o in ops]),
        l0=np.array([o.l for o in ops]),
        v0=np.array([o.v for o in ops]),
        pace=np.array([o.pace for o in ops]),
        line_l=np.array([o.line_l for o in ops]),
        behaviour=tuple(o.behaviour for o in ops),
        settings=settings,
    )


@dataclass(frozen=True)
class OutcomeSettings:
    """When a run is over (S8.3). Unrecoverable instability: the body sideslip
    |β| = |atan2(vy, vx)| stays above ``beta_max`` for ``beta_time_s`` at more than
    ``min_speed`` — a slide the car does not come back from — or the heading is more than
    ``heading_err_max`` from the track direction (a spin), or the car rolls backwards."""

    beta_max: float = 0.30  # [rad] ~17°
    beta_time_s: float = 0.3  # [s]
    min_speed: float = 8.0  # [m/s]
    heading_err_max: float = math.radians(100.0)  # [rad]
    reverse_speed: float = -1.0  # [m/s]


@dataclass(frozen=True)
class SimSettings:
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    sensors: SensorSettings = field(default_factory=SensorSettings)
    opponents: OpponentSettings = field(default_factory=OpponentSettings)
    outcome: OutcomeSettings = field(default_factory=OutcomeSettings)
    sensors_enabled: bool = True  # False: physics, opponents and referee only
    check_hz: float = 100.0  # [Hz] opponents, referee, ground truth
    cmd_timeout_s: float = 0.25  # [s] commands older than this: brake
    timeout_decel: float = 12.0  # [m/s²] braking command after a command timeout
    ego_length: float = 5.0  # [m] bounding box
    ego_width: float = 1.9  # [m]


@dataclass(frozen=True, slots=True)
class Box:
    """An oriented rectangle on the ground: centre [m], heading [rad], size [m]."""

    x: float
    y: float
    psi: float
    length: float
    width: float


class Rect(Protocol):
    """Anything with a centre x, y [m], heading psi [rad], length and width [m]."""

    @property
    def x(self) -> float: ...
    @property
    def y(self) -> float: ...
    @property
    def psi(self) -> float: ...
    @property
    def length(self) -> float: ...
    @property
    def width(self) -> float: ...


def boxes_overlap(a: Rect, b: Rect) -> bool:
    """Separating-axis test of two oriented rectangles (touching counts as overlap)."""
    dx, dy = b.x - a.x, b.y - a.y
    reach = 0.5 * (math.hypot(a.length, a.width) + math.hypot(b.length, b.width))
    if dx * dx + dy * dy > reach * reach:
        return False  # broad phase: farther apart than their half diagonals
    ca, sa, cb, sb = math.cos(a.psi), math.sin(a.psi), math.cos(b.psi), math.sin(b.psi)
    axes = ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb))
    for ux, uy in axes:
        ra = 0.5 * (a.length * abs(ca * ux + sa * uy) + a.width * abs(-sa * ux + ca * uy))
        rb = 0.5 * (b.length * abs(cb * ux + sb * uy) + b.width * abs(-sb * ux + cb * uy))
        if abs(dx * ux + dy * uy) > ra + rb:
            return False
    return True


class Simulator:
    """Runs one scenario at a time on one track. Not thread-safe; the sim_bridge owns it."""

    def __init__(self, track: Track, settings: SimSettings | None = None) -> None:
        self.track = track
        self.settings = st = settings or SimSettings()
        self.vehicle = Vehicle(st.vehicle)
        self.scenario: Scenario | None = None
        self.sensors = SensorSuite(st.sensors, np.random.default_rng(0))
        self.opponents: Opponents | None = None
        self.episode_id = 0
        self.status = EpisodeStatus.idle
        self.reason = ""
        self._reset_state()

    def _reset_state(self) -> None:
        self.t0 = self.vehicle.t
        self.last: VehicleStepResult | None = None
        self.cmd = (0.0, 0.0)
        self.cmd_t = -math.inf
        self.timeouts = 0
        self._timed_out = False
        self.s = 0.0  # [m] ego progress in [0, L)
        self.s_total = 0.0  # [m] counting over laps
        self.l = 0.0
        self._beta_since: float | None = None
        self._next_check = 0.0
        self._ahead: list[bool] = []
        self.metrics: dict[str, float] = {}
        self._v_sum = 0.0
        self._n_v = 0
        self.laps: list[float] = []
        self._lap_start = 0.0
        self._boxes: tuple[BoxTruth, ...] = ()

    # ---- episode control -----------------------------------------------------------------
    @property
    def t(self) -> float:
        """[s] simulated time since the simulator was made (keeps counting over episodes)."""
        return self.vehicle.t

    @property
    def episode_t(self) -> float:
        return self.vehicle.t - self.t0

    @property
    def done(self) -> bool:
        return self.status not in (EpisodeStatus.running, EpisodeStatus.idle)

    def reset(self, scenario: Scenario) -> None:
        """Start ``scenario`` now (time keeps counting; the episode clock restarts)."""
        if scenario.track != self.track.name:
            raise ValueError(
                f"scenario is for {scenario.track!r}, simulator runs {self.track.name!r}"
            )
        st, tr = self.settings, self.track
        t_now = self.vehicle.t
        pose = tr.to_cartesian(scenario.s0, scenario.l0)
        self.vehicle.mu = scenario.mu
        self.vehicle.reset(
            X=float(pose.x),
            Y=float(pose.y),
            psi=float(pose.psi),
            vx=scenario.v0,
            T_tire_c=scenario.tire_temp_c,
            t=t_now,
        )
        self.scenario = scenario
        self.episode_id += 1
        self._reset_state()
        self.s = scenario.s0 % tr.L
        self.s_total = scenario.s0
        self.l = scenario.l0
        self._lap_start = t_now
        ops = scenario.opponents
        self.opponents = scenario_opponents(tr, scenario, st.opponents)
        self._ahead = [o.ds > 0 for o in ops]
        sensor_settings = SensorSettings(**{**st.sensors.__dict__, "degraded": scenario.degraded})
        self.sensors = SensorSuite(sensor_settings, np.random.default_rng([scenario.seed, 7]))
        for f in scenario.faults:
            self.sensors.inject(f)
        self.sensors.reset(t_now)
        self.cmd = (0.0, 0.0)  # the last episode's command does not drive this one
        self.cmd_t = t_now  # the driver gets a grace period of one timeout at the start
        self.metrics = {
            "distance_m": 0.0,
            "v_avg_mps": 0.0,
            "v_max_mps": scenario.v0,
            "overtakes": 0.0,
            "overtaken": 0.0,
            "min_gap_m": math.inf,
            "opponent_collisions": 0.0,
            "command_timeouts": 0.0,
            "laps": 0.0,
        }
        self.status = EpisodeStatus.running
        self.reason = ""
        self._update_opponent_boxes()

    def stop(self, reason: str = "stopped") -> None:
        if not self.done:
            self.status, self.reason = EpisodeStatus.stopped, reason

    def inject(self, fault: SensorFault) -> None:
        """A run-time fault; its ``start`` is in episode time."""
        shifted = fault.model_copy(update={"start": self.t0 + fault.start})
        self.sensors.inject(shifted)

    def clear_faults(self) -> None:
        self.sensors.clear_faults()

    def set_command(self, a_x: float, delta: float) -> None:
        """The latest control command u = [a_x, δ] (S6), received now."""
        if not (math.isfinite(a_x) and math.isfinite(delta)):
            raise ValueError(f"non-finite command ({a_x}, {delta})")
        self.cmd = (a_x, delta)
        self.cmd_t = self.vehicle.t
        self._timed_out = False

    # ---- stepping -------------------------------------------------------------------------
    def step(self) -> list[tuple[str, Message]]:
        """One physics step; returns the sensor messages that are due now."""
        st = self.settings
        a_x, delta = self.cmd
        if self.vehicle.t - self.cmd_t > st.cmd_timeout_s:
            if not self._timed_out:
                self._timed_out = True
                self.timeouts += 1
                if self.status == EpisodeStatus.running:
                    self.metrics["command_timeouts"] += 1
            a_x = -st.timeout_decel
        res = self.vehicle.step(a_x, delta)
        self.last = res
        if res.t + 1e-9 >= self._next_check:
            self._next_check = res.t + 1.0 / st.check_hz
            self._check(res, 1.0 / st.check_hz)
        if not st.sensors_enabled or not self.sensors.due(res.t):
            return []
        truth = TruthFrame(
            t=res.t,
            x=res.X,
            y=res.Y,
            psi=res.psi,
            vx=res.vx,
            vy=res.vy,
            r=res.r,
            a_x=res.a_x,
            a_y=res.a_y,
            omega=res.omega,
            wheel_radius=st.vehicle.R_w,
            tire_temp_c=res.T_tire_c,
            s=self.s,
            opponents=self._boxes,
        )
        return self.sensors.step(truth)

    def _update_opponent_boxes(self) -> None:
        op, st = self.opponents, self.settings.opponents
        if op is None:
            self._boxes = ()
            return
        self._boxes = tuple(
            BoxTruth(int(i), x, y, psi, vx, vy, st.length, st.width)
            for i, (x, y, psi, vx, vy) in zip(op.ids, op.world_states(), strict=True)
        )

    def _check(self, res: VehicleStepResult, dt: float) -> None:
        tr = self.track
        fp = tr.to_frenet_point(res.X, res.Y, s_hint=self.s)
        ds = fp.s - self.s  # progress since the last check, across the start line
        self.s_total += ds - tr.L * round(ds / tr.L)
        self.s, self.l = fp.s, fp.l
        if self.opponents is not None:
            self.opponents.step(dt, self.s_total, self.l, res.vx)
            self._update_opponent_boxes()
        if self.status != EpisodeStatus.running or self.scenario is None:
            return
        m = self.metrics
        m["distance_m"] = self.s_total - self.scenario.s0
        self._v_sum += res.vx
        self._n_v += 1
        m["v_avg_mps"] = self._v_sum / self._n_v
        m["v_max_mps"] = max(m["v_max_mps"], res.vx)
        laps = math.floor((self.s_total - self.scenario.s0) / tr.L)
        if laps > len(self.laps):
            self.laps.append(res.t - self._lap_start)
            self._lap_start = res.t
            m["laps"] = float(len(self.laps))
            m["last_lap_s"] = self.laps[-1]
            m["best_lap_s"] = min(self.laps)
        if self.opponents is not None and self.opponents.n:
            self._check_opponents(res)
        if self.status == EpisodeStatus.running:
            self._check_boundary(res)
        if self.status == EpisodeStatus.running:
            self._check_stability(res)
        if self.status == EpisodeStatus.running and self.episode_t >= self.scenario.horizon_s:
            self.status, self.reason = (
                EpisodeStatus.success,
                f"{self.scenario.horizon_s:g} s completed",
            )

    def _check_opponents(self, res: VehicleStepResult) -> None:
        st, op = self.settings, self.opponents
        assert op is not None
        m = self.metrics
        ego = Box(res.X, res.Y, res.psi, st.ego_length, st.ego_width)
        opp = self._boxes
        hit = [boxes_overlap(ego, o) for o in opp]
        clear = st.ego_length + 1.0
        for j, (s_j, l_j) in enumerate(op.track_positions()):
            ds = s_j - self.s_total
            dl = l_j - self.l
            gap = math.hypot(max(abs(ds) - st.ego_length, 0.0), max(abs(dl) - st.ego_width, 0.0))
            m["min_gap_m"] = min(m["min_gap_m"], gap)
            if self._ahead[j] and ds < -clear:
                m["overtakes"] += 1.0
                self._ahead[j] = False
            elif not self._ahead[j] and ds > clear:
                m["overtaken"] += 1.0
                self._ahead[j] = True
        m["opponent_collisions"] += sum(
            boxes_overlap(opp[i], opp[j]) for i in range(len(opp)) for j in range(i + 1, len(opp))
        )
        if any(hit):
            j = hit.index(True)
            self.status = EpisodeStatus.collision
            self.reason = f"collision with opponent {int(op.ids[j])} ({op.behaviour[j]})"

    def _check_boundary(self, res: VehicleStepResult) -> None:
        p, tr = self.settings.vehicle, self.track
        here = tr.sample_point(self.s)
        # no wheel can be out while the CG is farther inside than the farthest wheel reaches
        reach = math.hypot(max(p.l_f, p.l_r), max(p.t_f, p.t_r) / 2.0) + 0.25
        if -here.w_right + reach < self.l < here.w_left - reach:
            return
        c, s = math.cos(res.psi), math.sin(res.psi)
        wheels = (
            ("fl", p.l_f, p.t_f / 2),
            ("fr", p.l_f, -p.t_f / 2),
            ("rl", -p.l_r, p.t_r / 2),
            ("rr", -p.l_r, -p.t_r / 2),
        )
        for name, bx, by in wheels:
            fp = tr.to_frenet_point(res.X + c * bx - s * by, res.Y + s * bx + c * by, self.s)
            at = tr.sample_point(fp.s)
            side = "left" if fp.l > at.w_left else "right" if fp.l < -at.w_right else ""
            if side:
                self.status = EpisodeStatus.boundary
                self.reason = f"{name} wheel beyond the {side} edge at s = {self.s:.0f} m"
                return

    def _check_stability(self, res: VehicleStepResult) -> None:
        o = self.settings.outcome
        psi_track = self.track.sample_point(self.s).psi
        err = abs(wrap_angle(res.psi - psi_track))
        beta = abs(math.atan2(res.vy, max(res.vx, 1e-3)))
        if res.vx > o.min_speed and beta > o.beta_max:
            self._beta_since = res.t if self._beta_since is None else self._beta_since
        else:
            self._beta_since = None
        why = ""
        if err > o.heading_err_max:
            why = f"spun: heading {math.degrees(err):.0f}° off the track direction"
        elif self._beta_since is not None and res.t - self._beta_since >= o.beta_time_s:
            why = f"sideslip {math.degrees(beta):.0f}° for {o.beta_time_s:g} s"
        elif res.vx < o.reverse_speed:
            why = "rolling backwards"
        if why:
            self.status, self.reason = EpisodeStatus.instability, why

    # ---- messages -------------------------------------------------------------------------
    def ground_truth(self) -> GroundTruth:
        res, st = self.last, self.settings
        if res is None:
            x = self.vehicle.state
            ego = VehicleTruth(
                id=0,
                x=x[0],
                y=x[1],
                psi=x[2],
                vx=x[3],
                vy=x[4],
                r=x[5],
                s=self.s,
                l=self.l,
                length=st.ego_length,
                width=st.ego_width,
            )
        else:
            ego = VehicleTruth(
                id=0,
                x=res.X,
                y=res.Y,
                psi=res.psi,
                vx=res.vx,
                vy=res.vy,
                r=res.r,
                a_x=res.a_x,
                a_y=res.a_y,
                delta=res.delta,
                s=self.s,
                l=self.l,
                length=st.ego_length,
                width=st.ego_width,
            )
        opponents = []
        op = self.opponents
        if op is not None:
            for j, b in enumerate(self._boxes):
                opponents.append(
                    VehicleTruth(
                        id=b.id,
                        x=b.x,
                        y=b.y,
                        psi=b.psi,
                        vx=float(math.hypot(op.v[j], op.ldot[j])),
                        vy=0.0,
                        r=0.0,
                        s=float(op.s[j] % self.track.L),
                        l=float(op.l[j]),
                        length=b.length,
                        width=b.width,
                        behaviour=op.behaviour[j],
                    )
                )
        temps = np.asarray(res.T_tire_c) if res is not None else None
        return GroundTruth(ego=ego, opponents=opponents, mu=self.vehicle.mu, tire_temp_c=temps)

    def episode(self) -> Episode:
        sc = self.scenario
        metrics = {k: v for k, v in self.metrics.items() if math.isfinite(v)}
        return Episode(
            episode_id=self.episode_id,
            seed=sc.seed if sc else 0,
            kind=sc.kind if sc else "scenario",
            track=self.track.name,
            status=self.status,
            t=self.episode_t if sc else 0.0,
            horizon_s=sc.horizon_s if sc and math.isfinite(sc.horizon_s) else 0.0,
            n_opponents=len(sc.opponents) if sc else 0,
            mu=self.vehicle.mu,
            reason=self.reason,
            metrics=metrics,
        )
