"""The single-track model (S6.1) compiled with numba ``@njit(cache=True)``.

Same arithmetic as the numpy reference in :mod:`racing.vehicle.single_track` (eq.
supp_dyn_system, explicit Euler substeps eq. supp_euler, Jacobians eq.
supp_discrete_jacobians) in plain loops: a 6-state horizon of H ≈ 25 steps is too small for
numpy. ``single_track.step``/``rollout`` call :func:`st_rollout`; the CiLQR kernels
(:mod:`racing.control.kernels`) inline :func:`_euler` and call :func:`st_jacobians`.

Numba's on-disk cache is keyed on the file of the function compiled only: after editing this
file, delete ``racing/control/__pycache__/kernels.*.nb[ci]`` too (the CiLQR kernels keep a
compiled copy of what they call from here). No fastmath: IEEE arithmetic, so results agree
with the numpy reference to round-off.

Conventions: arrays float64 and C-contiguous; θ (6,) is ``[m, I_z, l_f, l_r, C_f, C_r]``
(:data:`THETA`).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

__all__ = ["THETA", "VX_MIN", "st_jacobians", "st_rollout"]

FloatArray = npt.NDArray[np.float64]

VX_MIN = 1.0  # [m/s] floor of the slip-angle denominator v̄_x = max(v_x, VX_MIN)
THETA = ("m", "I_z", "l_f", "l_r", "C_f", "C_r")  #: layout of the parameter vector θ (6,)


# ---- single-track model ------------------------------------------------------------------
@njit(cache=True, error_model="numpy", inline="always")
def _f_c(
    psi: float, vx: float, vy: float, r: float, a_x: float, delta: float, th: FloatArray
) -> tuple[float, float, float, float, float, float]:
    """f_c of eq. supp_dyn_system at one state (``dynamics.f_c`` per element)."""
    m, I_z, l_f, l_r, C_f, C_r = th[0], th[1], th[2], th[3], th[4], th[5]
    vxs = vx if vx > VX_MIN else VX_MIN
    F_yf = C_f * (delta - math.atan2(vy + l_f * r, vxs))
    F_yr = -C_r * math.atan2(vy - l_r * r, vxs)
    c, s, cd = math.cos(psi), math.sin(psi), math.cos(delta)
    return (
        vx * c - vy * s,
        vx * s + vy * c,
        r,
        a_x + vy * r,
        (F_yf * cd + F_yr) / m - vx * r,
        (l_f * F_yf * cd - l_r * F_yr) / I_z,
    )


@njit(cache=True, error_model="numpy", inline="always")
def _euler(x: FloatArray, a_x: float, delta: float, th: FloatArray, h: float, n: int) -> None:
    """``n`` Euler steps of ``h`` applied to x (6,) in place."""
    X, Y, psi, vx, vy, r = x[0], x[1], x[2], x[3], x[4], x[5]
    for _ in range(n):
        dX, dY, dpsi, dvx, dvy, dr = _f_c(psi, vx, vy, r, a_x, delta, th)
        X += h * dX
        Y += h * dY
        psi += h * dpsi
        vx += h * dvx
        vy += h * dvy
        r += h * dr
    x[0], x[1], x[2], x[3], x[4], x[5] = X, Y, psi, vx, vy, r


@njit(cache=True, error_model="numpy")
def st_rollout(x0: FloatArray, U: FloatArray, th: FloatArray, h: float, n: int) -> FloatArray:
    """X (H+1, 6) from x0 (6,) under U (H, 2), ``n`` Euler substeps of ``h`` per step."""
    H = U.shape[0]
    X = np.empty((H + 1, 6))
    x = x0.copy()
    X[0] = x
    for k in range(H):
        _euler(x, U[k, 0], U[k, 1], th, h, n)
        X[k + 1] = x
    return X


@njit(cache=True, error_model="numpy", inline="always")
def _jacobian_c(
    psi: float,
    vx: float,
    vy: float,
    r: float,
    delta: float,
    th: FloatArray,
    h: float,
    A_j: FloatArray,
    Bc: FloatArray,
) -> None:
    """A_j = I + h ∂f_c/∂x (6, 6) and Bc = ∂f_c/∂u (6, 2) at one state, per
    ``dynamics.jacobians_c`` (eqs. supp_A_jacobian, supp_A_pos, supp_B_jacobian)."""
    m, I_z, l_f, l_r, C_f, C_r = th[0], th[1], th[2], th[3], th[4], th[5]
    on = vx > VX_MIN
    vxs = vx if on else VX_MIN
    num_f = vy + l_f * r
    num_r = vy - l_r * r
    D_f = vxs * vxs + num_f * num_f
    D_r = vxs * vxs + num_r * num_r
    F_yf = C_f * (delta - math.atan2(num_f, vxs))
    dFf_dvx = C_f * num_f / D_f if on else 0.0
    dFf_dvy = -C_f * vxs / D_f
    dFf_dr = -C_f * l_f * vxs / D_f
    dFr_dvx = C_r * num_r / D_r if on else 0.0
    dFr_dvy = -C_r * vxs / D_r
    dFr_dr = C_r * l_r * vxs / D_r
    c, s = math.cos(psi), math.sin(psi)
    cd, sd = math.cos(delta), math.sin(delta)
    A_j[:] = 0.0
    for i in range(6):
        A_j[i, i] = 1.0
    A_j[0, 2] = h * (-vx * s - vy * c)
    A_j[0, 3] = h * c
    A_j[0, 4] = h * -s
    A_j[1, 2] = h * (vx * c - vy * s)
    A_j[1, 3] = h * s
    A_j[1, 4] = h * c
    A_j[2, 5] = h * 1.0
    A_j[3, 4] = h * r
    A_j[3, 5] = h * vy
    A_j[4, 3] = h * ((cd * dFf_dvx + dFr_dvx) / m - r)
    A_j[4, 4] = 1.0 + h * ((cd * dFf_dvy + dFr_dvy) / m)
    A_j[4, 5] = h * ((cd * dFf_dr + dFr_dr) / m - vx)
    A_j[5, 3] = h * ((l_f * cd * dFf_dvx - l_r * dFr_dvx) / I_z)
    A_j[5, 4] = h * ((l_f * cd * dFf_dvy - l_r * dFr_dvy) / I_z)
    A_j[5, 5] = 1.0 + h * ((l_f * cd * dFf_dr - l_r * dFr_dr) / I_z)
    G = C_f * cd - sd * F_yf
    Bc[:] = 0.0
    Bc[3, 0] = 1.0
    Bc[4, 1] = G / m
    Bc[5, 1] = l_f * G / I_z


@njit(cache=True, error_model="numpy")
def st_jacobians(
    X: FloatArray, U: FloatArray, th: FloatArray, h: float, n: int
) -> tuple[FloatArray, FloatArray]:
    """A (H, 6, 6), B (H, 6, 2) of ``n`` Euler substeps of ``h`` at X (H, 6), U (H, 2):
    ``A_k = Π_j (I + h A_c^j)``, ``B_k = Σ_j (Π_{i>j} (I + h A_c^i)) h B_c^j`` over the
    intermediate states (``dynamics.jacobians_batch``)."""
    H = X.shape[0]
    A = np.empty((H, 6, 6))
    B = np.empty((H, 6, 2))
    A_j = np.empty((6, 6))
    Bc = np.empty((6, 2))
    Ak = np.empty((6, 6))
    Bk = np.empty((6, 2))
    x = np.empty(6)
    for k in range(H):
        x[:] = X[k]
        a_x, delta = U[k, 0], U[k, 1]
        for j in range(n):
            _jacobian_c(x[2], x[3], x[4], x[5], delta, th, h, A_j, Bc)
            if j == 0:
                Ak[:] = A_j
                for i in range(6):
                    Bk[i, 0] = h * Bc[i, 0]
                    Bk[i, 1] = h * Bc[i, 1]
            else:  # A_k ← A_j A_k, B_k ← A_j B_k + h B_c (the old products are in A[k], B[k])
                A[k] = Ak
                B[k] = Bk
                for i in range(6):
                    for c in range(6):
                        acc = 0.0
                        for m in range(6):
                            acc += A_j[i, m] * A[k, m, c]
                        Ak[i, c] = acc
                    for c in range(2):
                        acc = h * Bc[i, c]
                        for m in range(6):
                            acc += A_j[i, m] * B[k, m, c]
                        Bk[i, c] = acc
            if j + 1 < n:
                _euler(x, a_x, delta, th, h, 1)
        A[k] = Ak
        B[k] = Bk
    return A, B
