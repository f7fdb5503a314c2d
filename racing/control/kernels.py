"""Compiled inner loops of the CiLQR solver (S6.1–S6.6), numba ``@njit(cache=True)``.

A 6-state / 2-input horizon of H ≈ 25 steps is too small for numpy: each call costs ~1 µs,
more than its arithmetic, and one CiLQR iteration is hundreds of them. These kernels do the
same arithmetic in plain loops:

* the single-track model (:func:`st_rollout`, :func:`st_jacobians`, ``_euler``) is
  compiled in :mod:`racing.vehicle._kernels` and used here.
* :func:`cost`, :func:`derivatives`: J and its derivatives on x̃_k = [x_k, u_{k−1}]; the
  numpy reference is ``cilqr.objective._Objective`` (same formulas, tested equal).
* :func:`backward`, :func:`st_forward`: the backward pass and the line-search rollout of
  S6.6 (numpy reference: ``cilqr.solver._backward_numpy``).

Every formula is documented where the solver describes it (:mod:`racing.control.cilqr`);
this file only makes it fast. No fastmath: IEEE arithmetic, so results agree with the
numpy references to round-off. The CiLQR kernels sit in this one file: numba's on-disk
cache is invalidated by changes to the file of the function compiled only, so a kernel
calling a compiled function of another file keeps a stale copy of it. The single-track
model is the one exception (it belongs to the car, :mod:`racing.vehicle`): after editing
``racing/vehicle/_kernels.py`` delete this file's cache
(``racing/control/__pycache__/kernels.*.nb[ci]``).

Conventions: arrays float64 and C-contiguous; the model parameters θ (6,) are
``[m, I_z, l_f, l_r, C_f, C_r]`` (:data:`THETA`); the objective's constants travel as one
:class:`Objective`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from numba import njit

from racing._jit_geometry import wrap_angle_jit
from racing.vehicle._kernels import THETA, VX_MIN, _euler, st_jacobians, st_rollout

__all__ = [
    "THETA",
    "VX_MIN",
    "Objective",
    "all_finite",
    "backward",
    "cost",
    "derivatives",
    "exp_barrier",
    "path_weights",
    "st_evaluate",
    "st_forward",
    "st_jacobians",
    "st_line_search",
    "st_rollout",
    "warm_up",
]

FloatArray = npt.NDArray[np.float64]

_N = 8  # augmented state size: x (6) and u_{k−1} (2)


class Objective(NamedTuple):
    """The constants of J for one problem (``cilqr.objective._Objective.packed``); stage arrays are
    over k = 0..H−1, i.e. x_{k+1} and u_k."""

    x_ref: FloatArray  # (H, 6) x_1^ref … x_H^ref
    w: FloatArray  # (H, 6) diagonal state weights (0 on X, Y)
    W: FloatArray  # (H, 2, 2) position weight block
    u_ref: FloatArray  # (H, 2)
    n: FloatArray  # (H, 2) unit left normals n̂_k of x_1..x_H's reference points
    d_max: FloatArray  # (H,) [m] road upper bound on d_k
    d_min: FloatArray  # (H,) [m] road lower bound
    R: FloatArray  # (2,) diag of R
    P: FloatArray  # (2,) diag of P
    u_prev: FloatArray  # (2,) u_{−1}
    qx1: FloatArray  # (8,) q1 of the state bounds: v_x, v_y, r, road, each up then low
    qx2: FloatArray  # (8,) q2 of the state bounds
    x_lim: FloatArray  # (6,) c = ±x − lim of the v_x, v_y, r bounds (signs +, −, +, −, +, −)
    qu1: FloatArray  # (4,) q1 of the input bounds [a_x up, low, δ up, low]
    qu2: FloatArray  # (4,) q2 of the input bounds
    u_lim: FloatArray  # (4,) c = ±u − lim of the input bounds
    env: FloatArray  # (V, 5) E_t at grid speeds: v, a_x,acc, a_x,dec, a_y, c
    z_max: float  # barrier_z_max
    q1_env: float  # envelope barrier q1
    q2_env: float  # envelope barrier q2
    v_thr: float  # [m/s] envelope barrier off below
    p_env: float  # envelope exponent p; 0: the envelope's own c(v)
    composite: bool  # envelope_hessian == "composite"
    barriers: bool  # any barrier at all


# ---- objective ---------------------------------------------------------------------------
@njit(cache=True, error_model="numpy", inline="always")
def exp_barrier(c: float, q1: float, q2: float, z_max: float) -> tuple[float, float, float]:
    """(B, ∂B/∂c, ∂²B/∂c²) of ``cilqr.exp_barrier`` for one constraint value."""
    z = q2 * c
    e = q1 * math.exp(min(z, z_max))
    dz = max(z - z_max, 0.0)
    return e * (1.0 + dz * (1.0 + 0.5 * dz)), q2 * e * (1.0 + dz), q2 * q2 * e


@njit(cache=True, error_model="numpy", inline="always")
def _limits(env: FloatArray, v: float) -> tuple[float, float, float, float]:
    """E_t at speed v: (a_x,acc, a_x,dec, a_y, c), linear between the grid speeds and held
    past its ends (``Envelope.limits``, np.interp)."""
    V = env.shape[0]
    if not v > env[0, 0]:  # below the grid (NaN: as np.interp would, NaN out)
        if v != v:
            return v, v, v, v
        return env[0, 1], env[0, 2], env[0, 3], env[0, 4]
    if v >= env[V - 1, 0]:
        return env[V - 1, 1], env[V - 1, 2], env[V - 1, 3], env[V - 1, 4]
    lo, hi = 0, V - 1  # env[lo, 0] < v < env[hi, 0]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if env[mid, 0] <= v:
            lo = mid
        else:
            hi = mid
    t = (v - env[lo, 0]) / (env[hi, 0] - env[lo, 0])
    return (
        env[lo, 1] + t * (env[hi, 1] - env[lo, 1]),
        env[lo, 2] + t * (env[hi, 2] - env[lo, 2]),
        env[lo, 3] + t * (env[hi, 3] - env[lo, 3]),
        env[lo, 4] + t * (env[hi, 4] - env[lo, 4]),
    )


@njit(cache=True, error_model="numpy", inline="always")
def _envelope(
    vx: float, r: float, a_x: float, o: Objective
) -> tuple[float, float, float, float, float, float]:
    """c_lim on (x_k, u_{k−1}) and (∂c/∂a_x, ∂c/∂v_x, ∂c/∂r, ∂²c/∂a_x², ∂²c/∂a_y²)
    (``cilqr.objective._Objective.envelope_constraint``); c = −1, zeros below v_thr."""
    if abs(vx) < o.v_thr:
        return -1.0, 0.0, 0.0, 0.0, 0.0, 0.0
    acc, dec, ay_max, c_grid = _limits(o.env, vx)
    ax_max = acc if a_x >= 0.0 else dec
    a_y = vx * r
    pe = o.p_env if o.p_env > 0.0 else c_grid
    if o.p_env == 2.0:
        sx, sy = a_x / ax_max, a_y / ay_max
        c = sx * sx + sy * sy - 1.0
        g_ax = 2.0 * sx / ax_max
        g_ay = 2.0 * sy / ay_max
        h_ax = 2.0 / (ax_max * ax_max)
        h_ay = 2.0 / (ay_max * ay_max)
    else:
        sx, sy = abs(a_x) / ax_max, abs(a_y) / ay_max
        c = sx**pe + sy**pe - 1.0
        g_ax = pe * sx ** (pe - 1.0) * np.sign(a_x) / ax_max
        g_ay = pe * sy ** (pe - 1.0) * np.sign(a_y) / ay_max
        h_ax = pe * (pe - 1.0) * max(sx, 1e-3) ** (pe - 2.0) / (ax_max * ax_max)
        h_ay = pe * (pe - 1.0) * max(sy, 1e-3) ** (pe - 2.0) / (ay_max * ay_max)
    return c, g_ax, g_ay * r, g_ay * vx, h_ax, h_ay


@njit(cache=True, error_model="numpy")
def path_weights(n: FloatArray, q_lat: float, q_lon: float) -> FloatArray:
    """W_k = q_lat n̂_k n̂_kᵀ + q_lon t̂_k t̂_kᵀ (H, 2, 2), t̂ = (n_y, −n_x), from n (H, 2)."""
    H = n.shape[0]
    W = np.empty((H, 2, 2))
    for k in range(H):
        nx, ny = n[k, 0], n[k, 1]
        W[k, 0, 0] = q_lat * nx * nx + q_lon * ny * ny
        W[k, 0, 1] = W[k, 1, 0] = q_lat * nx * ny - q_lon * ny * nx
        W[k, 1, 1] = q_lat * ny * ny + q_lon * nx * nx
    return W


@njit(cache=True, error_model="numpy")
def cost(X: FloatArray, U: FloatArray, o: Objective) -> float:
    """J (eq. supp_control_cost_decomp) of X (H+1, 6), U (H, 2)."""
    H = U.shape[0]
    z = o.z_max
    J = 0.0
    up0, up1 = o.u_prev[0], o.u_prev[1]
    for k in range(H):
        x = X[k + 1]
        xr = o.x_ref[k]
        e0, e1 = x[0] - xr[0], x[1] - xr[1]
        W = o.W[k]
        J += e0 * (W[0, 0] * e0 + W[0, 1] * e1) + e1 * (W[1, 0] * e0 + W[1, 1] * e1)
        e2 = wrap_angle_jit(x[2] - xr[2])
        J += o.w[k, 2] * e2 * e2
        for i in range(3, 6):
            e = x[i] - xr[i]
            J += o.w[k, i] * e * e
        u0, u1 = U[k, 0], U[k, 1]
        r0, r1 = u0 - o.u_ref[k, 0], u1 - o.u_ref[k, 1]
        d0, d1 = u0 - up0, u1 - up1
        J += o.R[0] * r0 * r0 + o.R[1] * r1 * r1 + o.P[0] * d0 * d0 + o.P[1] * d1 * d1
        up0, up1 = u0, u1
        if o.barriers:
            for j in range(3):  # v_x, v_y, r bounds
                v = x[3 + j]
                J += exp_barrier(v - o.x_lim[2 * j], o.qx1[2 * j], o.qx2[2 * j], z)[0]
                J += exp_barrier(-v - o.x_lim[2 * j + 1], o.qx1[2 * j + 1], o.qx2[2 * j + 1], z)[0]
            d = o.n[k, 0] * (x[0] - xr[0]) + o.n[k, 1] * (x[1] - xr[1])
            J += exp_barrier(d - o.d_max[k], o.qx1[6], o.qx2[6], z)[0]
            J += exp_barrier(o.d_min[k] - d, o.qx1[7], o.qx2[7], z)[0]
            J += exp_barrier(u0 - o.u_lim[0], o.qu1[0], o.qu2[0], z)[0]
            J += exp_barrier(-u0 - o.u_lim[1], o.qu1[1], o.qu2[1], z)[0]
            J += exp_barrier(u1 - o.u_lim[2], o.qu1[2], o.qu2[2], z)[0]
            J += exp_barrier(-u1 - o.u_lim[3], o.qu1[3], o.qu2[3], z)[0]
            c_env = _envelope(x[3], x[5], u0, o)[0]
            J += exp_barrier(c_env, o.q1_env, o.q2_env, z)[0]
    return J


@njit(cache=True, error_model="numpy")
def derivatives(
    X: FloatArray, U: FloatArray, o: Objective
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """l_x (H+1, 8), l_xx (H+1, 8, 8), l_u (H, 2), l_uu (H, 2, 2), l_ux (H, 2, 8) at X, U
    (``cilqr.CostDerivatives``)."""
    H = U.shape[0]
    z = o.z_max
    l_x = np.zeros((H + 1, _N))
    l_xx = np.zeros((H + 1, _N, _N))
    l_u = np.empty((H, 2))
    l_uu = np.zeros((H, 2, 2))
    l_ux = np.zeros((H, 2, _N))
    up0, up1 = o.u_prev[0], o.u_prev[1]
    for k in range(H):
        x = X[k + 1]
        xr = o.x_ref[k]
        W = o.W[k]
        gx, gxx = l_x[k + 1], l_xx[k + 1]
        # tracking on x_{k+1}
        e0, e1 = x[0] - xr[0], x[1] - xr[1]
        gx[0] = 2.0 * (W[0, 0] * e0 + W[0, 1] * e1)
        gx[1] = 2.0 * (W[1, 0] * e0 + W[1, 1] * e1)
        gx[2] = 2.0 * o.w[k, 2] * wrap_angle_jit(x[2] - xr[2])
        for i in range(3, 6):
            gx[i] = 2.0 * o.w[k, i] * (x[i] - xr[i])
        for i in range(2):
            for j in range(2):
                gxx[i, j] = 2.0 * W[i, j]
        for i in range(2, 6):
            gxx[i, i] = 2.0 * o.w[k, i]
        # R on u_k − u_ref, P on u_k − u_{k−1} (u_{k−1} = x̃_k[6:8])
        u0, u1 = U[k, 0], U[k, 1]
        d0, d1 = u0 - up0, u1 - up1
        up0, up1 = u0, u1
        l_u[k, 0] = 2.0 * o.R[0] * (u0 - o.u_ref[k, 0]) + 2.0 * o.P[0] * d0
        l_u[k, 1] = 2.0 * o.R[1] * (u1 - o.u_ref[k, 1]) + 2.0 * o.P[1] * d1
        l_x[k, 6] -= 2.0 * o.P[0] * d0
        l_x[k, 7] -= 2.0 * o.P[1] * d1
        l_xx[k, 6, 6] += 2.0 * o.P[0]
        l_xx[k, 7, 7] += 2.0 * o.P[1]
        l_uu[k, 0, 0] = 2.0 * (o.R[0] + o.P[0])
        l_uu[k, 1, 1] = 2.0 * (o.R[1] + o.P[1])
        l_ux[k, 0, 6] = -2.0 * o.P[0]
        l_ux[k, 1, 7] = -2.0 * o.P[1]
        if not o.barriers:
            continue
        # state boxes on x_{k+1}
        for j in range(3):
            v = x[3 + j]
            _, a1, a2 = exp_barrier(v - o.x_lim[2 * j], o.qx1[2 * j], o.qx2[2 * j], z)
            _, b1, b2 = exp_barrier(-v - o.x_lim[2 * j + 1], o.qx1[2 * j + 1], o.qx2[2 * j + 1], z)
            gx[3 + j] += a1 - b1
            gxx[3 + j, 3 + j] += a2 + b2
        nx, ny = o.n[k, 0], o.n[k, 1]
        d = nx * e0 + ny * e1
        _, a1, a2 = exp_barrier(d - o.d_max[k], o.qx1[6], o.qx2[6], z)
        _, b1, b2 = exp_barrier(o.d_min[k] - d, o.qx1[7], o.qx2[7], z)
        gx[0] += (a1 - b1) * nx
        gx[1] += (a1 - b1) * ny
        s = a2 + b2
        gxx[0, 0] += s * nx * nx
        gxx[0, 1] += s * nx * ny
        gxx[1, 0] += s * ny * nx
        gxx[1, 1] += s * ny * ny
        # input boxes on u_k
        _, a1, a2 = exp_barrier(u0 - o.u_lim[0], o.qu1[0], o.qu2[0], z)
        _, b1, b2 = exp_barrier(-u0 - o.u_lim[1], o.qu1[1], o.qu2[1], z)
        l_u[k, 0] += a1 - b1
        l_uu[k, 0, 0] += a2 + b2
        _, a1, a2 = exp_barrier(u1 - o.u_lim[2], o.qu1[2], o.qu2[2], z)
        _, b1, b2 = exp_barrier(-u1 - o.u_lim[3], o.qu1[3], o.qu2[3], z)
        l_u[k, 1] += a1 - b1
        l_uu[k, 1, 1] += a2 + b2
        # envelope on x̃_{k+1} = [x_{k+1}, u_k] over (v_x, r, a_x) = x̃[3, 5, 6]
        vx, r = x[3], x[5]
        c, c_ax, c_vx, c_r, h_ax, h_ay = _envelope(vx, r, u0, o)
        _, s1, s2 = exp_barrier(c, o.q1_env, o.q2_env, z)
        g = (c_vx, c_r, c_ax)
        idx = (3, 5, 6)
        for i in range(3):
            gx[idx[i]] += s1 * g[i]
            for j in range(3):
                gxx[idx[i], idx[j]] += s2 * g[i] * g[j]
        if o.composite:  # PSD part of q2 B ∇²c: h_ay ∇a_y ∇a_yᵀ, ∇a_y = (r, v_x); h_ax
            wa = (r, vx)
            for i in range(2):
                for j in range(2):
                    gxx[idx[i], idx[j]] += s1 * h_ay * (wa[i] * wa[j])
            gxx[6, 6] += s1 * h_ax
    return l_x, l_xx, l_u, l_uu, l_ux


# ---- backward pass and line-search rollout -----------------------------------------------
@njit(cache=True, error_model="numpy")
def backward(
    A: FloatArray,
    B: FloatArray,
    l_x: FloatArray,
    l_xx: FloatArray,
    l_u: FloatArray,
    l_uu: FloatArray,
    l_ux: FloatArray,
    lam: float,
) -> tuple[bool, FloatArray, FloatArray, float, float]:
    """The backward pass of S6.6 on x̃ = [x, u_{k−1}] (``cilqr.solver._backward_numpy``).

    With z = [x̃, u] (10,) and F_k = [Ã_k, B̃_k] (8, 10), Ã_k = [[A_k, 0], [0, 0]],
    B̃_k = [[B_k], [I]]: Q_z = l_z + F_kᵀ V_x, Q_zz = l_zz + F_kᵀ V_xx F_k (by blocks, F_k's
    zeros skipped); d, K from
    (Q_uu + λI)⁻¹ (2 × 2, by hand); V_xx = Tᵀ Q_zz T, V_x = Tᵀ (Q_z + Q_zz[:, u] d), T = [I; K].

    Returns (ok, K (H, 2, 8), d (H, 2), Σ dᵀQ_u, Σ dᵀQ_uu d); ok is False when Q_uu + λI is
    not positive definite at some k.
    """
    H = A.shape[0]
    NZ = _N + 2
    K = np.zeros((H, 2, _N))
    d = np.zeros((H, 2))
    V_x = l_x[H].copy()
    V_xx = l_xx[H].copy()
    M = np.empty((6, _N))  # [V_11 A, V_11 B + V_12] with V_xx = [[V_11, V_12], [V_21, V_22]]
    Q_zz = np.empty((NZ, NZ))
    Q_z = np.empty(NZ)
    dJ1 = dJ2 = 0.0
    for k in range(H - 1, -1, -1):
        # F_kᵀ V F_k by blocks over z = [x (6), u_{k−1} (2), u (2)]: the u_{k−1} rows and
        # columns of F_k are zero, so Q_xx[x, x] = Aᵀ V_11 A, Q_zz[x, u] = Aᵀ (V_11 B + V_12),
        # Q_zz[u, u] = Bᵀ (V_11 B + V_12) + V_21 B + V_22; Q_z[x] = Aᵀ V_x[:6],
        # Q_z[u] = Bᵀ V_x[:6] + V_x[6:]
        Ak, Bk = A[k], B[k]
        for i in range(6):
            for j in range(6):
                acc = 0.0
                for m in range(6):
                    acc += V_xx[i, m] * Ak[m, j]
                M[i, j] = acc
            for j in range(2):
                acc = V_xx[i, 6 + j]
                for m in range(6):
                    acc += V_xx[i, m] * Bk[m, j]
                M[i, 6 + j] = acc
        Q_zz[:] = 0.0
        for i in range(6):
            acc = 0.0
            for m in range(6):
                acc += Ak[m, i] * V_x[m]
            Q_z[i] = acc
            for j in range(6):
                acc = 0.0
                for m in range(6):
                    acc += Ak[m, i] * M[m, j]
                Q_zz[i, j] = acc
            for j in range(2):
                acc = 0.0
                for m in range(6):
                    acc += Ak[m, i] * M[m, 6 + j]
                Q_zz[i, 8 + j] = acc
                Q_zz[8 + j, i] = acc
        Q_z[6] = Q_z[7] = 0.0
        for a in range(2):
            acc = V_x[6 + a]
            for m in range(6):
                acc += Bk[m, a] * V_x[m]
            Q_z[8 + a] = acc
            for b in range(2):
                acc = V_xx[6 + a, 6 + b]
                for m in range(6):
                    acc += Bk[m, a] * M[m, 6 + b] + V_xx[6 + a, m] * Bk[m, b]
                Q_zz[8 + a, 8 + b] = acc
        for i in range(_N):
            Q_z[i] += l_x[k, i]
            for j in range(_N):
                Q_zz[i, j] += l_xx[k, i, j]
        for a in range(2):
            Q_z[8 + a] += l_u[k, a]
            for j in range(_N):
                Q_zz[8 + a, j] += l_ux[k, a, j]
                Q_zz[j, 8 + a] += l_ux[k, a, j]
            for b in range(2):
                Q_zz[8 + a, 8 + b] += l_uu[k, a, b]
        # (Q_uu + λI)⁻¹ of the symmetrised 2 × 2 block
        q00, q11 = Q_zz[8, 8], Q_zz[9, 9]
        q01 = 0.5 * (Q_zz[8, 9] + Q_zz[9, 8])
        a_, c_ = q00 + lam, q11 + lam
        det = a_ * c_ - q01 * q01
        if not (a_ > 0.0 and det > 0.0):
            return False, K, d, 0.0, 0.0
        g0, g1 = Q_z[8], Q_z[9]
        d0 = (q01 * g1 - c_ * g0) / det
        d1 = (q01 * g0 - a_ * g1) / det
        dJ1 += d0 * g0 + d1 * g1
        dJ2 += d0 * d0 * q00 + 2.0 * d0 * d1 * q01 + d1 * d1 * q11
        i00, i01, i11 = -c_ / det, q01 / det, -a_ / det
        for j in range(_N):
            K[k, 0, j] = i00 * Q_zz[8, j] + i01 * Q_zz[9, j]
            K[k, 1, j] = i01 * Q_zz[8, j] + i11 * Q_zz[9, j]
        d[k, 0], d[k, 1] = d0, d1
        # V_x = Tᵀ (Q_z + Q_zz[:, u] d); V_xx = Tᵀ Q_zz T with T = [I; K]
        for i in range(NZ):
            Q_z[i] += Q_zz[i, 8] * d0 + Q_zz[i, 9] * d1
        for i in range(_N):
            V_x[i] = Q_z[i] + K[k, 0, i] * Q_z[8] + K[k, 1, i] * Q_z[9]
        for i in range(NZ):  # Q_zz[:, :8] ← Q_zz T (10, 8), in place
            for j in range(_N):
                Q_zz[i, j] += Q_zz[i, 8] * K[k, 0, j] + Q_zz[i, 9] * K[k, 1, j]
        for i in range(_N):
            for j in range(_N):
                V_xx[i, j] = Q_zz[i, j] + K[k, 0, i] * Q_zz[8, j] + K[k, 1, i] * Q_zz[9, j]
    return True, K, d, dJ1, dJ2


@njit(cache=True, error_model="numpy")
def st_forward(
    X: FloatArray,
    U: FloatArray,
    K: FloatArray,
    d: FloatArray,
    alpha: float,
    gamma: float,
    th: FloatArray,
    h: float,
    n: int,
    o: Objective,
) -> tuple[FloatArray, FloatArray, float]:
    """u_k^new = u_k + α d_k + γ K_k (x̃_k^new − x̃_k) (eq. supp_cilqr_update) rolled out on
    the single-track model; returns X_new (H+1, 6), U_new (H, 2), J⁺ (inf if not finite)."""
    H = U.shape[0]
    X_new = np.empty_like(X)
    U_new = np.empty_like(U)
    x = X[0].copy()
    X_new[0] = x
    du0 = du1 = 0.0  # u_{k−1}^new − u_{k−1}
    for k in range(H):
        u0 = U[k, 0] + alpha * d[k, 0] + gamma * (K[k, 0, 6] * du0 + K[k, 0, 7] * du1)
        u1 = U[k, 1] + alpha * d[k, 1] + gamma * (K[k, 1, 6] * du0 + K[k, 1, 7] * du1)
        for i in range(6):
            e = x[i] - X[k, i]
            u0 += gamma * K[k, 0, i] * e
            u1 += gamma * K[k, 1, i] * e
        du0, du1 = u0 - U[k, 0], u1 - U[k, 1]
        U_new[k, 0], U_new[k, 1] = u0, u1
        _euler(x, u0, u1, th, h, n)
        X_new[k + 1] = x
        if not math.isfinite(x[0] + x[1] + x[2] + x[3] + x[4] + x[5] + u0 + u1):
            U_new[k + 1 :] = np.nan  # a diverging trial
            X_new[k + 2 :] = np.nan
            return X_new, U_new, np.inf
    J = cost(X_new, U_new, o)
    return X_new, U_new, J if math.isfinite(J) else np.inf


@njit(cache=True, error_model="numpy")
def st_evaluate(
    x0: FloatArray, U: FloatArray, th: FloatArray, h: float, n: int, o: Objective
) -> tuple[FloatArray, float]:
    """X (H+1, 6) of :func:`st_rollout` and its J (inf if not finite)."""
    X = st_rollout(x0, U, th, h, n)
    if not np.isfinite(X).all():
        return X, np.inf
    J = cost(X, U, o)
    return X, J if math.isfinite(J) else np.inf


@njit(cache=True, error_model="numpy")
def st_line_search(
    X: FloatArray,
    U: FloatArray,
    K: FloatArray,
    d: FloatArray,
    J: float,
    alphas: FloatArray,
    gamma: float,
    th: FloatArray,
    h: float,
    n: int,
    o: Objective,
) -> tuple[int, FloatArray, FloatArray, float]:
    """:func:`st_forward` for α = alphas[0], alphas[1], … until J⁺ < J; returns the index of
    the accepted α (−1: none) and its X_new, U_new, J⁺ (the last trial's when none)."""
    X_new, U_new, J_new = X, U, np.inf
    for i in range(alphas.shape[0]):
        X_new, U_new, J_new = st_forward(X, U, K, d, alphas[i], gamma, th, h, n, o)
        if J_new < J:
            return i, X_new, U_new, J_new
    return -1, X_new, U_new, J_new


@njit(cache=True)
def all_finite(a: FloatArray) -> bool:
    """No NaN or ±inf in ``a`` (any shape)."""
    for v in a.flat:  # noqa: SIM110 (a compiled loop, no generator)
        if not math.isfinite(v):
            return False
    return True


_warm = False


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel of this file once per process, on a
    2-step problem with the argument types the solver passes, so that the first solve is not
    the one that pays for it (~0.4 s from the cache, tens of seconds on a first compile)."""
    global _warm
    if _warm:
        return
    H = 2
    z = np.zeros
    o = Objective(
        x_ref=z((H, 6)), w=z((H, 6)), W=z((H, 2, 2)), u_ref=z((H, 2)), n=z((H, 2)),
        d_max=np.ones(H), d_min=-np.ones(H), R=z(2), P=z(2), u_prev=z(2),
        qx1=z(8), qx2=z(8), x_lim=np.ones(6), qu1=z(4), qu2=z(4), u_lim=np.ones(4),
        env=np.array([[0.0, 1.0, 1.0, 1.0, 2.0], [1.0, 1.0, 1.0, 1.0, 2.0]]),
        z_max=5.0, q1_env=1.0, q2_env=1.0, v_thr=2.0, p_env=2.0, composite=True, barriers=True,
    )  # fmt: skip
    th = np.ones(6)
    x0, U = np.zeros(6), np.zeros((H, 2))
    X = st_rollout(x0, U, th, 0.1, 1)
    A, B = st_jacobians(X[:-1], U, th, 0.1, 1)
    cost(X, U, o)
    l_x, l_xx, l_u, l_uu, l_ux = derivatives(X, U, o)
    _, K, d, _, _ = backward(A, B, l_x, l_xx, l_u, l_uu, l_ux, 1.0)
    st_forward(X, U, K, d, 1.0, 1.0, th, 0.1, 1, o)
    st_evaluate(x0, U, th, 0.1, 1, o)
    st_line_search(X, U, K, d, 1.0, np.ones(2), 1.0, th, 0.1, 1, o)
    for a in (x0, U, A):
        all_finite(a)
    path_weights(U, 1.0, 1.0)
    _warm = True
