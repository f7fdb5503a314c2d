"""The opponent-perception pipeline (S2.5): LiDAR and radar clouds in, tracked opponents out.

    from racing.perception import EgoPose, Perception, PerceptionSettings

    perception = Perception(PerceptionSettings(), track)  # track may also be set later
    perception.on_lidar(scan, ego_at_scan)      # LidarScan + the ego pose at scan.t_meas
    perception.on_radar(scan, ego_at_scan)      # RadarScan + the ego pose at scan.t_meas
    objs = perception.objects(t, ego_now)       # list[schemas.TrackedObject] at time t

LiDAR: sensor → body frame (the mount), self-returns dropped, ground removal
(:mod:`.ground`), the region of interest (with a track: its surface grown by
``roi_margin_m``; returns off it — barriers, trees, stands — cannot be opponents and would
cost time), spherical-voxel clusters (:mod:`.clustering`), merge, reject and box
(:mod:`.boxes`), world frame, EKF update (:mod:`.tracker`). The heading prior that resolves
partial views is the track direction at the cluster (``Track`` given) or the ego's heading.

Radar: the same frame change, region of interest, clustering (radar thresholds) and
merging. Ground and clutter are static, so instead of the elevation model a return is kept
when its Doppler differs by more than ``v_static_mps`` from the Doppler a static point has,
``v_r,static = −uᵀ v_s`` (``u`` the horizontal line of sight, ``v_s`` the sensor's velocity
from the ego's ``vx, vy, r`` and the mount lever arm). A cluster's measurement is its
centroid, the mean of ``v_r − v_r,static`` (the radial velocity over ground) and the mean
of the returns' line-of-sight unit vectors.

Every input is processed at its own ``t_meas`` with the ego pose the caller gives for that
time (ground truth in the evaluation, the localizer's estimate in the fleet); the tracker
handles the out-of-order arrival. Outputs: vehicle frame (``x, y, psi, vx, vy`` relative
to the ego pose passed to :meth:`Perception.objects`, velocity over ground) and Frenet
(``s, l, ds`` wrapped to (−L/2, L/2], ``dl``, ``dv`` = opponent minus ego speed along the
track), with the (5, 5) covariance of x, y, vx, vy, psi.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from racing.geometry import wrap_angle
from racing.track import Track
from schemas import EgoState, LidarScan, RadarScan, TrackedObject

from .boxes import Box, BoxSettings, boxes_from_clusters, merge_clusters
from .clustering import LIDAR_CLUSTERS, RADAR_CLUSTERS, ClusterSettings, cluster_points
from .ground import GroundSettings, remove_ground, sensor_to_body
from .tracker import LidarDetection, RadarDetection, Tracker, TrackerSettings

__all__ = [
    "EgoPose",
    "LidarFrame",
    "Perception",
    "PerceptionSettings",
    "RadarFilterSettings",
    "RadarFrame",
    "TrackRegion",
]

FloatArray = NDArray[np.float64]


class EgoPose(NamedTuple):
    """The ego state the pipeline needs, world frame / body velocities (docs/conventions.md)."""

    t: float  # [s] time the pose holds at
    x: float  # [m] CG, world frame
    y: float  # [m]
    psi: float  # [rad] heading
    vx: float  # [m/s] body frame
    vy: float  # [m/s]
    r: float  # [rad/s] yaw rate
    s: float = 0.0  # [m] Frenet progress (a hint for the projections)

    @classmethod
    def from_state(cls, msg: EgoState) -> EgoPose:
        """From the localizer's :class:`schemas.EgoState` (its header stamp is ``t``)."""
        return cls(msg.header.stamp, msg.x, msg.y, msg.psi, msg.vx, msg.vy, msg.r, msg.s)

    @classmethod
    def between(cls, a: EgoPose, b: EgoPose, t: float) -> EgoPose:
        """The pose at ``t`` [s], ``a.t ≤ t ≤ b.t``, linear in every field (ψ along the
        shorter arc): a scan stamped between two estimates is placed at its own instant."""
        span = b.t - a.t
        w = 0.0 if span <= 0.0 else min(max((t - a.t) / span, 0.0), 1.0)

        def mix(u: float, v: float) -> float:
            return u + w * (v - u)

        psi = a.psi + w * wrap_angle(b.psi - a.psi)
        return cls(
            t, mix(a.x, b.x), mix(a.y, b.y), psi,
            mix(a.vx, b.vx), mix(a.vy, b.vy), mix(a.r, b.r), mix(a.s, b.s),
        )  # fmt: skip

    def to_world(self, xb: FloatArray, yb: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Body-frame points (any shape) [m] → world frame."""
        c, s = math.cos(self.psi), math.sin(self.psi)
        return self.x + c * xb - s * yb, self.y + s * xb + c * yb


@dataclass(frozen=True)
class RadarFilterSettings:
    """Static-clutter removal and cluster checks of the radar branch."""

    v_static_mps: float = 1.5  # [m/s] |v_r − v_r,static| below this: a static return
    range_min: float = 1.0  # [m] closer returns are dropped
    extent_max: float = 7.0  # [m] a cluster spread wider than this is not one car


@dataclass(frozen=True)
class PerceptionSettings:
    """One settings object per stage (STYLE 3)."""

    ground: GroundSettings = field(default_factory=GroundSettings)  # elevation model, S2.5
    lidar_clusters: ClusterSettings = LIDAR_CLUSTERS  # LiDAR spherical voxels
    radar_clusters: ClusterSettings = RADAR_CLUSTERS  # radar spherical voxels
    boxes: BoxSettings = field(default_factory=BoxSettings)  # merge, reject, box
    radar: RadarFilterSettings = field(default_factory=RadarFilterSettings)  # clutter
    tracker: TrackerSettings = field(default_factory=TrackerSettings)  # EKF and lifecycle
    ego_length: float = 5.4  # [m] returns inside this box around the CG are the ego's own
    ego_width: float = 2.2  # [m]
    roi_margin_m: float | None = 3.0  # [m] with a track, returns farther than this beyond
    # its edges are not opponents (barriers, trees, stands); None: no region of interest
    roi_cell_m: float = 1.0  # [m] cell of the region-of-interest grid
    publish_tentative: bool = False  # also output tracks not yet confirmed
    sources_window_s: float = 0.15  # [s] `sources`: modalities that updated within this


class LidarFrame(NamedTuple):
    """What one LiDAR sweep produced (diagnostics and plots)."""

    t: float  # [s] t_meas
    points: FloatArray  # (N, 3) body-frame points
    ground: NDArray[np.bool_]  # (N,) ground mask
    labels: NDArray[np.int64]  # (N,) cluster label after merging, −1 none (ground, off-ROI)
    boxes: list[Box]  # accepted boxes, body frame
    pairs: list[tuple[int, int]]  # (track id, box index) updates
    ms: float  # [ms] processing time of the sweep


class RadarFrame(NamedTuple):
    """What one radar frame produced."""

    t: float  # [s]
    points: FloatArray  # (N, 3) body-frame points
    moving: NDArray[np.bool_]  # (N,) kept by the static-Doppler test
    detections: list[RadarDetection]  # world frame
    pairs: list[tuple[int, int]]
    ms: float  # [ms]


class TrackRegion:
    """The track surface grown by ``margin`` [m] as a boolean world-frame grid of ``cell``
    [m] (one lookup per point): the region of interest where opponents can be."""

    def __init__(self, track: Track, margin: float, cell: float) -> None:
        step = 0.5 * cell
        s = np.arange(0.0, track.L, step)
        smp = track.interp(s)
        l_max = float(np.max(np.maximum(smp.w_left, smp.w_right))) + margin
        lat = np.arange(-l_max, l_max + step, step)
        inside = (lat[None, :] <= smp.w_left[:, None] + margin) & (
            lat[None, :] >= -smp.w_right[:, None] - margin
        )
        ss, ll = np.broadcast_arrays(s[:, None], lat[None, :])
        pose = track.to_cartesian(ss[inside], ll[inside])
        self.cell = cell
        self.origin = np.array([pose.x.min() - cell, pose.y.min() - cell])
        ij = ((np.column_stack((pose.x, pose.y)) - self.origin) / cell).astype(np.int64)
        self.mask = np.zeros(tuple(ij.max(axis=0) + 2), dtype=bool)
        self.mask[ij[:, 0], ij[:, 1]] = True

    def contains(self, x: FloatArray, y: FloatArray) -> NDArray[np.bool_]:
        """Whether world points (any shape) [m] lie in the region."""
        i = np.floor((x - self.origin[0]) / self.cell).astype(np.int64)
        j = np.floor((y - self.origin[1]) / self.cell).astype(np.int64)
        ok = (i >= 0) & (j >= 0) & (i < self.mask.shape[0]) & (j < self.mask.shape[1])
        out = np.zeros(np.shape(x), dtype=bool)
        out[ok] = self.mask[i[ok], j[ok]]
        return out


class Perception:
    """LiDAR + radar opponent perception and tracking (S2.5) for one ego car."""

    def __init__(self, settings: PerceptionSettings | None = None, track: Track | None = None):
        self.settings = settings or PerceptionSettings()
        self.tracker = Tracker(self.settings.tracker)
        self.last_lidar: LidarFrame | None = None
        self.last_radar: RadarFrame | None = None
        self._s_hint: dict[int, float] = {}
        self.region: TrackRegion | None = None
        self._track: Track | None = None
        self.track = track

    @property
    def track(self) -> Track | None:
        """The circuit (Frenet outputs, heading prior, turn rate, region of interest)."""
        return self._track

    @track.setter
    def track(self, track: Track | None) -> None:
        """Set or change the circuit: everything that depends on it follows (the tracks are
        kept; their Frenet hints are not)."""
        st = self.settings
        self._track = track
        self.tracker.turn_rate = self._turn_rate if track is not None else None
        self.region = (
            TrackRegion(track, st.roi_margin_m, st.roi_cell_m)
            if track is not None and st.roi_margin_m is not None
            else None
        )
        self._s_hint.clear()

    def reset(self) -> None:
        """Forget all tracks (an episode reset)."""
        self.tracker.reset()
        self._s_hint.clear()

    # ---- inputs --------------------------------------------------------------------------
    def _body_points(self, pts: NDArray[np.floating], mount: FloatArray) -> FloatArray:
        st = self.settings
        p = sensor_to_body(pts, mount)
        own = (np.abs(p[:, 0]) < 0.5 * st.ego_length) & (np.abs(p[:, 1]) < 0.5 * st.ego_width)
        return p[~own]

    def _in_region(self, ego: EgoPose, p: FloatArray) -> NDArray[np.bool_]:
        """(N,) whether body-frame points ``p`` (N, ≥2) lie in the track's region."""
        if self.region is None:
            return np.ones(p.shape[0], dtype=bool)
        return self.region.contains(*ego.to_world(p[:, 0], p[:, 1]))

    def _turn_rate(self, x: FloatArray) -> float:
        """ω [rad/s] of a car with state x (5,) following the track: the curvature of the
        line at its offset, ``κ / (1 − κ l)``, times its speed along the track."""
        assert self.track is not None
        fp = self.track.to_frenet_point(float(x[0]), float(x[1]))
        tp = self.track.sample_point(fp.s)
        kappa = tp.kappa / max(1.0 - tp.kappa * fp.l, 0.2)
        return kappa * (math.cos(tp.psi) * float(x[2]) + math.sin(tp.psi) * float(x[3]))

    def _heading_prior(self, ego: EgoPose, xb: float, yb: float) -> float:
        """Prior heading [rad] of a car at body (xb, yb): the track direction there."""
        if self.track is None:
            return 0.0
        xw, yw = ego.to_world(np.array(xb), np.array(yb))
        fp = self.track.to_frenet_point(float(xw), float(yw), ego.s + xb)
        return wrap_angle(self.track.sample_point(fp.s).psi - ego.psi)

    def on_lidar(self, scan: LidarScan, ego: EgoPose) -> LidarFrame:
        """Process one sweep measured at ``scan.t_meas``; ``ego`` is the pose at that time."""
        st = self.settings
        t0 = time.perf_counter()
        mount = np.asarray(scan.mount, dtype=np.float64)
        p = self._body_points(scan.points, mount)
        sensor_xy = (float(mount[0]), float(mount[1]))
        gm = remove_ground(p, st.ground, origin=sensor_xy)
        idx = np.flatnonzero(~gm.ground)
        idx = idx[self._in_region(ego, p[idx])]
        q = p[idx]
        lab = cluster_points(q, st.lidar_clusters, origin=mount[:3])

        def prior(x: float, y: float) -> float:
            return self._heading_prior(ego, x, y)

        lab = merge_clusters(q, lab, st.boxes, psi_prior=prior)
        boxes = boxes_from_clusters(
            q, lab, gm.z_ground[idx], st.boxes, sensor_xy=sensor_xy, psi_prior=prior
        )
        dets = []
        for b in boxes:
            xw, yw = ego.to_world(np.array(b.x), np.array(b.y))
            dets.append(
                LidarDetection(
                    x=float(xw),
                    y=float(yw),
                    psi=wrap_angle(b.psi + ego.psi),
                    length=b.length,
                    width=b.width,
                    length_seen=b.length_seen,
                    width_seen=b.width_seen,
                    range_m=math.hypot(b.x - sensor_xy[0], b.y - sensor_xy[1]),
                    n_points=b.n_points,
                )
            )
        pairs = self.tracker.update_lidar(scan.t_meas, dets, v_birth=math.hypot(ego.vx, ego.vy))
        labels = np.full(p.shape[0], -1, dtype=np.int64)
        labels[idx] = lab
        ms = (time.perf_counter() - t0) * 1e3
        self.last_lidar = LidarFrame(scan.t_meas, p, gm.ground, labels, boxes, pairs, ms)
        return self.last_lidar

    def on_radar(self, scan: RadarScan, ego: EgoPose) -> RadarFrame:
        """Process one radar frame measured at ``scan.t_meas``; ``ego`` the pose then."""
        st = self.settings
        t0 = time.perf_counter()
        mount = np.asarray(scan.mount, dtype=np.float64)
        pts = np.asarray(scan.points, dtype=np.float64).reshape(-1, 5)
        p = sensor_to_body(pts, mount)
        # expected Doppler of a static point: −uᵀ v_s, v_s the sensor's velocity (body frame)
        v_s = np.array([ego.vx - ego.r * mount[1], ego.vy + ego.r * mount[0]])
        los = p[:, :2] - mount[:2]
        rng = np.hypot(los[:, 0], los[:, 1])
        u = los / np.maximum(rng, 1e-6)[:, None]
        v_over_ground = pts[:, 3] + u @ v_s
        moving = (np.abs(v_over_ground) > st.radar.v_static_mps) & (rng > st.radar.range_min)
        moving &= self._in_region(ego, p)
        idx = np.flatnonzero(moving)
        lab = cluster_points(p[idx], st.radar_clusters, origin=mount[:3])
        lab = merge_clusters(p[idx], lab, st.boxes)
        sx, sy = ego.to_world(np.array(mount[0]), np.array(mount[1]))
        ce, se = math.cos(ego.psi), math.sin(ego.psi)
        dets = []
        for c in range(int(lab.max()) + 1 if lab.size else 0):
            m = idx[lab == c]
            xy = p[m, :2]
            if np.ptp(xy, axis=0).max() > st.radar.extent_max:
                continue
            cx, cy = xy.mean(axis=0)
            xw, yw = ego.to_world(np.array(cx), np.array(cy))
            ub = u[m].mean(axis=0)
            dets.append(
                RadarDetection(
                    x=float(xw),
                    y=float(yw),
                    v_r=float(v_over_ground[m].mean()),
                    u_x=float(ce * ub[0] - se * ub[1]),
                    u_y=float(se * ub[0] + ce * ub[1]),
                    sensor_x=float(sx),
                    sensor_y=float(sy),
                    n_points=int(m.size),
                )
            )
        pairs = self.tracker.update_radar(scan.t_meas, dets)
        ms = (time.perf_counter() - t0) * 1e3
        self.last_radar = RadarFrame(scan.t_meas, p, moving, dets, pairs, ms)
        return self.last_radar

    # ---- output --------------------------------------------------------------------------
    def objects(self, t: float, ego: EgoPose) -> list[TrackedObject]:
        """The tracks predicted to ``t`` [s], relative to ``ego`` (its pose at ``t``)."""
        st = self.settings
        c, s = math.cos(ego.psi), math.sin(ego.psi)
        Rt = np.array([[c, s], [-s, c]])  # world → body
        J = np.eye(5)
        J[:2, :2] = J[2:4, 2:4] = Rt
        tr_ = self.track
        ego_fp = tr_.to_frenet_point(ego.x, ego.y, ego.s) if tr_ is not None else None
        v_ego_w = np.array([c * ego.vx - s * ego.vy, s * ego.vx + c * ego.vy])
        out = []
        live = set()
        for trk in self.tracker.tracks:
            if not (trk.confirmed or st.publish_tentative):
                continue
            x, P = self.tracker.predicted(trk, t)
            d = Rt @ (x[:2] - np.array([ego.x, ego.y]))
            v = Rt @ x[2:4]
            s_o = l_o = ds = dl = 0.0
            if tr_ is not None and ego_fp is not None:
                hint = self._s_hint.get(trk.id, ego.s + float(d[0]))
                fp = tr_.to_frenet_point(float(x[0]), float(x[1]), hint)
                self._s_hint[trk.id] = fp.s
                live.add(trk.id)
                s_o, l_o = fp.s, fp.l
                L = tr_.L
                ds = (s_o - ego_fp.s) % L
                ds = ds - L if ds > 0.5 * L else ds
                dl = l_o - ego_fp.l
                psi_o, psi_e = tr_.sample_point(s_o).psi, tr_.sample_point(ego_fp.s).psi
                t_o = np.array([math.cos(psi_o), math.sin(psi_o)])
                t_e = np.array([math.cos(psi_e), math.sin(psi_e)])
                dv = float(x[2:4] @ t_o - v_ego_w @ t_e)
            else:
                dv = float(v[0] - ego.vx)
            out.append(
                TrackedObject(
                    id=trk.id,
                    x=float(d[0]),
                    y=float(d[1]),
                    psi=wrap_angle(float(x[4]) - ego.psi),
                    vx=float(v[0]),
                    vy=float(v[1]),
                    length=trk.length,
                    width=trk.width,
                    s=s_o,
                    l=l_o,
                    ds=ds,
                    dl=dl,
                    dv=dv,
                    cov=J @ P @ J.T,
                    confirmed=trk.confirmed,
                    age=t - trk.t_birth,
                    sources=sorted(
                        m for m, tm in trk.t_source.items() if t - tm <= st.sources_window_s
                    ),
                )
            )
        self._s_hint = {k: v for k, v in self._s_hint.items() if k in live}
        return out
