"""Spherical-voxel connected components (S2.5, eq. for (r, az, el)).

Non-ground points, relative to the sensor, are binned in spherical voxel space

    (r, az, el) = (√(x² + y² + z²), atan2(y, x), arctan(z / √(x² + y²)))

with cells ``d_r × d_az × d_el``: a voxel's Cartesian size grows with range like the
sensor's own angular sampling, so one setting clusters near and far objects alike.
Connected components are extracted over the *occupied* voxels only: every occupied voxel
is linked to the occupied voxels within ``reach`` cells along each axis (``reach =
(1, 1, 1)``: the 26-neighbourhood; azimuth wraps around), the links found by binary search
in the sorted voxel keys, and the components labelled by
``scipy.sparse.csgraph.connected_components`` — a neighbourhood traversal with no dense
grid and no per-point Python loop. Components with fewer than ``min_points`` points are
removed (label −1).

LiDAR and radar use the same code with their own :class:`ClusterSettings`
(:data:`LIDAR_CLUSTERS`, :data:`RADAR_CLUSTERS`): radar returns are sparse and spread over
a car's faces, so its voxels are coarse and one point is enough.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

__all__ = ["LIDAR_CLUSTERS", "RADAR_CLUSTERS", "ClusterSettings", "cluster_points"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class ClusterSettings:
    """Spherical voxel sizes, neighbourhood and minimum cluster size of one modality."""

    d_r: float = 0.6  # [m] voxel size in range
    d_az_deg: float = 0.5  # [deg] voxel size in azimuth (LiDAR columns are 0.35° apart)
    d_el_deg: float = 1.0  # [deg] voxel size in elevation (LiDAR rings are 0.65° apart)
    reach: tuple[int, int, int] = (1, 2, 1)  # [voxels] neighbourhood half-width r, az, el
    min_points: int = 3  # [-] smaller components are removed

    def __post_init__(self) -> None:
        if min(self.d_r, self.d_az_deg, self.d_el_deg) <= 0.0:
            raise ValueError("voxel sizes must be positive")
        if min(self.reach) < 0 or self.min_points < 1:
            raise ValueError("reach must be >= 0 and min_points >= 1")


LIDAR_CLUSTERS = ClusterSettings()
RADAR_CLUSTERS = ClusterSettings(
    d_r=2.0, d_az_deg=2.0, d_el_deg=15.0, reach=(1, 1, 1), min_points=1
)


def _half_offsets(reach: tuple[int, int, int]) -> IntArray:
    """Neighbour offsets (M, 3) of the box ``±reach``, one of each ± pair (links are
    symmetric)."""
    rng = [range(-h, h + 1) for h in reach]
    offs = [o for o in itertools.product(*rng) if o > (0, 0, 0)]
    return np.asarray(offs, dtype=np.int64).reshape(-1, 3)


def cluster_points(
    p: FloatArray, settings: ClusterSettings | None = None, *, origin: FloatArray | None = None
) -> IntArray:
    """Connected-component labels (N,) of points ``p`` (N, 3) [m]; −1 for removed points.

    Args:
        p: (N, 3) points (body frame).
        settings: voxel sizes, neighbourhood and ``min_points``.
        origin: (3,) sensor position the spherical coordinates are taken about
            (default the frame origin).

    Labels are 0..K−1, numbered in order of each component's first voxel key (so a given
    cloud always gets the same labels).
    """
    st = settings or ClusterSettings()
    n = p.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    q = p - (np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64))
    rho = np.hypot(q[:, 0], q[:, 1])
    r = np.sqrt(rho**2 + q[:, 2] ** 2)
    az = np.arctan2(q[:, 1], q[:, 0])
    el = np.arctan2(q[:, 2], rho)
    d_az, d_el = math.radians(st.d_az_deg), math.radians(st.d_el_deg)
    n_az = math.ceil(2.0 * math.pi / d_az)
    n_el = math.ceil(math.pi / d_el) + 1
    ir = (r / st.d_r).astype(np.int64)
    iaz = ((az + math.pi) / d_az).astype(np.int64) % n_az
    iel = ((el + 0.5 * math.pi) / d_el).astype(np.int64)
    key = (ir * n_az + iaz) * n_el + iel
    uniq, inv = np.unique(key, return_inverse=True)
    m = uniq.size
    ur, rest = np.divmod(uniq, n_az * n_el)
    uaz, uel = np.divmod(rest, n_el)
    rows, cols = [np.arange(m)], [np.arange(m)]
    for o_r, o_az, o_el in _half_offsets(st.reach):
        nr, nel = ur + o_r, uel + o_el
        nk = (nr * n_az + (uaz + o_az) % n_az) * n_el + nel
        pos = np.minimum(np.searchsorted(uniq, nk), m - 1)
        hit = (uniq[pos] == nk) & (nr >= 0) & (nel >= 0) & (nel < n_el)
        rows.append(np.flatnonzero(hit))
        cols.append(pos[hit])
    i, j = np.concatenate(rows), np.concatenate(cols)
    graph = sp.coo_matrix((np.ones(i.size, dtype=np.int8), (i, j)), shape=(m, m))
    _, vox_label = connected_components(graph, directed=False)
    labels = vox_label[inv.reshape(n)].astype(np.int64)
    counts = np.bincount(labels)
    small = counts[labels] < st.min_points
    labels[small] = -1
    kept = np.flatnonzero(counts >= st.min_points)
    remap = np.full(counts.size, -1, dtype=np.int64)
    remap[kept] = np.arange(kept.size)
    return np.where(small, -1, remap[np.maximum(labels, 0)])
