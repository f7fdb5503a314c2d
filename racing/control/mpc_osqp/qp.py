"""The sparse QP of the OSQP LTV MPC: its fixed sparsity pattern and row / column layout
over a horizon (built once per H and envelope sides M) and one cycle's values (:class:`_QP`).

Decision vector per step: δx_k (6,), δu_k (2,) and the slacks (road, speed, envelope) (3,);
the formulation is in :mod:`racing.control.mpc_osqp` and ``docs/mpc_osqp.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

__all__ = ["NS", "NU", "NX"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

NX = 6  # state size
NU = 2  # input size
NS = 3  # slacks per step: road, speed, envelope
_INF = math.inf
_TWO_PI = 2.0 * math.pi


class _Pattern:
    """Triplets (row, col) in a fixed order, plus the permutation into CSC order."""

    def __init__(self) -> None:
        self.rows: list[IntArray] = []
        self.cols: list[IntArray] = []
        self.count = 0

    def add(self, rows: npt.ArrayLike, cols: npt.ArrayLike) -> slice:
        """Entries ``(rows, cols)`` (broadcast together); returns their slice of the values."""
        r, c = np.broadcast_arrays(np.asarray(rows, dtype=np.int64), np.asarray(cols, np.int64))
        self.rows.append(r.ravel())
        self.cols.append(c.ravel())
        start = self.count
        self.count += r.size
        return slice(start, self.count)

    def csc(self, shape: tuple[int, int], values: FloatArray) -> tuple[sp.csc_matrix, IntArray]:
        """The CSC matrix of ``values`` (in triplet order) and the triplet → CSC permutation."""
        rows = np.concatenate(self.rows)
        cols = np.concatenate(self.cols)
        order = np.lexsort((rows, cols)).astype(np.int64)  # by column, then row
        key = cols[order] * shape[0] + rows[order]
        if np.any(np.diff(key) == 0):
            raise RuntimeError("duplicate entry in the QP sparsity pattern")
        indptr = np.searchsorted(cols[order], np.arange(shape[1] + 1)).astype(np.int32)
        mat = sp.csc_matrix(
            (values[order], rows[order].astype(np.int32), indptr), shape=shape, copy=True
        )
        return mat, order


@dataclass
class _Layout:
    """Index arrays of one horizon length H: where every variable, row and entry lives."""

    H: int
    M: int
    n: int  # variables
    m: int  # constraint rows
    ix: IntArray  # (H+1, 6) columns of δx_k
    iu: IntArray  # (H, 2) columns of δu_k
    isl: IntArray  # (H, 3) columns of s_{k+1} (road, speed, envelope)
    r_x0: IntArray  # (6,) rows δx_0 = x_0 − x̄_0
    r_dyn: IntArray  # (H, 6) rows of x_{k+1}'s dynamics
    r_u: IntArray  # (H, 2) input boxes
    r_rate: IntArray  # (H,) steering rate
    r_road: IntArray  # (H, 2) road upper, lower (step k+1)
    r_v: IntArray  # (H, 2) speed upper, lower
    r_env: IntArray  # (H, M) envelope sides
    r_s: IntArray  # (H, 3) slack ≥ 0
    # value slices of the constraint triplets
    a_A: slice  # (H, 6, 6) A_k
    a_B: slice  # (H, 6, 2) B_k
    a_road: slice  # (H, 2, 2) n_x, n_y of upper and lower rows
    a_env_ax: slice  # (H, M) coefficient of δa_x,k−1
    a_env_v: slice  # (H, M) coefficient of δv_x,k
    a_env_r: slice  # (H, M) coefficient of δr_k
    A_const: FloatArray  # constant values (1, −1) already in place
    A_perm: IntArray  # triplet → CSC order
    # value slices of the Hessian (upper triangle)
    p_pos: slice  # (H, 3) XX, XY, YY of steps 1..H
    p_diag: slice  # (H, 4) ψψ, vv, vyvy, rr
    p_u: slice  # (H, 2) input diagonals
    p_du: slice  # (H−1, 2) input off-diagonals (u_{k−1}, u_k)
    p_s: slice  # (H, 3) slack diagonals
    P_perm: IntArray
    row_shift: IntArray  # (m,) row k+1 → row k, for shifting duals
    A0: sp.csc_matrix
    P0: sp.csc_matrix


def _layout(H: int, M: int, sigma: FloatArray) -> _Layout:
    n_x = NX * (H + 1)
    ix = np.arange(n_x, dtype=np.int64).reshape(H + 1, NX)
    iu = n_x + np.arange(NU * H, dtype=np.int64).reshape(H, NU)
    isl = n_x + NU * H + np.arange(NS * H, dtype=np.int64).reshape(H, NS)
    n = n_x + (NU + NS) * H

    sizes = {
        "x0": NX,
        "dyn": NX * H,
        "u": NU * H,
        "rate": H,
        "road": 2 * H,
        "v": 2 * H,
        "env": M * H,
        "s": NS * H,
    }
    starts: dict[str, int] = {}
    m = 0
    for name, size in sizes.items():
        starts[name] = m
        m += size

    def rows(name: str, shape: tuple[int, ...]) -> IntArray:
        return starts[name] + np.arange(sizes[name], dtype=np.int64).reshape(shape)

    r_x0 = rows("x0", (NX,))
    r_dyn = rows("dyn", (H, NX))
    r_u = rows("u", (H, NU))
    r_rate = rows("rate", (H,))
    r_road = rows("road", (H, 2))
    r_v = rows("v", (H, 2))
    r_env = rows("env", (H, M))
    r_s = rows("s", (H, NS))

    # ---- constraint matrix pattern (values that never change are set here) ----
    pa = _Pattern()
    const: list[tuple[slice, float]] = []
    const.append((pa.add(r_x0, ix[0]), 1.0))
    a_A = pa.add(r_dyn[:, :, None], ix[:-1, None, :])  # A_k[i, j] at (dyn_k,i ; x_k,j)
    const.append((pa.add(r_dyn, ix[1:]), -1.0))  # −δx_{k+1}
    a_B = pa.add(r_dyn[:, :, None], iu[:, None, :])  # B_k[i, j] at (dyn_k,i ; u_k,j)
    const.append((pa.add(r_u, iu), 1.0))
    const.append((pa.add(r_rate, iu[:, 1]), 1.0))  # δ_k
    const.append((pa.add(r_rate[1:], iu[:-1, 1]), -1.0))  # − δ_{k−1}
    a_road = pa.add(r_road[:, :, None], ix[1:, None, 0:2])
    const.append((pa.add(r_road[:, 0], isl[:, 0]), -sigma[0]))  # upper: n̂·δp − s ≤ …
    const.append((pa.add(r_road[:, 1], isl[:, 0]), sigma[0]))  # lower: n̂·δp + s ≥ …
    const.append((pa.add(r_v, ix[1:, None, 3]), 1.0))
    const.append((pa.add(r_v[:, 0], isl[:, 1]), -sigma[1]))
    const.append((pa.add(r_v[:, 1], isl[:, 1]), sigma[1]))
    a_env_ax = pa.add(r_env, iu[:, None, 0])
    a_env_v = pa.add(r_env, ix[1:, None, 3])
    a_env_r = pa.add(r_env, ix[1:, None, 5])
    const.append((pa.add(r_env, isl[:, None, 2]), -sigma[2]))
    const.append((pa.add(r_s, isl), 1.0))
    A_const = np.zeros(pa.count)
    for sl, val in const:
        A_const[sl] = val
    # structural placeholders for the first setup: any non-zero keeps OSQP's pattern honest
    A_init = A_const.copy()
    for sl in (a_A, a_B, a_road, a_env_ax, a_env_v, a_env_r):
        A_init[sl] = 1.0
    A0, A_perm = pa.csc((m, n), A_init)

    # ---- Hessian pattern, upper triangle (row ≤ col) ----
    pp = _Pattern()
    p_pos = pp.add(
        np.stack((ix[1:, 0], ix[1:, 0], ix[1:, 1]), axis=1),
        np.stack((ix[1:, 0], ix[1:, 1], ix[1:, 1]), axis=1),
    )
    p_diag = pp.add(ix[1:, 2:6], ix[1:, 2:6])
    p_u = pp.add(iu, iu)
    p_du = pp.add(iu[:-1], iu[1:])
    p_s = pp.add(isl, isl)
    P0, P_perm = pp.csc((n, n), np.ones(pp.count))

    # ---- dual shift: the multiplier of step k's row starts from step k+1's ----
    row_shift = np.arange(m, dtype=np.int64)
    for group in (r_dyn, r_u, r_rate, r_road, r_v, r_env, r_s):
        nxt = np.minimum(np.arange(H) + 1, H - 1)
        row_shift[group] = group[nxt]

    return _Layout(
        H=H,
        M=M,
        n=n,
        m=m,
        ix=ix,
        iu=iu,
        isl=isl,
        r_x0=r_x0,
        r_dyn=r_dyn,
        r_u=r_u,
        r_rate=r_rate,
        r_road=r_road,
        r_v=r_v,
        r_env=r_env,
        r_s=r_s,
        a_A=a_A,
        a_B=a_B,
        a_road=a_road,
        a_env_ax=a_env_ax,
        a_env_v=a_env_v,
        a_env_r=a_env_r,
        A_const=A_const,
        A_perm=A_perm,
        p_pos=p_pos,
        p_diag=p_diag,
        p_u=p_u,
        p_du=p_du,
        p_s=p_s,
        P_perm=P_perm,
        row_shift=row_shift,
        A0=A0,
        P0=P0,
    )


@dataclass(frozen=True)
class _QP:
    """One cycle's QP values (in triplet order for the matrices)."""

    Px: FloatArray  # CSC order
    q: FloatArray  # (n,)
    Ax: FloatArray  # CSC order
    lo: FloatArray  # (m,) lower bounds l
    hi: FloatArray  # (m,) upper bounds u
    A_dyn: FloatArray  # (H, 6, 6) A_k, for the x_0 row's dual warm start
