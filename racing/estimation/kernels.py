"""Compiled inner loops of the filter (numba): SO(3), propagation, QR, updates (S2.1–S2.4).

The filter works on 3-vectors and 18 × 18 factors, where numpy's ~1 µs per call costs
more than the arithmetic; these kernels do the same arithmetic in plain loops. The
documented entry points are :mod:`~racing.estimation.so3`,
:mod:`~racing.estimation.measurements`, :mod:`~racing.estimation.factor` and
:mod:`~racing.estimation.eskf`, which call into this module; it holds the only copy of
each formula.

All compiled code sits in this one file on purpose: numba's on-disk cache (``cache=True``)
is invalidated by changes to the file of the function compiled only, so a kernel calling
a compiled function of another file would keep a stale copy of it.

Conventions (docs/conventions.md): rotations map body to world, orientation errors are
right perturbations ``R = R̂ Exp(δθ)``; error state ``δx = [δθ, δp, δv, δb_g, δb_a, δg]``
(18,). Arrays are float64 and C-contiguous; integer arrays int64.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit, types

from racing._jit_geometry import wrap_angle_jit

__all__ = [
    "KIND_BODY_VELOCITY",
    "KIND_POSITION",
    "KIND_YAW",
    "N_BUF",
    "N_TABLE",
    "block_nis",
    "ensemble_residuals",
    "exp",
    "hat",
    "inject",
    "predict_into",
    "propagate",
    "qr_r_inplace",
    "residual_into",
    "right_jacobian",
    "sqrt_block_nis",
    "sqrt_propagate",
    "sqrt_step",
    "sqrt_update",
    "yaw",
    "yaw_jacobian",
]

KIND_POSITION, KIND_YAW, KIND_BODY_VELOCITY = 0, 1, 2  # measurements.Kind, as integers
N_BUF = 24  # the packed nominal state (24,): R (row-major, 9), p, v, b_g, b_a, g
N_TABLE = 8  # a measurement row (8,): kind, component, z, σ, offset [rad], lever ℓ (3) [m]


# ---- SO(3) (S2.1) ------------------------------------------------------------------------
@njit(cache=True)
def hat(w):
    """(3, 3) skew-symmetric matrix of w (3,): ``hat(a) @ b = a × b``."""
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2] = -w[2], w[1]
    K[1, 0], K[1, 2] = w[2], -w[0]
    K[2, 0], K[2, 1] = -w[1], w[0]
    return K


@njit(cache=True)
def _coefficients(theta2):
    """``sin θ/θ, (1 − cos θ)/θ², (θ − sin θ)/θ³`` of θ² (series below θ = 1e-6)."""
    if theta2 < 1e-12:
        return 1.0, 0.5, 1.0 / 6.0
    theta = math.sqrt(theta2)
    s, c = math.sin(theta), math.cos(theta)
    return s / theta, (1.0 - c) / theta2, (theta - s) / (theta2 * theta)


@njit(cache=True)
def _matmul3(A, B):
    C = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
    return C


@njit(cache=True)
def _matvec3(A, x):
    return np.array(
        [
            A[0, 0] * x[0] + A[0, 1] * x[1] + A[0, 2] * x[2],
            A[1, 0] * x[0] + A[1, 1] * x[1] + A[1, 2] * x[2],
            A[2, 0] * x[0] + A[2, 1] * x[1] + A[2, 2] * x[2],
        ]
    )


@njit(cache=True)
def _series(phi, a, b):
    """``I + a φ^ + b (φ^)²`` (3, 3)."""
    K = hat(phi)
    K2 = _matmul3(K, K)
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            M[i, j] = a * K[i, j] + b * K2[i, j] + (1.0 if i == j else 0.0)
    return M


@njit(cache=True)
def exp(phi):
    """Exp (3, 3) of a rotation vector φ (3,) [rad] (Rodrigues)."""
    c1, c2, _c3 = _coefficients(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    return _series(phi, c1, c2)


@njit(cache=True)
def right_jacobian(phi):
    """J_r(φ) (3, 3) ``= I − (1 − cos θ)/θ² φ^ + (θ − sin θ)/θ³ (φ^)²``."""
    _c1, c2, c3 = _coefficients(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    return _series(phi, -c2, c3)


@njit(cache=True)
def yaw(R):
    """ψ = atan2(R10, R00) [rad], in (−π, π]."""
    return math.atan2(R[1, 0], R[0, 0])


@njit(cache=True)
def yaw_jacobian(R):
    """∂ψ/∂δθ (3,) at δθ = 0; column 0 of ``R̂ δθ^`` is ``R̂[:, 1] δθ_z − R̂[:, 2] δθ_y``."""
    n = R[0, 0] ** 2 + R[1, 0] ** 2
    J = np.empty(3)
    J[0] = 0.0
    J[1] = (R[1, 0] * R[0, 2] - R[0, 0] * R[1, 2]) / n
    J[2] = (R[0, 0] * R[1, 1] - R[1, 0] * R[0, 1]) / n
    return J


@njit(cache=True)
def _unpack_R(buf):
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = buf[3 * i + j]
    return R


@njit(cache=True)
def inject(buf, dx):
    """``x ⊞ δx`` of the packed state (24,), a new array: ``R Exp(δθ), p + δp, …``."""
    out = np.empty(N_BUF)
    Rn = _matmul3(_unpack_R(buf), exp(dx[0:3]))
    for i in range(3):
        for j in range(3):
            out[3 * i + j] = Rn[i, j]
    for i in range(15):
        out[9 + i] = buf[9 + i] + dx[3 + i]
    return out


# ---- propagation (eq. supp_disc_model) ---------------------------------------------------
@njit(cache=True)
def propagate(buf, omega_m, a_m, dt, F):
    """One IMU step of the packed state (24,): returns the new state (biases and gravity
    are constant) and fills the error transition F (18, 18) in place::

        R' = R Exp(ω̂ dt),  v' = v + (R â + g) dt,  p' = p + v dt + ½dt² (R â + g)
        δθ' = Exp(−ω̂ dt) δθ − J_r dt δb_g
        δp' = δp + dt δv + ½dt² (−R̂ â^ δθ − R̂ δb_a + δg)
        δv' = δv − R̂ â^ dt δθ − R̂ dt δb_a + dt δg

    with ``ω̂ = ω_m − b_g``, ``â = a_m − b_a``.
    """
    R = _unpack_R(buf)
    a = np.empty(3)
    phi = np.empty(3)
    for i in range(3):
        a[i] = a_m[i] - buf[18 + i]
        phi[i] = (omega_m[i] - buf[15 + i]) * dt
    c1, c2, c3 = _coefficients(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    E = _series(phi, c1, c2)  # Exp(ω̂ dt)
    Jr = _series(phi, -c2, c3)
    acc_w = _matvec3(R, a)
    Rn = _matmul3(R, E)
    h2 = 0.5 * dt * dt
    Ra = _matmul3(R, hat(a))
    for i in range(18):
        for j in range(18):
            F[i, j] = 1.0 if i == j else 0.0
    for i in range(3):
        F[3 + i, 6 + i] = dt
        F[3 + i, 15 + i] = h2
        F[6 + i, 15 + i] = dt
        for j in range(3):
            F[i, j] = E[j, i]  # Exp(−ω̂ dt) = Exp(ω̂ dt)ᵀ
            F[i, 9 + j] = -dt * Jr[i, j]
            F[3 + i, j] = -h2 * Ra[i, j]
            F[3 + i, 12 + j] = -h2 * R[i, j]
            F[6 + i, j] = -dt * Ra[i, j]
            F[6 + i, 12 + j] = -dt * R[i, j]
    out = np.empty(N_BUF)
    for i in range(3):
        for j in range(3):
            out[3 * i + j] = Rn[i, j]
        acc = acc_w[i] + buf[21 + i]
        out[9 + i] = buf[9 + i] + buf[12 + i] * dt + h2 * acc
        out[12 + i] = buf[12 + i] + acc * dt
    for i in range(15, N_BUF):
        out[i] = buf[i]
    return out


# ---- square-root covariance (eq. supp_factorized_cov) ------------------------------------
@njit(cache=True)
def qr_r_inplace(A):
    """Householder QR of A (r, k), r ≥ k, in place: afterwards ``A[:k]`` is the upper
    triangular U with ``Uᵀ U = Aᵀ A`` and ``A[k:]`` is zero. Rows that are zero in the
    column being reduced are skipped (the stacks here are sparse)."""
    r, k = A.shape
    v = np.empty(r)
    rows = np.empty(r, np.int64)
    for j in range(k):
        m = 0
        s = 0.0
        for i in range(j + 1, r):
            x = A[i, j]
            if x != 0.0:
                rows[m] = i
                v[m] = x
                m += 1
                s += x * x
        if m == 0:
            continue
        alpha = A[j, j]
        beta = -math.sqrt(alpha * alpha + s) if alpha >= 0.0 else math.sqrt(alpha * alpha + s)
        tau = (beta - alpha) / beta  # H = I − τ u uᵀ, u = [1; v]
        scale = 1.0 / (alpha - beta)
        for t in range(m):
            v[t] *= scale
            A[rows[t], j] = 0.0
        A[j, j] = beta
        for c in range(j + 1, k):
            w = A[j, c]
            for t in range(m):
                w += v[t] * A[rows[t], c]
            if w != 0.0:
                w *= tau
                A[j, c] -= w
                for t in range(m):
                    A[rows[t], c] -= w * v[t]


@njit(cache=True)
def sqrt_propagate(S, F, Gq):
    """The factor (n, n) of ``F P Fᵀ + Gqᵀ Gq`` for ``P = Sᵀ S``: the triangular part of
    the QR of ``[S Fᵀ; Gq]`` ((n + q, n)). Zeros of F are skipped."""
    n = S.shape[0]
    q = Gq.shape[0]
    A = np.zeros((n + q, n))
    for j in range(n):
        for c in range(n):
            f = F[j, c]
            if f != 0.0:
                for i in range(n):
                    A[i, j] += S[i, c] * f
    for i in range(q):
        for j in range(n):
            A[n + i, j] = Gq[i, j]
    qr_r_inplace(A)
    return A[:n].copy()


@njit(cache=True)
def sqrt_step(buf, omega_m, a_m, dt, S, Gq, F):
    """:func:`propagate` and :func:`sqrt_propagate` in one call: the packed state (24,)
    and the covariance factor (n, n) at the next IMU sample; F (18, 18) is filled."""
    nxt = propagate(buf, omega_m, a_m, dt, F)
    return nxt, sqrt_propagate(S, F, Gq)


@njit(cache=True)
def sqrt_update(S, Hw, rw):
    """Array-form Kalman update of ``P = Sᵀ S`` with whitened Jacobian Hw (m, n) and
    residual rw (m,). The pre-array ``[[I, 0], [S Hwᵀ, S]]`` triangularises to
    ``[[U11, U12], [0, U22]]`` with ``U11ᵀU11 = I + Hw P Hwᵀ``, ``U12 = U11⁻ᵀ Hw P``,
    ``U22ᵀU22 = P⁺``. Returns ``S⁺ = U22`` (n, n), ``δx = U12ᵀ U11⁻ᵀ rw`` (n,) and the
    normalised innovation squared ``|U11⁻ᵀ rw|²``. ``|U11[i, i]| ≥ 1``: no division by 0."""
    m, n = Hw.shape
    A = np.zeros((m + n, m + n))
    for i in range(m):
        A[i, i] = 1.0
    for i in range(n):
        for c in range(m):
            acc = 0.0
            for col in range(n):
                acc += S[i, col] * Hw[c, col]
            A[m + i, c] = acc
        for col in range(n):
            A[m + i, m + col] = S[i, col]
    qr_r_inplace(A)
    y = np.empty(m)  # U11ᵀ y = rw, forward substitution
    for i in range(m):
        acc = rw[i]
        for col in range(i):
            acc -= A[col, i] * y[col]
        y[i] = acc / A[i, i]
    dx = np.zeros(n)
    for i in range(m):
        for col in range(n):
            dx[col] += A[i, m + col] * y[i]
    nis = 0.0
    for i in range(m):
        nis += y[i] * y[i]
    return A[m:, m:].copy(), dx, nis


@njit(cache=True)
def block_nis(A, rw, start):
    """Normalised innovation squared of each block ``b`` of rows ``start[b]:start[b+1]``:
    ``rw_bᵀ (I + A_bᵀ A_b)⁻¹ rw_b`` with ``A_b = A[:, block]`` (Cholesky, no inverse).
    Returns (k,); NaN where the block's innovation covariance is not positive definite."""
    n = A.shape[0]
    k = start.shape[0] - 1
    out = np.empty(k)
    for b in range(k):
        s0 = start[b]
        d = start[b + 1] - s0
        L = np.zeros((d, d))
        for i in range(d):
            for j in range(i + 1):
                acc = 1.0 if i == j else 0.0
                for t in range(n):
                    acc += A[t, s0 + i] * A[t, s0 + j]
                L[i, j] = acc
        ok = True
        for j in range(d):  # in-place Cholesky S_b = L Lᵀ
            x = L[j, j]
            for t in range(j):
                x -= L[j, t] * L[j, t]
            if x <= 0.0:
                ok = False
                break
            L[j, j] = math.sqrt(x)
            for i in range(j + 1, d):
                y = L[i, j]
                for t in range(j):
                    y -= L[i, t] * L[j, t]
                L[i, j] = y / L[j, j]
        if not ok:
            out[b] = math.nan
            continue
        nis = 0.0
        y = np.empty(d)
        for i in range(d):
            acc = rw[s0 + i]
            for t in range(i):
                acc -= L[i, t] * y[t]
            y[i] = acc / L[i, i]
            nis += y[i] * y[i]
        out[b] = nis
    return out


