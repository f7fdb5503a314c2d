"""What a track looks like: corners, straights, crossings, overlapping parts (S10.4).

A **corner** is a maximal contiguous stretch of the lap where ``|kappa| >= kappa_min``
(default 1/400 m⁻¹: radius at most 400 m) that turns the car by at least
``min_angle_deg`` (default 10°; shorter wiggles are kinks). Because ``kappa`` is
continuous, a chicane (left then right) passes through zero and counts as two corners;
a double apex counts as two only when ``|kappa|`` drops below ``kappa_min`` between the
apexes. A **straight** is a stretch between two consecutive corners; its length is
measured between the ends of those corners. These are the definitions behind the corner
counts of S10.4 / DESIGN §9 in ``docs/tracks.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from racing.track.track import FloatArray, Track


@dataclass(frozen=True)
class CornerSettings:
    """Thresholds that decide what counts as a corner."""

    kappa_min: float = 1.0 / 400.0  # [1/m] |κ| at or above this is cornering (R <= 400 m)
    min_angle_deg: float = 10.0  # [deg] a stretch must turn at least this much to count


@dataclass(frozen=True, slots=True)
class Corner:
    """One corner; ``s_end < s_start`` when it spans the start line."""

    s_start: float  # [m] first point with |κ| >= kappa_min
    s_end: float  # [m] last point with |κ| >= kappa_min
    s_apex: float  # [m] point of largest |κ|
    length: float  # [m] along the centerline
    angle: float  # [rad] heading change, positive for a left turn
    kappa_peak: float  # [1/m] signed curvature at the apex
    radius_min: float  # [m] 1 / |kappa_peak|

    @property
    def direction(self) -> str:
        return "left" if self.angle > 0.0 else "right"


@dataclass(frozen=True, slots=True)
class StraightSection:
    """The stretch between two consecutive corners; ``s_end < s_start`` across the line."""

    s_start: float  # [m] end of the corner before
    s_end: float  # [m] start of the corner after
    length: float  # [m]


@dataclass(frozen=True, slots=True)
class TrackStats:
    """The numbers of a circuit's table row in ``docs/tracks.md``."""

    name: str
    length: float  # [m] lap length L
    corners: int  # [-] corner count (see `CornerSettings`)
    turning_number: int  # [-] +1 anticlockwise, -1 clockwise, 0 figure-8
    crossings: int  # [-] points where the centerline crosses itself
    radius_min: float  # [m] smallest radius of curvature
    straight_max: float  # [m] longest straight
    width_min: float  # [m] narrowest total width w_left + w_right
    width_max: float  # [m] widest total width


