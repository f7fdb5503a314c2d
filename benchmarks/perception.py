"""``limitrace bench perception``: opponent detection and tracking, closed loop on seeded
simulator scenarios (S2.5, S8.3).

Each seed is a :func:`racing.sim.generate_scenario` scenario (2–4 opponents racing with
their behaviours) driven for ``duration_s``. The ego tracks the racing line (planned under
``line_rho`` ⊙ E0) with the CiLQR control loop at ``control_hz`` from ground truth, its
acceleration capped to keep a time gap ``gap_s`` to a car ahead in its lane. The referee's
verdict (a touch, a wheel over an edge) does not stop the drive: the scene, the opponents
and the sensors go on, and ``referee_events`` counts the scenarios where it spoke. Every
LiDAR and radar message goes into :class:`~racing.perception.pipeline.Perception` with the
*true* ego pose at the message's ``t_meas``; after each LiDAR sweep the confirmed tracks
at ``t_meas`` are compared with the true opponents at ``t_meas``.

Definitions:

- **Match**: Hungarian assignment of tracks to true opponents on centre distance, pairs
  farther than ``match_m`` apart unmatched.
- **Unoccluded**: of the LiDAR rays that would hit the opponent's box if it stood alone
  (a raycast of the sweep's ray pattern, :func:`racing.sim.sensors.raycast_scene`), at least
  ``visible_fraction`` — and at least ``min_visible_rays`` — reach it in the full scene. An
  opponent out of LiDAR range is not unoccluded.
- **Recall** in a range band: matched unoccluded opponents / unoccluded opponents whose true
  centre lies in the band. **Precision**: matched tracks / confirmed tracks whose estimated
  centre lies in the band (a track on an occluded opponent is a true positive).
- **Errors** (matched unoccluded opponents): centre distance, velocity-vector difference
  (vehicle frame, over ground), heading difference. ``*_rmse`` are root mean squares.
- **ID switch**: the track matched to an opponent differs from the one matched last; it is
  *unoccluded* when the opponent stayed unoccluded in every sweep since that last match.
- **Latency**: sensor delay (arrival time − ``t_meas``) plus the sweep's processing time;
  **birth latency**: from the first sweep of a run of unoccluded sweeps to the first match.
- The first ``warmup_s`` of every scenario are not scored (the tracker starts empty), nor
  is an opponent while its box overlaps the ego's (a collision the referee flags: the
  opponent drives through the ego, whose own returns are dropped), nor a track matched to
  it then.

Timings are wall-clock and vary; everything else is a function of the seeds. Command line
(table on stdout, flat JSON, the ``docs/img/perception_*.png`` pictures, a docs section)::

    limitrace bench perception --seeds 0 1 2 3 4 --duration 20 --plots docs/img
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from benchmarks.report import (
    PlotReportSettings,
    format_table,
    progress_bar,
    update_doc_section,
    write_json,
)
from racing.geometry import wrap_angle
from racing.perception import EgoPose, LidarFrame, Perception, PerceptionSettings
from racing.sim import SimSettings, Simulator, VehicleStepResult, generate_scenario
from racing.sim.sensors import BoxTruth, LidarSettings, SensorSettings, lidar_rays, raycast_scene
from racing.sim.simulator import Box, boxes_overlap
from racing.track import DEFAULT_TRACK, Track, load_track
from schemas import GroundTruth, LidarScan, RadarScan, TrackedObject, VehicleTruth
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = [
    "EvaluationResult",
    "EvaluationSettings",
    "FrameSnapshot",
    "PerceptionBenchSettings",
    "add_arguments",
    "evaluate",
    "main",
    "plot",
]

FloatArray = NDArray[np.float64]
Progress = Callable[[float, float], None]  # (simulated seconds done, total) → None
BOX_HEIGHT = BoxTruth._field_defaults["height"]  # [m] the simulator's opponent box height


@dataclass(frozen=True)
class EvaluationSettings:
    """Which scenarios, how long, and the scoring definitions of the module docstring."""

    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)  # [-] scenario seeds
    duration_s: float = 20.0  # [s] per scenario
    track: str = DEFAULT_TRACK  # circuit
    line_rho: float = 0.8  # [-] scale of E0 the ego's racing line is planned under
    control_hz: float = 50.0  # [Hz] the ego's control rate
    match_m: float = 2.0  # [m] farthest track-to-opponent match
    visible_fraction: float = 0.5  # [-] of the rays that would hit the box alone
    min_visible_rays: int = 3  # [-] fewer rays reaching the box: occluded
    warmup_s: float = 0.5  # [s] not scored at the start of each scenario
    bands: tuple[tuple[float, float], ...] = ((0.0, 50.0), (50.0, 100.0))  # [m] range bands
    snapshot_t: float = 8.0  # [s] plots: the sweep with the most unoccluded opponents within
    # 50 m (first seed first), of those the one nearest this time
    gap_s: float = 0.6  # [s] time gap the ego keeps to a car ahead in its lane
    lidar_columns: int = 1024  # [-] LiDAR azimuth steps (1024: ~25k points; 1280: ~30k)


@dataclass(frozen=True)
class FrameSnapshot:
    """One sweep for a top-view picture: pipeline output and the truth, vehicle frame."""

    seed: int
    n_near: int  # [-] unoccluded opponents within 50 m
    frame: LidarFrame
    objects: list[TrackedObject]
    truth: list[tuple[float, float, float, float, float]]  # x, y, psi, length, width


@dataclass(frozen=True)
class EvaluationResult:
    """Scores of :func:`evaluate`; :meth:`to_flat` gives the table row."""

    settings: EvaluationSettings
    sim_s: float  # [s] simulated time scored
    sweeps: int  # [-] LiDAR sweeps scored
    recall: dict[str, float]  # band "0_50" → recall of unoccluded opponents
    precision: dict[str, float]  # band → precision of confirmed tracks
    counts: dict[str, int]  # band → unoccluded opponent-sweeps
    pos_rmse_m: float
    pos_rmse_0_50_m: float
    vel_rmse_mps: float
    heading_rmse_deg: float
    id_switches: int
    id_switches_unoccluded: int
    latency_ms: float  # mean
    birth_latency_s: float  # mean
    frame_p50_ms: float
    frame_p95_ms: float
    radar_p95_ms: float
    points_per_sweep: float
    referee_events: int  # [-] scenarios the referee ended (touch, edge), driven on anyway
    touching_sweeps: int  # [-] opponent-sweeps not scored: overlapping the ego
    errors: FloatArray = field(repr=False)  # (M, 4) range [m], pos [m], vel [m/s], psi [rad]
    snapshot: FrameSnapshot | None = field(default=None, repr=False)

    def to_flat(self) -> dict[str, float]:
        """Flat metrics (names carry the units)."""
        out: dict[str, float] = {}
        for band in self.recall:
            out[f"recall_{band}"] = self.recall[band]
            out[f"precision_{band}"] = self.precision[band]
            out[f"opponent_sweeps_{band}"] = float(self.counts[band])
        minutes = self.sim_s / 60.0
        out |= {
            "pos_rmse_m": self.pos_rmse_m,
            "pos_rmse_0_50_m": self.pos_rmse_0_50_m,
            "vel_rmse_mps": self.vel_rmse_mps,
            "heading_rmse_deg": self.heading_rmse_deg,
            "id_switches": float(self.id_switches),
            "id_switches_unoccluded": float(self.id_switches_unoccluded),
            "id_switches_per_min": self.id_switches / minutes if minutes > 0 else math.nan,
            "latency_ms": self.latency_ms,
            "birth_latency_s": self.birth_latency_s,
            "frame_p50_ms": self.frame_p50_ms,
            "frame_p95_ms": self.frame_p95_ms,
            "radar_p95_ms": self.radar_p95_ms,
            "points_per_sweep": self.points_per_sweep,
            "sim_s": self.sim_s,
            "sweeps": float(self.sweeps),
            "referee_events": float(self.referee_events),
            "touching_sweeps": float(self.touching_sweeps),
        }
        return out


def _band_name(band: tuple[float, float]) -> str:
    return f"{band[0]:g}_{band[1]:g}"


def _pose(t: float, gt: GroundTruth) -> EgoPose:
    e = gt.ego
    return EgoPose(t, e.x, e.y, e.psi, e.vx, e.vy, e.r, e.s)


def _in_body(ego: EgoPose, o: VehicleTruth) -> tuple[float, float, float, float, float]:
    """Opponent centre, heading and velocity over ground in the ego's body frame."""
    c, s = math.cos(ego.psi), math.sin(ego.psi)
    dx, dy = o.x - ego.x, o.y - ego.y
    vwx, vwy = o.vx * math.cos(o.psi), o.vx * math.sin(o.psi)
    return (
        c * dx + s * dy,
        -s * dx + c * dy,
        wrap_angle(o.psi - ego.psi),
        c * vwx + s * vwy,
        -s * vwx + c * vwy,
    )