@njit(cache=True)
def sqrt_block_nis(S, Hw, rw, start):
    """:func:`block_nis` for ``P = Sᵀ S``: ``A = S Hwᵀ`` (n, m)."""
    n = S.shape[0]
    m = Hw.shape[0]
    A = np.empty((n, m))
    for i in range(n):
        for c in range(m):
            acc = 0.0
            for col in range(n):
                acc += S[i, col] * Hw[c, col]
            A[i, c] = acc
    return block_nis(A, rw, start)


# ---- measurement models (S2.2, eq. supp_meas_general) ------------------------------------
@njit(cache=True)
def predict_into(table, buf, h, H):
    """``h_j(x̂)`` into h (m,) and ``H_j = ∂h/∂δx`` into H (m, 18) (zeros on entry) of one
    measurement, its rows ``table`` (m, 8), at the packed state ``buf`` (24,):

    * position ``p + R ℓ``: ``∂/∂δθ = −R ℓ^``, ``∂/∂δp = I``;
    * yaw ``ψ(R) + offset`` (m = 1): ``∂/∂δθ`` from :func:`yaw_jacobian`;
    * body velocity ``Rᵀ v``: ``∂/∂δθ = (Rᵀ v)^``, ``∂/∂δv = Rᵀ``.
    """
    R = _unpack_R(buf)
    kind = int(table[0, 0])
    if kind == KIND_YAW:
        h[0] = yaw(R) + table[0, 4]
        J = yaw_jacobian(R)
        for j in range(3):
            H[0, j] = J[j]
        return
    if kind == KIND_POSITION:
        lever = table[0, 5:8].copy()
        Rl = _matvec3(R, lever)
        J = _matmul3(R, hat(lever))
        for r in range(table.shape[0]):
            ax = int(table[r, 1])
            h[r] = buf[9 + ax] + Rl[ax]
            for j in range(3):
                H[r, j] = -J[ax, j]
            H[r, 3 + ax] = 1.0
        return
    v_b = np.empty(3)
    for i in range(3):
        v_b[i] = R[0, i] * buf[12] + R[1, i] * buf[13] + R[2, i] * buf[14]
    K = hat(v_b)
    for r in range(table.shape[0]):
        ax = int(table[r, 1])
        h[r] = v_b[ax]
        for j in range(3):
            H[r, j] = K[ax, j]
            H[r, 6 + j] = R[j, ax]