def _runs(mask: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Maximal runs of True in a periodic mask: (first, last) indices, last may be < first."""
    n = mask.size
    if mask.all():
        return [(0, n - 1)]
    if not mask.any():
        return []
    shift = int(np.flatnonzero(~mask)[0])  # start the scan on a False sample
    m = np.roll(mask, -shift).astype(np.int8)
    d = np.diff(np.concatenate([[0], m, [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return [(int(a + shift) % n, int(b + shift) % n) for a, b in zip(starts, ends, strict=True)]


def _indices(a: int, b: int, n: int) -> npt.NDArray[np.intp]:
    return np.arange(a, b + 1 if b >= a else b + 1 + n) % n


def find_corners(track: Track, settings: CornerSettings | None = None) -> tuple[Corner, ...]:
    """Corners of ``track`` in driving order from s = 0 (definition in the module doc)."""
    cfg = settings if settings is not None else CornerSettings()
    k = np.asarray(track.kappa)
    n = k.size
    out: list[Corner] = []
    for a, b in _runs(np.abs(k) >= cfg.kappa_min):
        idx = _indices(a, b, n)
        angle = float(np.sum(k[idx]) * track.ds)
        if abs(angle) < math.radians(cfg.min_angle_deg):
            continue
        apex = int(idx[np.argmax(np.abs(k[idx]))])
        out.append(
            Corner(
                s_start=float(track.s[a]),
                s_end=float(track.s[b]),
                s_apex=float(track.s[apex]),
                length=float(idx.size * track.ds),
                angle=angle,
                kappa_peak=float(k[apex]),
                radius_min=1.0 / abs(float(k[apex])),
            )
        )
    out.sort(key=lambda c: c.s_start)
    return tuple(out)


def find_straights(
    track: Track, settings: CornerSettings | None = None
) -> tuple[StraightSection, ...]:
    """Stretches between consecutive corners, in driving order (all of the lap if none)."""
    corners = find_corners(track, settings)
    if not corners:
        return (StraightSection(0.0, 0.0, track.L),)
    out = []
    for c0, c1 in zip(corners, corners[1:] + corners[:1], strict=True):
        gap = float(np.mod(c1.s_start - c0.s_end, track.L))
        out.append(StraightSection(s_start=c0.s_end, s_end=c1.s_start, length=gap))
    return tuple(out)


def turning_number(track: Track) -> int:
    """Total heading change over a lap in turns: +1 anticlockwise, -1 clockwise, 0 figure-8."""
    dpsi = np.diff(np.unwrap(np.append(track.psi, track.psi[0])))
    return round(float(np.sum(dpsi)) / (2.0 * math.pi))


def _segments(p: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Segments of a closed polyline (N, 2): starts (N, 2) and ends (N, 2)."""
    return p, np.roll(p, -1, axis=0)


def self_intersections(polyline: npt.ArrayLike) -> FloatArray:
    """Points (K, 2) [m] where a closed polyline (N, 2) crosses itself (neighbours excluded)."""
    p = np.asarray(polyline, dtype=np.float64)
    a0, a1 = _segments(p)
    mid = 0.5 * (a0 + a1)
    r = float(np.max(np.hypot(*(a1 - a0).T)))
    pairs = cKDTree(mid).query_pairs(r, output_type="ndarray")
    n = p.shape[0]
    if pairs.size == 0:
        return np.empty((0, 2))
    i, j = pairs[:, 0], pairs[:, 1]
    adjacent = (np.abs(i - j) <= 1) | (np.abs(i - j) == n - 1)
    i, j = i[~adjacent], j[~adjacent]
    return _intersect(a0[i], a1[i], a0[j], a1[j])


def _intersect(p0: FloatArray, p1: FloatArray, q0: FloatArray, q1: FloatArray) -> FloatArray:
    """Intersection points of segment pairs p0→p1, q0→q1 (M, 2) that do cross: (K, 2)."""
    d = p1 - p0
    e = q1 - q0
    den = d[:, 0] * e[:, 1] - d[:, 1] * e[:, 0]
    w = q0 - p0
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    t = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / den
    u = (w[:, 0] * d[:, 1] - w[:, 1] * d[:, 0]) / den
    hit = ok & (t >= 0.0) & (t < 1.0) & (u >= 0.0) & (u < 1.0)
    return np.asarray(p0[hit] + t[hit, None] * d[hit], dtype=np.float64)


def centerline_crossings(track: Track) -> FloatArray:
    """Points (K, 2) [m] where the centerline crosses itself (Suzuka's bridge: one)."""
    return self_intersections(track.centerline())


def surface_conflicts(
    track: Track, *, gap_m: float = 0.0, exclude_m: float = 50.0, lateral_samples: int = 5
) -> FloatArray:
    """Points (K, 2) [m] of the track surface that lie inside another part's edges.

    The surface is sampled at every centerline point at ``lateral_samples`` offsets from
    ``-w_right`` to ``w_left``. A sample of section ``s_i`` conflicts when a centerline
    point ``s_j`` with periodic ``|s_j - s_i| > exclude_m`` (another part of the lap) is
    closer to it than that part's width on the sample's side plus ``gap_m``: the two parts
    overlap, or are separated by less than ``gap_m``. Empty for a well-formed circuit;
    only the crossover for a figure-8.
    """
    fr = np.linspace(0.0, 1.0, lateral_samples)
    l_s = -track.w_right[:, None] + fr[None, :] * (track.w_left + track.w_right)[:, None]
    s_s = np.broadcast_to(track.s[:, None], l_s.shape)
    pts = track.to_cartesian(s_s.ravel(), l_s.ravel())
    p = np.column_stack([pts.x, pts.y])
    s_p = s_s.ravel()
    c = track.centerline()
    r = float(max(np.max(track.w_left), np.max(track.w_right))) + gap_m + track.ds
    hits = cKDTree(p).query_ball_tree(cKDTree(c), r)
    nx, ny = -np.sin(track.psi), np.cos(track.psi)
    bad: list[int] = []
    for i, js in enumerate(hits):
        if not js:
            continue
        j = np.asarray(js)
        far = np.abs(track.delta_s(track.s[j], s_p[i])) > exclude_m
        if not np.any(far):
            continue
        j = j[far]
        dx = p[i, 0] - c[j, 0]
        dy = p[i, 1] - c[j, 1]
        lat = dx * nx[j] + dy * ny[j]
        width = np.where(lat >= 0.0, track.w_left[j], track.w_right[j])
        if np.any(np.hypot(dx, dy) < width + gap_m):
            bad.append(i)
    return p[np.asarray(bad, dtype=np.intp)] if bad else np.empty((0, 2))


def track_stats(track: Track, settings: CornerSettings | None = None) -> TrackStats:
    """The table row of ``track`` (length, corners, radius, straight, widths)."""
    corners = find_corners(track, settings)
    straights = find_straights(track, settings)
    width = np.asarray(track.w_left) + np.asarray(track.w_right)
    return TrackStats(
        name=track.name,
        length=track.L,
        corners=len(corners),
        turning_number=turning_number(track),
        crossings=int(centerline_crossings(track).shape[0]),
        radius_min=float(1.0 / np.max(np.abs(track.kappa))),
        straight_max=max(st.length for st in straights),
        width_min=float(np.min(width)),
        width_max=float(np.max(width)),
    )