def _visible(
    ego: EgoPose,
    opponents: Sequence[VehicleTruth],
    lidar: LidarSettings,
    rays: tuple[FloatArray, FloatArray],
    st: EvaluationSettings,
) -> list[bool]:
    """Unoccluded flag per opponent (module docstring), at the ego pose of the sweep."""
    mx, my, mz, myaw = lidar.mount
    c, s = math.cos(ego.psi), math.sin(ego.psi)
    sx, sy = ego.x + c * mx - s * my, ego.y + s * mx + c * my
    syaw = ego.psi + myaw
    cs, ss = math.cos(syaw), math.sin(syaw)
    boxes = []
    for o in opponents:
        dx, dy = o.x - sx, o.y - sy
        boxes.append(
            (cs * dx + ss * dy, -ss * dx + cs * dy, o.psi - syaw, o.length, o.width, BOX_HEIGHT)
        )
    dirs, az = rays
    origin = np.array([0.0, 0.0, mz])
    _, hit = raycast_scene(origin, dirs, boxes, lidar.range_max, az=az)
    out = []
    for k, box in enumerate(boxes):
        _, alone = raycast_scene(origin, dirs, [box], lidar.range_max, az=az)
        n_alone, n_vis = int((alone == 0).sum()), int((hit == k).sum())
        out.append(n_vis >= max(st.min_visible_rays, st.visible_fraction * n_alone))
    return out


