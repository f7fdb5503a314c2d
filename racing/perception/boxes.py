"""Cluster merging, geometric rejection and oriented bounding boxes (S2.5, eqs. C v_j = λ_j v_j
and R_obb = [v1 v2 v3]).

Cars stand upright, so the box is the eigen-decomposition of the 2 × 2 x–y block of the
cluster covariance ``C``: ``v1`` (largest ``λ``) and ``v2`` span the ground plane and
``v3 = z``. Extents are the spans of the points projected on the principal axes, mapped back
to a centre, heading and size.

A LiDAR sees a car from one side: one face (I-shape) or two (L-shape), never the whole box.
Three fixes make the PCA box usable on such partial views (each can be switched off):

1. **L-shape orientation.** Points on two perpendicular faces pull the principal axis off
   both faces (up to 45°). The PCA angle is refined by maximising the closeness criterion
   of Zhang et al. (IV 2017, "Efficient L-shape fitting"): over angles ``θ_pca ± refine``
   the points are projected on the rectangle's axes and each scores ``1 / max(d, d0)``,
   ``d`` its distance to the nearer edge of the point span; the middle of the widest run of
   best-scoring angles wins (``d0`` flattens the peak). On a full or I-shaped view the
   criterion peaks at the PCA angle itself.
2. **Which axis is the length.** If the longer visible extent exceeds ``axis_ambiguous``
   (no car is that wide) it is the length; otherwise (a rear or front face alone) the axis
   nearer to a heading prior — the track direction, from the pipeline — is the length. A
   cluster spanning less than ``shape_min`` (a few points) has no usable axis and takes the
   prior's. The prior also picks the sign of ψ (the box axis alone is ambiguous by π).
3. **Centre of a partial view.** Along each axis whose visible extent is shorter than the
   car's known size (``length_prior``, ``width_prior``: a one-make series), the box grows
   to that size away from the sensor: if the sensor projects beyond one end of the span,
   that end is a face and stays, and the centre moves half the size in from it (a car seen
   only from behind gets its centre 2.5 m beyond its rear face); if it projects inside the
   span, the box grows at both ends. Along the length the near end is always a face (the
   rear, or the corner of a side the columns skip along). Across, it is one only if a side
   is seen over about two columns (``face_min``, ``face_min_per_m`` × range): far away a
   side is foreshortened to less than that and the rear face's width is short only by
   sampling (0.5 m between columns at 80 m), so it grows at both ends.

Merging: components of one car can come apart in voxel space (a side seen at a grazing
angle steps in range faster than the voxel reach: at 15 m and 4.5° incidence the columns
land 1.2 m apart along the face). Pairs of clusters whose x-y bounding boxes are less than
``merge_gap`` apart are merged, nearest first, when the merged box still has admissible car
dimensions and, if it is long enough to fix its own axis, lies along the heading prior
(within ``merge_heading_max_deg``). Rejection: a box longer than ``length_max``, wider than
``width_max``, taller than ``height_max``, lower than ``height_min`` or floating higher
than ``bottom_max`` above the ground is not a car; a sliver spanning less than
``extent_min`` along both axes (one LiDAR column: a fragment a merge did not reach) is no
reliable box either.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from racing.geometry import wrap_angle

__all__ = ["Box", "BoxSettings", "boxes_from_clusters", "fit_box", "merge_clusters"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
HeadingPrior = Callable[[float, float], float]  # body x, y [m] → prior heading [rad]


@dataclass(frozen=True)
class BoxSettings:
    """Admissible car dimensions and the partial-view fixes."""

    length_prior: float = 5.0  # [m] car length (one-make series); 0: no centre correction
    width_prior: float = 1.9  # [m] car width; 0: no centre correction
    length_max: float = 7.0  # [m] longer clusters are not a car
    width_max: float = 3.0  # [m] wider clusters are not a car
    height_max: float = 2.5  # [m] taller clusters are not a car
    height_min: float = 0.25  # [m] a cluster reaching no higher above ground is ground clutter
    bottom_max: float = 1.0  # [m] a cluster whose lowest point is higher floats (a sign)
    axis_ambiguous: float = 2.4  # [m] below this the longer visible extent may be the width
    face_min: float = 0.5  # [m] a side seen over this much, and over face_min_per_m × range,
    face_min_per_m: float = 0.0125  # [m/m] anchors the width's centre (~2 LiDAR columns)
    shape_min: float = 1.0  # [m] a cluster spanning less has no axis of its own: the prior
    refine_deg: float = 45.0  # [deg] L-shape search half-window around θ_pca; 0: pure PCA
    refine_step_deg: float = 1.0  # [deg] step of that search
    closeness_d0: float = 0.05  # [m] d0 of the closeness criterion
    refine_points: int = 400  # [-] at most this many points enter the search (even stride)
    merge_gap: float = 2.0  # [m] clusters closer than this are merge candidates
    merge_heading_max_deg: float = 30.0  # [deg] a merged box this far off the prior: no merge
    extent_min: float = 0.3  # [m] a cluster spanning less in both axes is a sliver


@dataclass(frozen=True, slots=True)
class Box:
    """An oriented box on the ground, body frame (docs/conventions.md)."""

    x: float  # [m] centre, forward
    y: float  # [m] centre, left
    psi: float  # [rad] heading of the length axis, (−π, π]
    length: float  # [m] after the partial-view correction
    width: float  # [m]
    height: float  # [m] highest point above the local ground
    length_seen: float  # [m] visible extent along the length axis
    width_seen: float  # [m] visible extent along the width axis
    n_points: int  # [-] points in the cluster


def _closeness_angle(xy: FloatArray, theta0: float, st: BoxSettings) -> float:
    """The angle in ``theta0 ± refine_deg`` that maximises the closeness criterion."""
    if st.refine_deg <= 0.0 or xy.shape[0] < 3:
        return theta0
    stride = max(1, math.ceil(xy.shape[0] / st.refine_points))
    q = xy[::stride]
    half = math.radians(st.refine_deg)
    th = theta0 + np.arange(-half, half, math.radians(st.refine_step_deg))
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    c1 = c * q[:, 0] + s * q[:, 1]  # (K, n)
    c2 = -s * q[:, 0] + c * q[:, 1]
    d1 = np.minimum(c1.max(axis=1, keepdims=True) - c1, c1 - c1.min(axis=1, keepdims=True))
    d2 = np.minimum(c2.max(axis=1, keepdims=True) - c2, c2 - c2.min(axis=1, keepdims=True))
    score = (1.0 / np.maximum(np.minimum(d1, d2), st.closeness_d0)).sum(axis=1)
    # d0 makes the optimum a plateau (a clean face scores n / d0 over ±atan(2 d0 / extent)):
    # take the middle of the widest run of best angles, not its first angle
    best = np.flatnonzero(score >= score.max() * (1.0 - 1e-9))
    runs = np.split(best, np.flatnonzero(np.diff(best) > 1) + 1)
    run = max(runs, key=lambda r: (r.size, -abs(float(th[r].mean()) - theta0)))
    return float(th[run].mean())


def _span_centre(
    lo: float, hi: float, s0: float, prior: float, *, anchored: bool
) -> tuple[float, float]:
    """Centre and size along one axis: the visible span [lo, hi] grown to ``prior`` (fix 3
    of the module docstring). ``anchored``: the face across this axis is seen, so the end
    nearer the sensor's projection ``s0`` is that face and the box grows away from it;
    otherwise the span is short only by sampling and grows at both ends."""
    seen = hi - lo
    if seen >= prior:
        return 0.5 * (lo + hi), seen
    if anchored and s0 <= lo:
        return lo + 0.5 * prior, prior
    if anchored and s0 >= hi:
        return hi - 0.5 * prior, prior
    return 0.5 * (lo + hi), prior


def _extents(xy: FloatArray, theta: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Unit axes u (θ), w (θ + π/2) and the spans (2,) [lo, hi] of ``xy`` along each."""
    u = np.array([math.cos(theta), math.sin(theta)])
    w = np.array([-u[1], u[0]])
    a, b = xy @ u, xy @ w
    return u, w, np.array([[a.min(), a.max()], [b.min(), b.max()]])


