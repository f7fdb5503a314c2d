"""Compiled passes of the speed replanning R(τ, E_t) (S5.3), numba ``@njit(cache=True)``.

``speed.replan_speed`` runs three sweeps along the N nodes of K paths (forward traction,
backward braking, braking floor); in numpy each node costs a dozen operations on (K,)
columns, ~1 µs each. :func:`speed_passes` runs the same sweeps per path in one compiled
loop, with E_t's limits looked up in the uniform table of ``racing.vehicle.EnvelopeTable``. It
mirrors the numpy code operation for operation (same order, IEEE arithmetic, no
fastmath), so both give the same plan to round-off (tested).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["speed_passes"]


@njit(cache=True, inline="always")
def _a_x(
    a_y: float, v: float, braking: bool, T: np.ndarray, dT: np.ndarray, g: np.ndarray
) -> float:
    """|a_x| available [m/s²] at lateral a_y and speed v (``EnvelopeTable.a_x``).

    T, dT (4, V): a_x_acc, a_x_dec, a_y, c and their steps; g = (v0, dv, v_hi)."""
    vc = min(max(v, g[0]), g[2])
    x = (vc - g[0]) / g[1]
    i = int(x)
    f = x - i
    c = T[3, i] + f * dT[3, i]
    ay_max = T[2, i] + f * dT[2, i]
    frac = 1.0 - (abs(a_y) / ay_max) ** c
    frac = max(frac, 0.0)
    j = 1 if braking else 0
    return (T[j, i] + f * dT[j, i]) * frac ** (1.0 / c)


@njit(cache=True)
def speed_passes(
    v: np.ndarray,  # (K, N) [m/s] ceiling ∧ lateral limit, v[:, 0] = v_x^0; updated in place
    ds: np.ndarray,  # (K, N−1) [m]
    k_seg: np.ndarray,  # (K, N−1) [1/m] largest |κ| over each segment
    T: np.ndarray,  # (4, V) envelope table
    dT: np.ndarray,  # (4, V) its steps
    g: np.ndarray,  # (3,) v0, dv, v_hi of the table's speed grid
) -> None:
    """Steps 2–4 of ``speed.replan_speed`` (forward, backward, floor) per path."""
    K, N = v.shape
    for k in range(K):
        # 2. forward (traction) pass
        for h in range(N - 1):
            vh = v[k, h]
            vh2, two_ds, k_h = vh * vh, 2.0 * ds[k, h], k_seg[k, h]
            v_exp = math.sqrt(vh2 + two_ds * _a_x(vh2 * k_h, vh, False, T, dT, g))
            cur = min(v[k, h + 1], v_exp)
            if cur > vh:
                a_y = cur * cur * k_h
                a_g = min(_a_x(a_y, cur, False, T, dT, g), _a_x(a_y, vh, False, T, dT, g))
                gg = math.sqrt(vh2 + two_ds * a_g)
                if cur > gg:
                    cur = max(gg, vh)
            v[k, h + 1] = cur
        # 3. backward (braking) pass
        for h in range(N - 1, 1, -1):
            i = h - 1
            vl = v[k, h]
            vh2, two_ds, k_i = vl * vl, 2.0 * ds[k, i], k_seg[k, i]
            cur = v[k, i]
            if not cur > vl:
                continue
            f_cur = math.sqrt(vh2 + two_ds * _a_x(cur * cur * k_i, vl, True, T, dT, g))
            if not cur > f_cur:
                continue
            u1 = min(math.sqrt(vh2 + two_ds * _a_x(vh2 * k_i, vl, True, T, dT, g)), cur)
            f_u1 = math.sqrt(vh2 + two_ds * _a_x(u1 * u1 * k_i, vl, True, T, dT, g))
            v[k, i] = min(cur, f_u1)
        # 4. floor: braking from v_x^0 is bounded too
        for h in range(N - 1):
            vh = v[k, h]
            if v[k, h + 1] >= vh:
                continue
            a_y = vh * vh * k_seg[k, h]
            a_dec = _a_x(a_y, vh, True, T, dT, g)
            floor = math.sqrt(max(vh * vh - 2.0 * a_dec * ds[k, h], 0.0))
            a_dec = min(a_dec, _a_x(a_y, floor, True, T, dT, g))
            floor = math.sqrt(max(vh * vh - 2.0 * a_dec * ds[k, h], 0.0))
            v[k, h + 1] = max(v[k, h + 1], floor)