@dataclass
class _Tally:
    """Running sums of one evaluation."""

    bands: tuple[tuple[float, float], ...]
    hit: dict[str, int] = field(default_factory=dict)
    total: dict[str, int] = field(default_factory=dict)
    tp: dict[str, int] = field(default_factory=dict)
    n_trk: dict[str, int] = field(default_factory=dict)
    errors: list[tuple[float, float, float, float]] = field(default_factory=list)
    switches: int = 0
    switches_unocc: int = 0
    latency: list[float] = field(default_factory=list)
    births: list[float] = field(default_factory=list)
    frame_ms: list[float] = field(default_factory=list)
    radar_ms: list[float] = field(default_factory=list)
    points: list[int] = field(default_factory=list)
    sweeps: int = 0
    touching: int = 0  # opponent-sweeps not scored: the opponent overlaps the ego

    def band(self, r: float) -> str | None:
        for b in self.bands:
            if b[0] <= r < b[1]:
                return _band_name(b)
        return None

    def add(self, d: dict[str, int], key: str | None) -> None:
        if key is not None:
            d[key] = d.get(key, 0) + 1


@dataclass
class _OpponentHistory:
    """Per true opponent: the last matched track and the visibility run."""

    last_id: int | None = None
    unoccluded_since_match: bool = True
    run_start: float | None = None  # [s] first sweep of the current unoccluded run
    run_matched: bool = False


