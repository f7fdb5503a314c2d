"""Compiled inner loops of the perception pipeline (numba) (S2.5).

The ground model's outward walk visits every radial bin of every sector in order, each step
depending on the last accepted bin; in numpy that is a Python loop of ~130 bins × a few
array operations (about 2 ms a sweep), here one pass over the (sectors, bins) grid. The
documented entry point is :func:`racing.perception.ground.remove_ground`, which calls into
this module; it holds the only copy of the walk.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["ground_walk"]


@njit(cache=True)
def ground_walk(
    h_min: NDArray[np.float64],
    k_near: int,
    dr: float,
    tan_s: float,
    cap: float,
) -> NDArray[np.float64]:
    """Local ground height per cell (sectors, n_bins + 1) [m, above the near-field plane].

    Per sector, outwards from bin ``k_near``: a bin whose lowest height ``h_min`` rises at
    most ``Δz_max = min(Δr tan(slope_max), cap)`` over the last accepted bin (``Δr`` from
    that bin's centre) is accepted and becomes the ground there; a rejected bin keeps the
    last accepted height. The near field (bins < ``k_near``) is the plane itself (0), the
    last column (beyond r_max) is never ground (−inf). An empty cell (inf) is never
    accepted.
    """
    n_sec, n_cols = h_min.shape
    n_bins = n_cols - 1
    h_g = np.zeros((n_sec, n_cols))
    for i in range(n_sec):
        h_prev = 0.0
        r_prev = k_near * dr
        for kb in range(k_near, n_bins):
            r_k = (kb + 0.5) * dr
            dz_max = min((r_k - r_prev) * tan_s, cap)
            hk = h_min[i, kb]
            if hk - h_prev <= dz_max:
                h_prev = hk
                r_prev = r_k
            h_g[i, kb] = h_prev
        h_g[i, n_bins] = -math.inf
    return h_g
