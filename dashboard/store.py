"""The latest bus messages the dashboard shows, behind one lock.

Node handlers (the bus's executor thread) write; the HTTP threads and the viser scene's
timer read a :class:`Snapshot`. Messages are kept as received and never mutated, so a
snapshot holds references, not copies. Short histories are downsampled on arrival:

- ``traces``: (t, v, η_env, η_lim) every ``trace_dt_s`` of bus time, for ``trace_s``;
- ``trail``: (a_x, a_y) of the ego every ``trail_dt_s``, for ``trail_s`` (the envelope view);
- ``mode_changes``: every change of the safety mode with what caused it.

Service liveness is the age of its last ``fleet/health/{service}`` message in wall time.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from racing.vehicle import Envelope
from schemas import (
    Candidates,
    Clock,
    ControlDiagnostics,
    EgoState,
    Episode,
    GroundTruth,
    Health,
    LidarScan,
    Mode,
    SafetyMode,
    TrackedObjects,
    Trajectory,
)
from schemas import Envelope as EnvelopeMsg

__all__ = ["ModeChange", "ServiceSeen", "Snapshot", "Store", "StoreSettings", "TracePoint"]


@dataclass(frozen=True)
class StoreSettings:
    trace_s: float = 30.0  # [s] length of the speed / η traces (bus time)
    trace_dt_s: float = 0.1  # [s] spacing of trace points
    trail_s: float = 3.0  # [s] length of the (a_x, a_y) trail
    trail_dt_s: float = 0.05  # [s] spacing of trail points
    health_timeout_s: float = 3.0  # [s] wall time without health → service not alive
    forget_s: float = 60.0  # [s] wall time without health → no longer listed
    mode_changes: int = 20  # [-] mode changes kept

    def __post_init__(self) -> None:
        for name in ("trace_s", "trace_dt_s", "trail_s", "trail_dt_s", "health_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"StoreSettings.{name} must be > 0")


@dataclass(frozen=True)
class TracePoint:
    t: float  # [s] bus time
    v: float  # [m/s] ego speed
    eta_env: float  # [-] controller's η_env (nan before the first diagnostics)
    eta_lim: float  # [-] controller's η_lim


@dataclass(frozen=True)
class ModeChange:
    t: float  # [s] bus time of the first message in the new mode
    mode: Mode
    previous: Mode | None
    reasons: tuple[str, ...]
    source: str


@dataclass(frozen=True)
class ServiceSeen:
    health: Health
    wall: float  # [s] monotonic time it arrived


@dataclass(frozen=True)
class Snapshot:
    """What the store held at one instant."""

    ego: EgoState | None
    objects: TrackedObjects | None
    truth: GroundTruth | None
    episode: Episode | None
    candidates: Candidates | None
    trajectory: Trajectory | None
    envelope: Envelope | None
    envelope_msg: EnvelopeMsg | None
    diagnostics: ControlDiagnostics | None
    mode: SafetyMode | None
    mode_changes: tuple[ModeChange, ...]
    services: dict[str, ServiceSeen]
    traces: tuple[TracePoint, ...]
    trail: tuple[tuple[float, float], ...]
    candidates_received: int
    t: float  # [s] newest bus stamp seen
    lidar: LidarScan | None = None  # the latest sweep (sensor frame)
    lidar_received: int = 0
    rtf: float | None = None  # [-] the simulator's clock rate (sim/clock), None before one


@dataclass
class _Histories:
    traces: deque[TracePoint]
    trail: deque[tuple[float, float]]
    changes: deque[ModeChange]
    last_trace: float = -math.inf
    last_trail: float = -math.inf


class Store:
    """Thread-safe latest messages; ``on_*`` methods are the node's handlers."""

    def __init__(
        self,
        settings: StoreSettings | None = None,
        *,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self.settings = cfg = settings or StoreSettings()
        self._wall = wall
        self._lock = threading.Lock()
        self._ego: EgoState | None = None
        self._objects: TrackedObjects | None = None
        self._truth: GroundTruth | None = None
        self._episode: Episode | None = None
        self._candidates: Candidates | None = None
        self._n_candidates = 0
        self._trajectory: Trajectory | None = None
        self._envelope: Envelope | None = None
        self._envelope_msg: EnvelopeMsg | None = None
        self._diag: ControlDiagnostics | None = None
        self._mode: SafetyMode | None = None
        self._lidar: LidarScan | None = None
        self._n_lidar = 0
        self._services: dict[str, ServiceSeen] = {}
        self._rtf: float | None = None
        self._t = 0.0
        self._h = _Histories(
            traces=deque(maxlen=max(2, round(cfg.trace_s / cfg.trace_dt_s))),
            trail=deque(maxlen=max(2, round(cfg.trail_s / cfg.trail_dt_s))),
            changes=deque(maxlen=cfg.mode_changes),
        )
        self.envelope_errors = 0  # wm/envelope messages that were not a valid envelope

    # ---- handlers ---------------------------------------------------------------------------
    def on_clock(self, msg: Clock) -> None:
        """The real-time factor: simulated seconds per wall second (``--rate auto`` moves it)."""
        with self._lock:
            self._rtf = msg.rate if msg.running else 0.0

    def on_ego(self, msg: EgoState) -> None:
        t = msg.header.stamp
        with self._lock:
            self._ego = msg
            self._advance(t)
            h, cfg = self._h, self.settings
            if t < h.last_trace:  # the clock went back (a new episode): start the traces anew
                h.traces.clear()
                h.trail.clear()
                h.last_trace = h.last_trail = -math.inf
            if t - h.last_trace >= cfg.trace_dt_s:
                d = self._diag
                h.traces.append(
                    TracePoint(
                        t,
                        math.hypot(msg.vx, msg.vy),
                        d.eta_env if d is not None else math.nan,
                        d.eta_lim if d is not None else math.nan,
                    )
                )
                h.last_trace = t
            if t - h.last_trail >= cfg.trail_dt_s:
                h.trail.append((msg.a_x, msg.a_y))
                h.last_trail = t

    def on_objects(self, msg: TrackedObjects) -> None:
        with self._lock:
            self._objects = msg
            self._advance(msg.header.stamp)

    def on_truth(self, msg: GroundTruth) -> None:
        with self._lock:
            self._truth = msg
            self._advance(msg.header.stamp)

    def on_lidar(self, msg: LidarScan) -> None:
        with self._lock:
            self._lidar = msg
            self._n_lidar += 1

    def on_episode(self, msg: Episode) -> None:
        with self._lock:
            self._episode = msg

    def on_candidates(self, msg: Candidates) -> None:
        with self._lock:
            self._candidates = msg
            self._n_candidates += 1

    def on_trajectory(self, msg: Trajectory) -> None:
        with self._lock:
            self._trajectory = msg

    def on_envelope(self, msg: EnvelopeMsg) -> None:
        try:
            env = Envelope.from_message(msg)
        except ValueError:
            self.envelope_errors += 1
            return
        with self._lock:
            self._envelope, self._envelope_msg = env, msg

    def on_diagnostics(self, msg: ControlDiagnostics) -> None:
        with self._lock:
            self._diag = msg

    def on_mode(self, msg: SafetyMode) -> None:
        with self._lock:
            prev = self._mode
            if prev is None or prev.mode != msg.mode:
                self._h.changes.append(
                    ModeChange(
                        msg.header.stamp,
                        msg.mode,
                        prev.mode if prev is not None else None,
                        tuple(msg.reasons),
                        msg.source,
                    )
                )
            self._mode = msg

    def on_health(self, msg: Health) -> None:
        """The active instance of a service is kept under its name, a standby (hot swap)
        under ``service#instance``; entries unheard for ``forget_s`` are dropped."""
        name = msg.service if msg.role == "active" else f"{msg.service}#{msg.instance}"
        now = self._wall()
        with self._lock:
            self._services[name] = ServiceSeen(msg, now)
            old = self._services.get(f"{msg.service}#{msg.instance}")
            if msg.role == "active" and old is not None:
                del self._services[f"{msg.service}#{msg.instance}"]  # it was just promoted
            for k in [
                k for k, v in self._services.items() if now - v.wall > self.settings.forget_s
            ]:
                del self._services[k]

    def _advance(self, t: float) -> None:
        self._t = t

    # ---- readers ----------------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        with self._lock:
            return Snapshot(
                ego=self._ego,
                objects=self._objects,
                truth=self._truth,
                episode=self._episode,
                candidates=self._candidates,
                trajectory=self._trajectory,
                envelope=self._envelope,
                envelope_msg=self._envelope_msg,
                diagnostics=self._diag,
                mode=self._mode,
                mode_changes=tuple(self._h.changes),
                services=dict(self._services),
                traces=tuple(self._h.traces),
                trail=tuple(self._h.trail),
                candidates_received=self._n_candidates,
                t=self._t,
                lidar=self._lidar,
                lidar_received=self._n_lidar,
                rtf=self._rtf,
            )

    def alive(self, seen: ServiceSeen) -> bool:
        """Whether a service's last health is recent enough (wall time)."""
        return self._wall() - seen.wall <= self.settings.health_timeout_s

    def age_s(self, seen: ServiceSeen) -> float:
        return self._wall() - seen.wall