def _score_sweep(
    t: float,
    ego: EgoPose,
    gt: GroundTruth,
    objects: list[TrackedObject],
    visible: list[bool],
    hist: dict[int, _OpponentHistory],
    tally: _Tally,
    st: EvaluationSettings,
) -> None:
    truth = [_in_body(ego, o) for o in gt.opponents]
    ego_box = Box(0.0, 0.0, 0.0, gt.ego.length, gt.ego.width)
    touching = [
        boxes_overlap(ego_box, Box(tb[0], tb[1], tb[2], o.length, o.width))
        for o, tb in zip(gt.opponents, truth, strict=True)
    ]
    n_t, n_o = len(truth), len(objects)
    cost = np.full((n_t, n_o), 1e9)
    for i, (x, y, *_) in enumerate(truth):
        for j, ob in enumerate(objects):
            d = math.hypot(ob.x - x, ob.y - y)
            if d < st.match_m:
                cost[i, j] = d
    match: dict[int, int] = {}
    if n_t and n_o:
        rows, cols = linear_sum_assignment(cost)
        match = {int(i): int(j) for i, j in zip(rows, cols, strict=True) if cost[i, j] < 1e9}
    for i, (o, tb) in enumerate(zip(gt.opponents, truth, strict=True)):
        h = hist.setdefault(o.id, _OpponentHistory())
        rng = math.hypot(tb[0], tb[1])
        if touching[i]:  # overlapping the ego (the referee's collision): not scored
            tally.touching += 1
            h.run_start, h.last_id = None, None
            continue
        if visible[i]:
            key = tally.band(rng)
            tally.add(tally.total, key)
            if h.run_start is None:
                h.run_start, h.run_matched = t, False
            if i in match:
                tally.add(tally.hit, key)
                ob = objects[match[i]]
                e_psi = wrap_angle(ob.psi - tb[2])
                tally.errors.append(
                    (
                        rng,
                        math.hypot(ob.x - tb[0], ob.y - tb[1]),
                        math.hypot(ob.vx - tb[3], ob.vy - tb[4]),
                        e_psi,
                    )
                )
                if not h.run_matched:
                    tally.births.append(t - h.run_start)
                    h.run_matched = True
        else:
            h.run_start = None
            h.unoccluded_since_match = False
        if i in match:
            tid = objects[match[i]].id
            if h.last_id is not None and tid != h.last_id:
                tally.switches += 1
                tally.switches_unocc += int(h.unoccluded_since_match and visible[i])
            h.last_id, h.unoccluded_since_match = tid, True
    matched_objs = {j for i, j in match.items() if not touching[i]}
    near_touch = {j for i, j in match.items() if touching[i]}
    for j, ob in enumerate(objects):
        if j in near_touch:
            continue
        key = tally.band(math.hypot(ob.x, ob.y))
        tally.add(tally.n_trk, key)
        if j in matched_objs:
            tally.add(tally.tp, key)


class _Driver:
    """The ego's driver: CiLQR on the racing line from ground truth, with a time gap to a car
    ahead in its lane (the harness must not drive through the opponents it scores)."""

    def __init__(self, track: Track, st: EvaluationSettings) -> None:
        from racing.control.loop import ControlLoop, ControlLoopSettings
        from racing.control.reference import LineLike, line_points
        from racing.planning.raceline import RacelineSettings, racing_line
        from racing.vehicle import car_envelope

        E0 = car_envelope()
        rho = (st.line_rho,) * 3
        line = racing_line(track, E0.scaled(rho_e=rho), RacelineSettings(use_nominal=False))
        self.loop = ControlLoop(
            track,
            E0,
            settings=ControlLoopSettings(),
            racing_line=line_points(cast(LineLike, line)),  # frozen fields vs the Protocol
        )
        self.st = st
        self.u = (0.0, 0.0)
        self.t_next = -math.inf

    def command(
        self, t: float, res: VehicleStepResult | None, gt: GroundTruth
    ) -> tuple[float, float]:
        """u = [a_x, δ] at ``t`` [s]; the control loop runs every 1 / control_hz."""
        from racing.control.loop import EgoSample

        if res is not None and t >= self.t_next - 1e-9:
            self.t_next = t + 1.0 / self.st.control_hz
            self.loop.on_state(
                EgoSample(t, res.X, res.Y, res.psi, res.vx, res.vy, res.r, res.a_x, res.a_y)
            )
            cmd, _ = self.loop.step(t)
            self.u = (cmd.a_x, cmd.delta)
        ego = _pose(t, gt)
        a_x = self.u[0]
        for o in gt.opponents:
            x, y, _, vx, _ = _in_body(ego, o)
            if 0.0 < x < 60.0 and abs(y) < o.width + 0.5:
                a_gap = (x - o.length - self.st.gap_s * ego.vx) + 2.0 * (vx - ego.vx)
                a_x = min(a_x, max(a_gap, -20.0))
        return a_x, self.u[1]