@njit(cache=True)
def residual_into(table, h, r):
    """``r = z − h`` of one measurement's rows ``table`` (m, 8); headings wrapped to
    (−π, π]."""
    for i in range(table.shape[0]):
        d = table[i, 2] - h[i]
        if int(table[i, 0]) == KIND_YAW:
            d = wrap_angle_jit(d)
        r[i] = d


@njit(cache=True)
def ensemble_residuals(table, start, buf):
    """The stacked residual r (m,), whitened Jacobian ``Hw = H / σ`` (m, 18) and
    whitened residual ``rw = r / σ`` (m,) of k measurements at the packed state buf
    (24,): rows ``start[b]:start[b+1]`` of ``table`` (m, 8) are measurement b."""
    m = table.shape[0]
    h = np.empty(m)
    r = np.empty(m)
    Hw = np.zeros((m, 18))
    for b in range(start.shape[0] - 1):
        s0, s1 = start[b], start[b + 1]
        predict_into(table[s0:s1], buf, h[s0:s1], Hw[s0:s1])
        residual_into(table[s0:s1], h[s0:s1], r[s0:s1])
    rw = np.empty(m)
    for i in range(m):
        inv = 1.0 / table[i, 3]
        rw[i] = r[i] * inv
        for j in range(18):
            Hw[i, j] *= inv
    return r, Hw, rw


