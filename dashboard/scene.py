"""The 3-D scene (viser): track, racing line, cars, tracked objects, candidates, futures.

World frame as in docs/conventions.md (x, y on the ground, z up). The scene redraws at
``hz`` on its own thread from a :class:`~dashboard.store.Store` snapshot, so node handlers
never wait for it:

- track edges (grey) and the racing line (blue) as line segments, once the track is known;
- the ego car (orange) and the opponents (red, from ``sim/ground_truth``) as boxes at true
  scale (5.0 × 1.9 m by default, the size the simulator reports);
- tracked objects (``state/objects``) as wireframe boxes;
- the K candidates coloured by score (red → green), rejected ones dim grey, the selected one
  thick and white;
- the predicted opponent futures (``opponent_futures`` of ``plan/candidates``) in magenta;
- optionally (a GUI checkbox, off by default) the latest LiDAR sweep (``sensors/lidar``),
  moved into the body frame by its mount and drawn at the car, at most ``LIDAR_MAX_POINTS``
  points coloured by height;
- a camera that follows the car (a GUI checkbox turns that off).

The viser server binds to ``host`` (loopback by default) and offers **no mode control**:
modes change only through the authenticated REST API (``POST /api/safety/mode``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

import numpy as np
import numpy.typing as npt

from racing.perception import sensor_to_body
from racing.track import Track

from .app import SceneInfo
from .store import Snapshot, Store

__all__ = ["Scene"]

log = logging.getLogger("dashboard.scene")

FloatArray = npt.NDArray[np.float64]
CAR_HEIGHT = 1.1  # [m] drawn height of a car box
Z_LINES = 0.05  # [m] lines float a little above the ground
EGO_COLOR = (255, 140, 0)
OPPONENT_COLOR = (220, 40, 40)
OBJECT_COLOR = (255, 230, 0)
SELECTED_COLOR = (255, 255, 255)
REJECTED_COLOR = (90, 90, 90)
FUTURE_COLOR = (230, 0, 230)
LIDAR_MAX_POINTS = 20_000  # [-] points drawn per sweep (evenly strided)


def _yaw_wxyz(psi: float) -> tuple[float, float, float, float]:
    return (math.cos(0.5 * psi), 0.0, 0.0, math.sin(0.5 * psi))


def polyline_segments(xy: FloatArray, *, closed: bool, z: float = Z_LINES) -> FloatArray:
    """(N, 2) points → (M, 2, 3) segments between consecutive points."""
    p = np.column_stack([xy, np.full(len(xy), z)])
    q = np.roll(p, -1, axis=0) if closed else p[1:]
    p = p if closed else p[:-1]
    return np.stack([p, q], axis=1)


def score_colors(score: FloatArray, rejected: npt.NDArray[np.bool_]) -> npt.NDArray[np.uint8]:
    """(K, 3) RGB: red (worst) → green (best) among the kept ones; rejected ones grey."""
    s = np.asarray(score, dtype=np.float64)
    keep = ~np.asarray(rejected, dtype=bool) & np.isfinite(s)
    out = np.tile(np.asarray(REJECTED_COLOR, dtype=np.float64), (len(s), 1))
    if keep.any():
        lo, hi = float(s[keep].min()), float(s[keep].max())
        u = (s[keep] - lo) / (hi - lo) if hi > lo else np.ones(int(keep.sum()))
        out[keep] = np.column_stack([255 * (1 - u), 60 + 195 * u, 40 * np.ones_like(u)])
    return np.clip(out, 0, 255).astype(np.uint8)


def lidar_points(points: npt.ArrayLike, mount: npt.ArrayLike) -> npt.NDArray[np.float32]:
    """(N, ≥3) sensor-frame sweep → (M, 3) body-frame points [m], M ≤ LIDAR_MAX_POINTS."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 3:
        return np.zeros((0, 3), dtype=np.float32)
    p = p[np.isfinite(p[:, :3]).all(axis=1)]
    stride = max(1, -(-len(p) // LIDAR_MAX_POINTS))
    return sensor_to_body(p[::stride, :3], np.asarray(mount, dtype=np.float64)).astype(np.float32)


def height_colors(z: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """(M,) heights [m] → (M, 3) RGB, dark blue at the ground to cyan at 2 m."""
    u = np.clip(np.asarray(z, dtype=np.float64) / 2.0, 0.0, 1.0)[:, None]
    lo, hi = np.array([30.0, 60.0, 160.0]), np.array([120.0, 255.0, 255.0])
    return (lo + u * (hi - lo)).astype(np.uint8)


class Scene:
    """A viser server drawing the store's latest messages at ``hz``."""

    def __init__(
        self,
        store: Store,
        info: SceneInfo,
        *,
        host: str = "127.0.0.1",
        port: int = 8081,
        hz: float = 10.0,
    ) -> None:
        import viser

        self.store = store
        self.info = info
        self.hz = hz
        self.server = viser.ViserServer(host=host, port=port, label="limitrace", verbose=False)
        self.info.port = self.server.get_port()
        self.track: Track | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="scene", daemon=True)
        self._cars: dict[str, Any] = {}
        self._drawn_seq: int | None = None
        s = self.server.scene
        s.set_up_direction("+z")
        s.add_grid("/ground", width=4000.0, height=4000.0, cell_size=50.0, section_size=250.0)
        self.follow = self.server.gui.add_checkbox("Follow the car", initial_value=True)
        self.show_lidar = self.server.gui.add_checkbox("LiDAR points", initial_value=False)
        self._lidar: Any = None
        self._lidar_seq: int | None = None
        self.server.gui.add_markdown(
            "Modes change only through the dashboard's authenticated REST API "
            "(`POST /api/safety/mode`); this view has no mode control."
        )
        self._candidates = s.add_line_segments(
            "/plan/candidates", np.zeros((1, 2, 3)), (0, 0, 0), thickness=0.15, visible=False
        )
        self._selected = s.add_line_segments(
            "/plan/selected", np.zeros((1, 2, 3)), SELECTED_COLOR, thickness=0.5, visible=False
        )
        self._futures = s.add_line_segments(
            "/plan/opponent_futures",
            np.zeros((1, 2, 3)),
            FUTURE_COLOR,
            thickness=0.3,
            visible=False,
        )

    # ---- lifecycle --------------------------------------------------------------------------
    def start(self) -> Scene:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.server.stop()

    def _loop(self) -> None:
        """Redraw on a fixed schedule of ``hz``; a late frame moves the schedule, no burst."""
        period = 1.0 / self.hz
        due = time.monotonic()
        while True:
            due += period
            if self._stop.wait(max(0.0, due - time.monotonic())):
                return
            try:
                self.update()
            except Exception:  # a bad frame must not end the scene
                log.exception("scene update failed")
            due = max(due, time.monotonic() - period)

    # ---- static geometry --------------------------------------------------------------------
    def set_track(self, track: Track, raceline_xy: FloatArray | None) -> None:
        """Draw the track edges and the racing line (called once the track is known)."""
        self.track = track
        s = self.server.scene
        edges = np.concatenate(
            [
                polyline_segments(track.left_edge(), closed=True),
                polyline_segments(track.right_edge(), closed=True),
            ]
        )
        s.add_line_segments("/track/edges", edges, (200, 200, 200), thickness=0.4)
        if raceline_xy is not None and len(raceline_xy) > 1:
            s.add_line_segments(
                "/track/raceline",
                polyline_segments(np.asarray(raceline_xy)[:, :2], closed=True),
                (60, 140, 255),
                thickness=0.3,
            )

    # ---- one frame --------------------------------------------------------------------------
    def update(self) -> None:
        """Redraw the moving parts from the store's snapshot."""
        snap = self.store.snapshot()
        with self.server.atomic():
            self._draw_cars(snap)
            self._draw_objects(snap)
            self._draw_candidates(snap)
            self._draw_lidar(snap)
        self._follow(snap)
        self.info.frames += 1

    def _box(
        self,
        name: str,
        color: tuple[int, int, int],
        dims: tuple[float, float, float],
        *,
        wireframe: bool = False,
    ) -> Any:
        h = self._cars.get(name)
        if h is None:
            h = self.server.scene.add_box(
                name, color=color, dimensions=dims, wireframe=wireframe, cast_shadow=False
            )
            self._cars[name] = h
        return h

    def _drop_missing(self, prefix: str, keep: set[str]) -> None:
        for name in [n for n in self._cars if n.startswith(prefix) and n not in keep]:
            self._cars.pop(name).remove()

    def _draw_cars(self, snap: Snapshot) -> None:
        ego = snap.ego
        truth = snap.truth
        pose = None
        if ego is not None:
            pose = (ego.x, ego.y, ego.psi)
        elif truth is not None:
            pose = (truth.ego.x, truth.ego.y, truth.ego.psi)
        if pose is not None:
            x, y, psi = pose
            dims = (truth.ego.length, truth.ego.width) if truth is not None else (5.0, 1.9)
            h = self._box("/cars/ego", EGO_COLOR, (dims[0], dims[1], CAR_HEIGHT))
            h.position = (x, y, 0.5 * CAR_HEIGHT)
            h.wxyz = _yaw_wxyz(psi)
        keep: set[str] = set()
        for o in truth.opponents if truth is not None else ():
            name = f"/cars/opponents/{o.id}"
            keep.add(name)
            h = self._box(name, OPPONENT_COLOR, (o.length, o.width, CAR_HEIGHT))
            h.position = (o.x, o.y, 0.5 * CAR_HEIGHT)
            h.wxyz = _yaw_wxyz(o.psi)
        self._drop_missing("/cars/opponents/", keep)

    def _draw_objects(self, snap: Snapshot) -> None:
        keep: set[str] = set()
        ego, objs = snap.ego, snap.objects
        if ego is not None and objs is not None:
            c, s = math.cos(ego.psi), math.sin(ego.psi)
            for o in objs.objects:
                name = f"/objects/{o.id}"
                keep.add(name)
                h = self._box(
                    name, OBJECT_COLOR, (o.length, o.width, CAR_HEIGHT + 0.3), wireframe=True
                )
                h.position = (ego.x + c * o.x - s * o.y, ego.y + s * o.x + c * o.y, 0.7)
                h.wxyz = _yaw_wxyz(ego.psi + o.psi)
        self._drop_missing("/objects/", keep)

    def _draw_candidates(self, snap: Snapshot) -> None:
        cand = snap.candidates
        if cand is None or snap.candidates_received == self._drawn_seq:
            return
        self._drawn_seq = snap.candidates_received
        pts = np.asarray(cand.points, dtype=np.float64)
        if pts.ndim != 3 or pts.shape[0] == 0 or pts.shape[1] < 2 or pts.shape[2] < 3:
            self._candidates.visible = self._selected.visible = self._futures.visible = False
            return
        K, H = pts.shape[:2]
        segs = np.concatenate(
            [polyline_segments(pts[k, :, 1:3], closed=False, z=Z_LINES + 0.02) for k in range(K)]
        )
        colors = np.repeat(score_colors(cand.score, cand.rejected), H - 1, axis=0)
        self._candidates.points = segs.astype(np.float32)
        self._candidates.colors = np.repeat(colors[:, None, :], 2, axis=1)
        self._candidates.visible = True
        k = cand.selected
        if 0 <= k < K:
            self._selected.points = polyline_segments(pts[k, :, 1:3], closed=False, z=0.12).astype(
                np.float32
            )
            self._selected.visible = True
        else:
            self._selected.visible = False
        fut = cand.opponent_futures
        if fut is not None and self.track is not None and np.asarray(fut).ndim == 3:
            f = np.asarray(fut, dtype=np.float64)
            if f.shape[0] > 0 and f.shape[1] > 1:
                xy = self.track.to_cartesian(f[..., 0], f[..., 1])
                segs = np.concatenate(
                    [
                        polyline_segments(np.column_stack([xy.x[j], xy.y[j]]), closed=False)
                        for j in range(f.shape[0])
                    ]
                )
                self._futures.points = segs.astype(np.float32)
                self._futures.visible = True
            else:
                self._futures.visible = False
        else:
            self._futures.visible = False
        self.info.candidates_drawn += 1

    def _draw_lidar(self, snap: Snapshot) -> None:
        if not self.show_lidar.value or snap.lidar is None or snap.ego is None:
            if self._lidar is not None:
                self._lidar.visible = False
            return
        if snap.lidar_received == self._lidar_seq:
            return
        self._lidar_seq = snap.lidar_received
        body = lidar_points(snap.lidar.points, snap.lidar.mount)
        colors = height_colors(body[:, 2])
        ego = snap.ego
        if self._lidar is None:
            self._lidar = self.server.scene.add_point_cloud(
                "/sensors/lidar", body, colors, point_size=0.15, precision="float32"
            )
        else:
            self._lidar.points, self._lidar.colors = body, colors
        # the sweep's points are in the body frame: the node sits at the car
        self._lidar.position = (ego.x, ego.y, 0.0)
        self._lidar.wxyz = _yaw_wxyz(ego.psi)
        self._lidar.visible = True

    def _follow(self, snap: Snapshot) -> None:
        ego = snap.ego
        if ego is None or not self.follow.value:
            return
        c, s = math.cos(ego.psi), math.sin(ego.psi)
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.up_direction = (0.0, 0.0, 1.0)
                client.camera.position = (ego.x - 30.0 * c, ego.y - 30.0 * s, 14.0)
                client.camera.look_at = (ego.x + 10.0 * c, ego.y + 10.0 * s, 0.0)