def _run_seed(
    seed: int,
    track: Track,
    st: EvaluationSettings,
    perception_settings: PerceptionSettings,
    tally: _Tally,
    progress: Progress | None,
    done_s: float,
) -> tuple[float, bool, FrameSnapshot | None]:
    """One scenario; returns the simulated seconds driven, whether the referee ended it, and
    its snapshot sweep."""
    sensors = SensorSettings(lidar=LidarSettings(columns=st.lidar_columns))
    sim_settings = SimSettings(sensors=sensors)
    sim = Simulator(track, sim_settings)
    scenario = generate_scenario(seed, track)
    sim.reset(scenario)
    driver = _Driver(track, st)
    perception = Perception(perception_settings, track)
    lidar = sim_settings.sensors.lidar
    rays = lidar_rays(lidar)
    dt = sim_settings.vehicle.dt
    k_now = round(sim.t / dt)
    truth: dict[int, GroundTruth] = {k_now: sim.ground_truth()}
    hist: dict[int, _OpponentHistory] = {}
    snapshot: FrameSnapshot | None = None
    best = (-1, -math.inf)  # (unoccluded opponents within 50 m, −|t − snapshot_t|)
    total = st.duration_s * len(st.seeds)
    while sim.episode_t < st.duration_s:
        sim.set_command(*driver.command(sim.t, sim.last, truth[k_now]))
        msgs = sim.step()
        k_now = round(sim.t / dt)
        truth[k_now] = sim.ground_truth()
        truth.pop(k_now - round(0.5 / dt), None)
        for _, msg in msgs:  # stamped on arrival: now, sim.t
            if not isinstance(msg, LidarScan | RadarScan):
                continue
            gt = truth[round(msg.t_meas / dt)]
            ego = _pose(msg.t_meas, gt)
            if isinstance(msg, RadarScan):
                tally.radar_ms.append(perception.on_radar(msg, ego).ms)
                continue
            frame = perception.on_lidar(msg, ego)
            t_ep = msg.t_meas - sim.t0
            if t_ep < st.warmup_s:
                continue
            tally.frame_ms.append(frame.ms)
            tally.points.append(int(msg.points.shape[0]))
            tally.latency.append((sim.t - msg.t_meas) * 1e3 + frame.ms)
            objects = perception.objects(msg.t_meas, ego)
            visible = _visible(ego, gt.opponents, lidar, rays, st)
            _score_sweep(msg.t_meas, ego, gt, objects, visible, hist, tally, st)
            tally.sweeps += 1
            n_near = sum(
                v and math.hypot(o.x - ego.x, o.y - ego.y) < 50.0
                for o, v in zip(gt.opponents, visible, strict=True)
            )
            key = (n_near, -abs(t_ep - st.snapshot_t))
            if key > best:
                best = key
                truth_b = [(*_in_body(ego, o)[:3], o.length, o.width) for o in gt.opponents]
                snapshot = FrameSnapshot(seed, n_near, frame, objects, truth_b)
            if progress is not None:
                progress(done_s + t_ep, total)
    return sim.episode_t, sim.done and sim.status.value != "success", snapshot


def _rms(a: FloatArray) -> float:
    return float(np.sqrt(np.mean(a**2))) if a.size else math.nan


def _pct(a: list[float], q: float) -> float:
    return float(np.percentile(a, q)) if a else math.nan