# ---- compiled at import ------------------------------------------------------------------
# The signatures the filter calls with (C-contiguous float64 / int64 arrays, Python float
# and int scalars), compiled now or loaded from numba's cache, so that no first call pays a
# compilation. Other argument types still work: numba compiles them on their first call.
_M, _V = types.float64[:, ::1], types.float64[::1]  # (n, k) and (n,) float64
_I, _f = types.int64[::1], types.float64
_SIGNATURES: dict[Any, tuple[Any, ...]] = {
    hat: (_V,),
    exp: (_V,),
    right_jacobian: (_V,),
    yaw: (_M,),
    yaw_jacobian: (_M,),
    inject: (_V, _V),
    propagate: (_V, _V, _V, _f, _M),
    qr_r_inplace: (_M,),
    sqrt_propagate: (_M, _M, _M),
    sqrt_step: (_V, _V, _V, _f, _M, _M, _M),
    sqrt_update: (_M, _M, _V),
    block_nis: (_M, _V, _I),
    sqrt_block_nis: (_M, _M, _V, _I),
    predict_into: (_M, _V, _V, _M),
    residual_into: (_M, _V, _V),
    ensemble_residuals: (_M, _I, _V),
}
for _kernel, _args in _SIGNATURES.items():
    _kernel.compile(_args)
