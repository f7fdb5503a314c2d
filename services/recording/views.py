"""What a person looks at, in Foxglove's well-known schemas (docs/recording.md).

:class:`FoxgloveViews` turns bus samples into channels Foxglove reads without an extension:

- ``/foxglove/track``: ``foxglove.SceneUpdate``, centreline and edges (from ``sim/track``);
- ``/foxglove/cars``: ``foxglove.SceneUpdate``, a box per car, the ego blue, and
  ``/foxglove/tf``: ``foxglove.FrameTransform`` ``map`` → ``ego`` (``sim/ground_truth``);
- ``/foxglove/ego_estimate``: ``foxglove.PoseInFrame`` in ``map`` (``state/ego``);
- ``/foxglove/candidates``: ``foxglove.SceneUpdate``, the 36 candidates coloured by score,
  red to green, rejected ones grey (``plan/candidates``);
- ``/foxglove/trajectory``: ``foxglove.SceneUpdate``, the selected trajectory
  (``plan/trajectory``);
- ``/foxglove/lidar``: ``foxglove.PointCloud`` in ``ego``, x, y, z and intensity as float32
  (``sensors/lidar``);
- ``/foxglove/safety_mode`` and ``/foxglove/envelope``: JSON with the ``SafetyMode`` and
  ``Envelope`` JSON Schemas (``safety/mode``, ``wm/envelope``).

The same views serve a recording (:class:`~.files.RecordingWriter`'s context) and the live
WebSocket server of ``limitrace foxglove``: a channel is created in the context it is given.
A sample is decoded only when its view has a sink (a file or a connected client).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from schemas import (
    Candidates,
    DecodeError,
    EgoState,
    Envelope,
    GroundTruth,
    LidarScan,
    Message,
    SafetyMode,
    TrackGeometry,
    Trajectory,
    decode,
    json_schema,
)

from .files import relative_topic

__all__ = ["VIEW_TOPICS", "FoxgloveViews", "score_colours"]

log = logging.getLogger("limitrace.recording")

CANDIDATE_POINTS = 10  # [-] vertices drawn per candidate (of its H + 1 points), end included

#: wire topic → the views made from it
VIEW_TOPICS: dict[str, tuple[str, ...]] = {
    "sim/ground_truth": ("/foxglove/cars", "/foxglove/tf"),
    "state/ego": ("/foxglove/ego_estimate",),
    "plan/candidates": ("/foxglove/candidates",),
    "plan/trajectory": ("/foxglove/trajectory",),
    "sensors/lidar": ("/foxglove/lidar",),
    "safety/mode": ("/foxglove/safety_mode",),
    "wm/envelope": ("/foxglove/envelope",),
}


def score_colours(score: np.ndarray, rejected: np.ndarray) -> np.ndarray:
    """(K, 4) RGBA per candidate: the admissible ones from red (worst) to green (best) by
    score, the rejected ones translucent grey."""
    k = score.shape[0]
    out = np.tile(np.array([0.55, 0.55, 0.55, 0.35]), (k, 1))
    ok = ~rejected.astype(bool) & np.isfinite(score)
    if ok.any():
        lo, hi = float(score[ok].min()), float(score[ok].max())
        q = (score[ok] - lo) / (hi - lo) if hi > lo else np.ones(int(ok.sum()))
        out[ok] = np.column_stack((1.0 - q, q, np.full_like(q, 0.15), np.full_like(q, 0.9)))
    return out


def _stamp(t_s: float) -> Any:
    from foxglove.messages import Timestamp

    t = max(t_s, 0.0)
    sec = math.floor(t)
    return Timestamp(sec=sec, nsec=min(round((t - sec) * 1e9), 999_999_999))


def _yaw(psi: float) -> Any:
    from foxglove.messages import Quaternion

    return Quaternion(x=0.0, y=0.0, z=math.sin(psi / 2.0), w=math.cos(psi / 2.0))


def _pose(x: float, y: float, z: float, psi: float) -> Any:
    from foxglove.messages import Pose, Vector3

    return Pose(position=Vector3(x=x, y=y, z=z), orientation=_yaw(psi))


def _line(xy: np.ndarray, rgba: tuple[float, ...], width: float, z: float = 0.05) -> Any:
    from foxglove.messages import Color, LinePrimitive, LinePrimitiveLineType, Point3

    return LinePrimitive(
        type=LinePrimitiveLineType.LineStrip,
        thickness=width,
        points=[Point3(x=float(p[0]), y=float(p[1]), z=z) for p in xy],
        color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
    )


class FoxgloveViews:
    """Makes the views of bus samples into the channels of one foxglove Context."""

    def __init__(self, context: Any, *, max_hz: dict[str, float] | None = None) -> None:
        """``max_hz``: wire topic → the most views per second made from it (by arrival
        time; the recorder caps the LiDAR view, which would double the file's size)."""
        import foxglove.channels as fc

        self.context = context
        self._min_gap_ns = {k: round(1e9 / hz) for k, hz in (max_hz or {}).items() if hz > 0}
        self._last_ns: dict[str, int] = {}
        self.track: TrackGeometry | None = None
        self.errors = 0
        self._track_asked = -math.inf
        self._scene = {
            name: fc.SceneUpdateChannel(name, context=context)
            for name in (
                "/foxglove/track",
                "/foxglove/cars",
                "/foxglove/candidates",
                "/foxglove/trajectory",
            )
        }
        self._tf = fc.FrameTransformChannel("/foxglove/tf", context=context)
        self._pose = fc.PoseInFrameChannel("/foxglove/ego_estimate", context=context)
        self._lidar = fc.PointCloudChannel("/foxglove/lidar", context=context)
        self._json = {
            "/foxglove/safety_mode": self._json_channel("/foxglove/safety_mode", SafetyMode),
            "/foxglove/envelope": self._json_channel("/foxglove/envelope", Envelope),
        }
        scene = self._scene
        self._handlers: dict[str, tuple[type[Message], Callable[[Any, int], None], list[Any]]] = {
            "sim/ground_truth": (GroundTruth, self._truth, [scene["/foxglove/cars"], self._tf]),
            "state/ego": (EgoState, self._estimate, [self._pose]),
            "plan/candidates": (Candidates, self._candidates, [scene["/foxglove/candidates"]]),
            "plan/trajectory": (Trajectory, self._trajectory, [scene["/foxglove/trajectory"]]),
            "sensors/lidar": (LidarScan, self._points, [self._lidar]),
        }
        for wire, name, cls in (
            ("safety/mode", "/foxglove/safety_mode", SafetyMode),
            ("wm/envelope", "/foxglove/envelope", Envelope),
        ):
            self._handlers[wire] = (cls, self._as_json(name), [self._json[name]])

    def _json_channel(self, name: str, cls: type[Message]) -> Any:
        import foxglove

        doc = json_schema(cls)
        doc["title"] = cls.SCHEMA_NAME
        return foxglove.Channel(name, schema=doc, context=self.context)

    # ---- input --------------------------------------------------------------------------
    def sample(self, key_expr: str, payload: bytes, t_ns: int) -> None:
        """One bus sample: its views, if it has any and anyone takes them."""
        parts = relative_topic(key_expr)
        name = parts[1] if parts else ""
        entry = self._handlers.get(name)
        if entry is None:
            return
        cls, handler, channels = entry
        if not any(ch.has_sinks() for ch in channels):
            return
        gap = self._min_gap_ns.get(name)
        if gap is not None:
            last = self._last_ns.get(name)
            if last is not None and 0 <= t_ns - last < gap:
                return
            self._last_ns[name] = t_ns
        try:
            msg = decode(payload, cls)
        except DecodeError:
            self.errors += 1
            return
        try:
            handler(msg, t_ns)
        except Exception as exc:  # a view must never stop a recording
            self.errors += 1
            log.warning("view of %s failed: %s", key_expr, exc)

    def ensure_track(
        self, ask: Callable[[], Any], now: float, t_ns: int, retry_s: float = 2.0
    ) -> bool:
        """While no track is drawn, at most once per ``retry_s`` of wall ``now`` [s], call
        ``ask()`` (a ``sim/track`` query) and draw the TrackGeometry it returns; True when
        the track was drawn by this call."""
        if self.track is not None or now - self._track_asked < retry_s:
            return False
        self._track_asked = now
        track = ask()
        if not isinstance(track, TrackGeometry):
            return False
        self.set_track(track, t_ns)
        return True

    def set_track(self, track: TrackGeometry, t_ns: int) -> None:
        """The track's centreline and edges (logged again by :meth:`relog_track`)."""
        self.track = track
        self.relog_track(t_ns)

    def relog_track(self, t_ns: int) -> None:
        """Log the track once more (a new file of a rotating recording opens without it)."""
        from foxglove.messages import SceneEntity, SceneUpdate

        g = self.track
        if g is None:
            return
        x, y, psi = np.asarray(g.x), np.asarray(g.y), np.asarray(g.psi)
        nx, ny = -np.sin(psi), np.cos(psi)  # left normal
        step = max(1, x.size // 1500)
        sl = slice(None, None, step)
        centre = np.column_stack((x, y))[sl]
        left = np.column_stack((x + nx * g.w_left, y + ny * g.w_left))[sl]
        right = np.column_stack((x - nx * g.w_right, y - ny * g.w_right))[sl]
        close = lambda a: np.vstack((a, a[:1]))  # noqa: E731 (a closed loop)
        ent = SceneEntity(
            timestamp=_stamp(0.0),
            frame_id="map",
            id="track",
            lines=[
                _line(close(centre), (0.8, 0.8, 0.8, 0.6), 0.15, 0.0),
                _line(close(left), (1.0, 1.0, 1.0, 1.0), 0.3, 0.0),
                _line(close(right), (1.0, 1.0, 1.0, 1.0), 0.3, 0.0),
            ],
        )
        self._scene["/foxglove/track"].log(SceneUpdate(entities=[ent]), log_time=t_ns)

    # ---- views --------------------------------------------------------------------------
    def _truth(self, g: GroundTruth, t_ns: int) -> None:
        from foxglove.messages import (
            Color,
            CubePrimitive,
            FrameTransform,
            SceneEntity,
            SceneUpdate,
            Vector3,
        )

        t = _stamp(g.header.stamp)
        cubes = []
        for i, v in enumerate([g.ego, *g.opponents]):
            rgba = (0.1, 0.45, 1.0, 1.0) if i == 0 else (1.0, 0.55, 0.1, 1.0)
            cubes.append(
                CubePrimitive(
                    pose=_pose(v.x, v.y, 0.5, v.psi),
                    size=Vector3(x=v.length, y=v.width, z=1.0),
                    color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                )
            )
        ent = SceneEntity(timestamp=t, frame_id="map", id="cars", cubes=cubes)
        self._scene["/foxglove/cars"].log(SceneUpdate(entities=[ent]), log_time=t_ns)
        e = g.ego
        self._tf.log(
            FrameTransform(
                timestamp=t,
                parent_frame_id="map",
                child_frame_id="ego",
                translation=Vector3(x=e.x, y=e.y, z=0.0),
                rotation=_yaw(e.psi),
            ),
            log_time=t_ns,
        )

    def _estimate(self, e: EgoState, t_ns: int) -> None:
        from foxglove.messages import PoseInFrame

        self._pose.log(
            PoseInFrame(
                timestamp=_stamp(e.header.stamp), frame_id="map", pose=_pose(e.x, e.y, 0.0, e.psi)
            ),
            log_time=t_ns,
        )

    def _candidates(self, c: Candidates, t_ns: int) -> None:
        from foxglove.messages import SceneEntity, SceneUpdate

        pts = np.asarray(c.points)
        h = pts.shape[1]
        every = max(1, h // CANDIDATE_POINTS)  # a 3 s line needs no 30 vertices to be seen
        idx = np.unique(np.r_[np.arange(0, h, every), h - 1])
        colours = score_colours(np.asarray(c.score, dtype=np.float64), np.asarray(c.rejected))
        lines = [
            _line(pts[k, idx, 1:3], tuple(colours[k]), 0.35 if k == c.selected else 0.12)
            for k in range(pts.shape[0])
        ]
        ent = SceneEntity(
            timestamp=_stamp(c.header.stamp), frame_id="map", id="candidates", lines=lines
        )
        self._scene["/foxglove/candidates"].log(SceneUpdate(entities=[ent]), log_time=t_ns)

    def _trajectory(self, tr: Trajectory, t_ns: int) -> None:
        from foxglove.messages import SceneEntity, SceneUpdate

        rgba = (1.0, 0.2, 0.2, 1.0) if tr.fallback else (0.2, 1.0, 1.0, 1.0)
        ent = SceneEntity(
            timestamp=_stamp(tr.header.stamp),
            frame_id="map",
            id="trajectory",
            lines=[_line(np.asarray(tr.points)[:, 1:3], rgba, 0.4, 0.1)],
        )
        self._scene["/foxglove/trajectory"].log(SceneUpdate(entities=[ent]), log_time=t_ns)

    def _points(self, scan: LidarScan, t_ns: int) -> None:
        from foxglove.messages import PackedElementField, PackedElementFieldNumericType, PointCloud

        pts = np.ascontiguousarray(np.asarray(scan.points, dtype="<f4"))
        mx, my, mz, myaw = (float(v) for v in np.asarray(scan.mount)[:4])
        f32 = PackedElementFieldNumericType.Float32
        self._lidar.log(
            PointCloud(
                timestamp=_stamp(scan.header.stamp),
                frame_id="ego",
                pose=_pose(mx, my, mz, myaw),
                point_stride=16,
                fields=[
                    PackedElementField(name=n, offset=4 * i, type=f32)
                    for i, n in enumerate(("x", "y", "z", "intensity"))
                ],
                data=pts.tobytes(),
            ),
            log_time=t_ns,
        )

    def _as_json(self, name: str) -> Callable[[Any, int], None]:
        channel = self._json[name]

        def log_json(msg: Message, t_ns: int) -> None:
            channel.log(msg.model_dump(mode="json", by_alias=True), log_time=t_ns)

        return log_json