def evaluate(
    settings: EvaluationSettings | None = None,
    perception: PerceptionSettings | None = None,
    *,
    progress: Progress | None = None,
) -> EvaluationResult:
    """Run the scenarios of ``settings`` through the pipeline configured by ``perception``
    and score it (module docstring). ``progress(done_s, total_s)`` is called every sweep."""
    st = settings or EvaluationSettings()
    ps = perception or PerceptionSettings()
    track = load_track(st.track)
    tally = _Tally(st.bands)
    sim_s, early = 0.0, 0
    snapshot: FrameSnapshot | None = None
    for i, seed in enumerate(st.seeds):
        t_ep, ended, snap = _run_seed(seed, track, st, ps, tally, progress, i * st.duration_s)
        sim_s += max(0.0, t_ep - st.warmup_s)
        early += int(ended)
        if snap is not None and (snapshot is None or snap.n_near > snapshot.n_near):
            snapshot = snap
    err = np.asarray(tally.errors, dtype=np.float64).reshape(-1, 4)
    names = [_band_name(b) for b in st.bands]

    def ratio(a: dict[str, int], b: dict[str, int], k: str) -> float:
        return a.get(k, 0) / b[k] if b.get(k, 0) else math.nan

    near = err[:, 0] < 50.0
    return EvaluationResult(
        settings=st,
        sim_s=sim_s,
        sweeps=tally.sweeps,
        recall={k: ratio(tally.hit, tally.total, k) for k in names},
        precision={k: ratio(tally.tp, tally.n_trk, k) for k in names},
        counts={k: tally.total.get(k, 0) for k in names},
        pos_rmse_m=_rms(err[:, 1]),
        pos_rmse_0_50_m=_rms(err[near, 1]),
        vel_rmse_mps=_rms(err[:, 2]),
        heading_rmse_deg=math.degrees(_rms(err[:, 3])),
        id_switches=tally.switches,
        id_switches_unoccluded=tally.switches_unocc,
        latency_ms=float(np.mean(tally.latency)) if tally.latency else math.nan,
        birth_latency_s=float(np.mean(tally.births)) if tally.births else math.nan,
        frame_p50_ms=_pct(tally.frame_ms, 50),
        frame_p95_ms=_pct(tally.frame_ms, 95),
        radar_p95_ms=_pct(tally.radar_ms, 95),
        points_per_sweep=float(np.mean(tally.points)) if tally.points else math.nan,
        referee_events=early,
        touching_sweeps=tally.touching,
        errors=err,
        snapshot=snapshot,
    )


# ---- pictures and command line ---------------------------------------------------------------
def _rect(x: float, y: float, psi: float, length: float, width: float) -> FloatArray:
    c, s = math.cos(psi), math.sin(psi)
    corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1], [1, 1]]) * [0.5 * length, 0.5 * width]
    return np.column_stack(
        (x + c * corners[:, 0] - s * corners[:, 1], y + s * corners[:, 0] + c * corners[:, 1])
    )