def fit_box(
    xy: FloatArray,
    height: float,
    settings: BoxSettings | None = None,
    *,
    sensor_xy: tuple[float, float] = (0.0, 0.0),
    psi_prior: float | None = None,
) -> Box:
    """Oriented box of one cluster (S2.5, eq. C v_j = λ_j v_j) with the partial-view fixes.

    Args:
        xy: (n, 2) body-frame x, y of the cluster's points [m], n ≥ 1.
        height: [m] the cluster's highest point above the local ground.
        settings: priors and the refinement search.
        sensor_xy: [m] the sensor's position in the body frame (for the centre fix).
        psi_prior: [rad] expected heading (body frame), e.g. the track direction there.
    """
    st = settings or BoxSettings()
    n = xy.shape[0]
    mean = xy.mean(axis=0)
    d = xy - mean
    if n >= 2:
        C = d.T @ d / n
        _, V = np.linalg.eigh(C)  # ascending: V[:, 1] is v1
        theta = math.atan2(V[1, 1], V[0, 1])
    else:
        theta = psi_prior if psi_prior is not None else 0.0
    theta = _closeness_angle(d, theta, st)
    _, _, span = _extents(d, theta)
    seen = span[:, 1] - span[:, 0]
    # fix 2: which axis is the car's length
    if psi_prior is not None and max(seen) < st.shape_min:
        theta = psi_prior  # too small to have an orientation of its own
    elif max(seen) >= st.axis_ambiguous or psi_prior is None:
        theta += 0.5 * math.pi if seen[1] > seen[0] else 0.0
    elif abs(wrap_angle(2.0 * (theta - psi_prior))) > 0.5 * math.pi:  # nearer the other axis
        theta += 0.5 * math.pi
    if psi_prior is not None and abs(wrap_angle(theta - psi_prior)) > 0.5 * math.pi:
        theta += math.pi
    u, w, span = _extents(d, theta)
    seen = span[:, 1] - span[:, 0]
    psi = wrap_angle(theta)
    # fix 3: grow the visible faces away from the sensor
    s_rel = np.asarray(sensor_xy, dtype=np.float64) - mean
    sa, sb = float(s_rel @ u), float(s_rel @ w)
    side_seen = bool(seen[0] >= max(st.face_min, st.face_min_per_m * float(np.hypot(*s_rel))))
    ca, length = _span_centre(span[0, 0], span[0, 1], sa, st.length_prior, anchored=True)
    cb, width = _span_centre(span[1, 0], span[1, 1], sb, st.width_prior, anchored=side_seen)
    centre = mean + ca * u + cb * w
    return Box(
        x=float(centre[0]),
        y=float(centre[1]),
        psi=psi,
        length=length,
        width=width,
        height=float(height),
        length_seen=float(seen[0]),
        width_seen=float(seen[1]),
        n_points=int(n),
    )