def _draw_sweep(ax: Any, snap: FrameSnapshot, *, legend: bool) -> None:
    """Points (ground, clusters), LiDAR boxes, tracks and the truth on matplotlib axes."""
    fr = snap.frame
    g = fr.ground
    ax.scatter(fr.points[g, 0], fr.points[g, 1], s=0.2, c="0.8", label="ground")
    ng = ~g & (fr.labels < 0)
    ax.scatter(fr.points[ng, 0], fr.points[ng, 1], s=2, c="k", label="non-ground, no cluster")
    cl = fr.labels >= 0
    ax.scatter(
        fr.points[cl, 0],
        fr.points[cl, 1],
        s=3,
        c=fr.labels[cl] % 10,
        cmap="tab10",
        label="clusters",
    )
    for k, (x, y, psi, length, width) in enumerate(snap.truth):
        r = _rect(x, y, psi, length, width)
        ax.plot(r[:, 0], r[:, 1], "g-", lw=1.5, label="truth" if k == 0 else None)
    for k, b in enumerate(fr.boxes):
        r = _rect(b.x, b.y, b.psi, b.length, b.width)
        ax.plot(r[:, 0], r[:, 1], "b--", lw=1.2, label="LiDAR box" if k == 0 else None)
    for k, ob in enumerate(snap.objects):
        r = _rect(ob.x, ob.y, ob.psi, ob.length, ob.width)
        ax.plot(r[:, 0], r[:, 1], "r-", lw=1.0, label="track" if k == 0 else None)
        label = f"#{ob.id} {math.hypot(ob.vx, ob.vy):.1f} m/s"
        ax.annotate(label, (ob.x, ob.y + 1.5), color="r", fontsize=8, clip_on=True)
    ax.plot(*_rect(0.0, 0.0, 0.0, 5.0, 1.9).T, "k-", lw=1.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x body [m]")
    ax.set_ylabel("y body [m]")
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(loc="upper left", fontsize=8, markerscale=4)


def plot(result: EvaluationResult, out_dir: Path) -> list[Path]:
    """Top view of the snapshot sweep and the errors against range → PNGs in ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    snap = result.snapshot
    if snap is not None:
        fr = snap.frame
        fig, (ax, az) = plt.subplots(1, 2, figsize=(14, 6.5), width_ratios=(1.6, 1.0))
        near = min(fr.boxes, key=lambda b: math.hypot(b.x, b.y), default=None)
        for a, zoom in ((ax, False), (az, True)):
            _draw_sweep(a, snap, legend=not zoom)
            if zoom and near is not None:
                a.set_xlim(near.x - 9.0, near.x + 9.0)
                a.set_ylim(near.y - 6.0, near.y + 6.0)
                a.set_title("the nearest car: points, box, track")
            else:
                a.set_xlim(-60, 100)
                a.set_ylim(-40, 40)
                a.set_title(f"one LiDAR sweep (seed {snap.seed}, t = {fr.t:.1f} s)")
        p = out_dir / "perception_frame.png"
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    e = result.errors
    fig, axs = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    for a, col, name in zip(
        axs, (1, 2, 3), ("position [m]", "velocity [m/s]", "heading [deg]"), strict=True
    ):
        v = np.abs(e[:, col]) if col < 3 else np.degrees(np.abs(e[:, col]))
        a.plot(e[:, 0], v, ".", ms=1.5, alpha=0.5)
        edges = np.arange(0.0, 130.0, 10.0)
        idx = np.digitize(e[:, 0], edges)
        rms = [
            np.sqrt(np.mean(v[idx == i] ** 2)) if (idx == i).any() else np.nan
            for i in range(1, edges.size)
        ]
        a.stairs(rms, edges, color="crimson", lw=1.5, label="RMS per 10 m")
        a.set_ylabel(f"|error| {name}")
        a.grid(alpha=0.3)
    axs[0].legend()
    axs[0].set_title("tracking errors of matched unoccluded opponents against range")
    axs[-1].set_xlabel("range [m]")
    p = out_dir / "perception_errors.png"
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


@dataclass(frozen=True)
class PerceptionBenchSettings(PlotReportSettings):
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)  # scenarios
    duration: float = 20.0  # [s] per scenario
    track: str = DEFAULT_TRACK  # circuit name or track file
    lidar_columns: int = 1024  # LiDAR azimuth steps (1280: ~30k points)

    def __post_init__(self) -> None:
        if not self.duration > 0 or self.lidar_columns < 1:
            raise ValueError(
                f"--duration must be > 0 and --lidar-columns >= 1, "
                f"not {self.duration}, {self.lidar_columns}"
            )


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, PerceptionBenchSettings)


def _bar(done: float, total: float) -> None:
    progress_bar(done, total, f"{done:6.1f} / {total:.0f} s simulated")


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(PerceptionBenchSettings, args)
    wall0 = time.perf_counter()
    evaluation = EvaluationSettings(
        seeds=st.seeds, duration_s=st.duration, track=st.track, lidar_columns=st.lidar_columns
    )
    res = evaluate(evaluation, progress=_bar)
    print()
    flat = res.to_flat()
    flat["wall_s"] = time.perf_counter() - wall0
    table = format_table(["metric", "value"], [[k, v] for k, v in flat.items()])
    print(table)
    if st.json:
        write_json(st.json, flat)
    if st.plots:
        for path in plot(res, st.plots):
            print(f"wrote {path}")
    if st.doc:
        seeds = " ".join(str(s) for s in st.seeds)
        update_doc_section(
            st.doc,
            f"perception_{st.lidar_columns}",
            f"{table}\n\nCommand: `limitrace bench perception --seeds {seeds} "
            f"--duration {st.duration:g} --lidar-columns {st.lidar_columns}`",
        )
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