def _admissible(box: Box, st: BoxSettings) -> bool:
    return box.length_seen <= st.length_max and box.width_seen <= st.width_max


def merge_clusters(
    p: FloatArray,
    labels: IntArray,
    settings: BoxSettings | None = None,
    *,
    psi_prior: HeadingPrior | None = None,
) -> IntArray:
    """Merge adjacent clusters of admissible joint size (S2.5); returns new labels (N,).

    ``p`` (N, ≥2) body-frame points, ``labels`` (N,) from the voxel clustering (−1: none),
    ``psi_prior`` body x, y → prior heading [rad]: with it, a merge whose box is long enough
    to fix its own axis must lie within ``merge_heading_max_deg`` of the prior (two cars
    side by side seen from behind look like one car's side across the track).
    """
    st = settings or BoxSettings()
    members = _cluster_members(labels)
    k = len(members)
    if k < 2:
        return labels
    lo = np.array([p[m, :2].min(axis=0) for m in members])  # (k, 2) x-y bounding boxes
    hi = np.array([p[m, :2].max(axis=0) for m in members])
    gap_xy = np.maximum(
        0.0, np.maximum(lo[:, None, :] - hi[None, :, :], lo[None, :, :] - hi[:, None, :])
    )
    gap = np.hypot(gap_xy[..., 0], gap_xy[..., 1])
    ii, jj = np.nonzero(np.triu(gap < st.merge_gap, k=1))
    group = np.arange(k)  # merged group of each cluster
    parts: dict[int, list[int]] = {c: [c] for c in range(k)}  # group → its clusters
    small, big = st.axis_ambiguous / math.sqrt(2.0), math.hypot(st.length_max, st.width_max)
    for i, j in sorted(zip(ii.tolist(), jj.tolist(), strict=True), key=lambda e: gap[e]):
        gi, gj = int(group[i]), int(group[j])
        if gi == gj:
            continue
        side = np.maximum(hi[gi], hi[gj]) - np.minimum(lo[gi], lo[gj])
        if side.max() > big:
            continue  # no rectangle of admissible size spans this bounding box
        if side.max() >= small:  # small unions fit any way round: no box needed
            xy = p[np.concatenate([members[c] for c in parts[gi] + parts[gj]]), :2]
            prior = psi_prior(*(float(v) for v in xy.mean(axis=0))) if psi_prior else None
            box = fit_box(xy, 0.0, st, psi_prior=prior)
            off = abs(wrap_angle(2.0 * (box.psi - prior))) / 2.0 if prior is not None else 0.0
            aligned = box.length_seen < st.axis_ambiguous or off <= math.radians(
                st.merge_heading_max_deg
            )
            if not (_admissible(box, st) and aligned):
                continue
        lo[gi], hi[gi] = np.minimum(lo[gi], lo[gj]), np.maximum(hi[gi], hi[gj])
        for c in parts.pop(gj):
            group[c] = gi
            parts[gi].append(c)
    _, new = np.unique(group, return_inverse=True)
    return np.where(labels >= 0, new.reshape(-1)[np.maximum(labels, 0)], -1)


def _cluster_members(labels: IntArray) -> list[IntArray]:
    """Point indices of each cluster 0..K−1 of ``labels`` (N,) (−1: none)."""
    k = int(labels.max()) + 1 if labels.size else 0
    order = np.argsort(labels, kind="stable")
    starts = np.searchsorted(labels[order], np.arange(k + 1))
    return [order[starts[c] : starts[c + 1]] for c in range(k)]


def boxes_from_clusters(
    p: FloatArray,
    labels: IntArray,
    z_ground: FloatArray,
    settings: BoxSettings | None = None,
    *,
    sensor_xy: tuple[float, float] = (0.0, 0.0),
    psi_prior: HeadingPrior | None = None,
) -> list[Box]:
    """One box per cluster that passes the geometric checks (S2.5), body frame.

    Args:
        p: (N, 3) body-frame points [m].
        labels: (N,) cluster labels (−1: not in a cluster), e.g. after :func:`merge_clusters`.
        z_ground: (N,) local ground height under each point [m].
        settings: dimensions and fixes.
        sensor_xy: [m] sensor position in the body frame.
        psi_prior: body x, y → prior heading [rad] (the track direction), or None.
    """
    st = settings or BoxSettings()
    out: list[Box] = []
    for idx in _cluster_members(labels):
        if idx.size == 0:
            continue
        h = p[idx, 2] - z_ground[idx]
        if h.max() < st.height_min or h.max() > st.height_max or h.min() > st.bottom_max:
            continue
        cx, cy = float(p[idx, 0].mean()), float(p[idx, 1].mean())
        prior = psi_prior(cx, cy) if psi_prior is not None else None
        box = fit_box(p[idx, :2], float(h.max()), st, sensor_xy=sensor_xy, psi_prior=prior)
        if _admissible(box, st) and max(box.length_seen, box.width_seen) >= st.extent_min:
            out.append(box)
    return out
