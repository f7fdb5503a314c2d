"""Compiled inner loops of the world-model rollout (S5.4), numba ``@njit(cache=True)``.

The numpy kernels (``DynamicsKernel``, ``InteractionKernel``) apply each equation to a
whole batch at once, which costs ~1 µs per operation on (K,) columns; a 36-candidate
rollout is thousands of them. Here the same equations run per candidate in compiled
loops, and only the MLP layers stay batched matrix products (BLAS).

* :func:`closed_loop`: the tracking law of ``WorldModel.rollout`` and eq. supp_wm_dyn
  (backbone f_dyn of ``dynamics.equations._backbone_step``, residual f_res of
  ``dynamics.equations._step``), step by step;
* :func:`interaction_steps`: the recursive transition of ``interaction.equations._rollout``
  (its step 4 with the car-following features of ``_follow``).

Both mirror the numpy code operation for operation (same order, IEEE arithmetic, no
fastmath, NaN passed on), so they agree with the numpy kernels to round-off (tested).

The parameter vector ``prm`` is :data:`PRM` by name (``DynamicsKernel.fused()`` packs it).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["LAW", "PRM", "closed_loop", "interaction_steps"]

#: layout of the backbone parameter vector (physical values and per-substep constants)
PRM = (
    "l_f", "l_r", "k_f", "k_r", "C_f", "C_r", "F_yf_max", "F_yr_max", "ratio_f", "ratio_r",
    "inv_m", "I_z", "k_ax", "c_x", "hh", "e_ax", "lim", "g_lim", "dt", "vx_min",
)  # fmt: skip
#: layout of the tracking-law vector
LAW = (
    "Lw2", "K_us", "ld2_min", "delta_max", "k_v", "a_x_min", "a_x_max", "friction_dv",
    "friction_floor",
)  # fmt: skip


@njit(cache=True, inline="always")
def _clip(v: float, lo: float, hi: float) -> float:
    """min(max(v, lo), hi), NaN passed through (as np.minimum / np.maximum do)."""
    if v != v:
        return v
    return min(max(v, lo), hi)


@njit(cache=True, inline="always")
def _friction_bounds(
    vx: float, r: float, fric: np.ndarray, dv: float, floor: float
) -> tuple[float, float]:
    """``rollout._friction_bounds`` for one candidate: the a_x bounds inside E_t's ellipse."""
    G = fric.shape[0]
    q = min(max(vx / dv, 0.0), G - 1.0)
    if q != q:
        q = 0.0
    i = min(int(q), G - 2)
    f = q - i
    acc = fric[i, 0] + f * (fric[i + 1, 0] - fric[i, 0])
    dec = fric[i, 1] + f * (fric[i + 1, 1] - fric[i, 1])
    ay = fric[i, 2] + f * (fric[i + 1, 2] - fric[i, 2])
    c = fric[i, 3] + f * (fric[i + 1, 3] - fric[i, 3])
    u = min(abs(vx * r) / ay, 1.0)
    frac = max((1.0 - u**c) ** (1.0 / c), floor)
    return -dec * frac, acc * frac


@njit(cache=True, inline="always")
def _tanh(x: float) -> float:
    """tanh from expm1 (within 3e-16 of it, a third cheaper than libm's here)."""
    e = math.expm1(-2.0 * abs(x))
    t = -e / (2.0 + e)
    return t if x >= 0.0 else -t


@njit(cache=True)
def closed_loop(
    x0: np.ndarray,  # (K, 6) x_t
    a0: np.ndarray,  # (K, 2) actuator state at t
    up0: np.ndarray,  # (K, 2) u_{t-1}
    f0: np.ndarray,  # (K, h, 7) residual feature rows (unused when use_res is False)
    tx: np.ndarray,  # (K, n) [m] preview point x per model step
    ty: np.ndarray,  # (K, n) [m] preview point y
    a_ff: np.ndarray,  # (K, n) [m/s²] speed law feed-forward (incl. k_v v_ref)
    law: np.ndarray,  # (9,) LAW
    fric: np.ndarray,  # (G, 4) E_t's a_x,acc, a_x,dec, a_y,max, c at v = 0, dv, ...
    prm: np.ndarray,  # (20,) PRM
    w_delay: np.ndarray,  # (substeps,) delay blend per substep
    feat_scale: np.ndarray,  # (7,)
    io_scale: np.ndarray,  # (4,)
    bound: np.ndarray,  # (3,)
    wts: tuple,  # (in, out) transposed weights of the residual MLP's layers
    bs: tuple,  # (out,) biases
    tire_sat: bool,
    act_lag: bool,
    use_res: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop tracking of K candidates for n model steps: (xs (K, n+1, 6), us (K, n, 2))."""
    K, n = tx.shape
    n_sub = w_delay.shape[0]
    Lw2, K_us, ld2_min, dmax, k_v, ax_lo, ax_hi, f_dv, f_floor = (
        law[0], law[1], law[2], law[3], law[4], law[5], law[6], law[7], law[8],
    )  # fmt: skip
    l_f, l_r, k_f, k_r, C_f, C_r, Fyf_max, Fyr_max, ratio_f, ratio_r = (
        prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6], prm[7], prm[8], prm[9],
    )  # fmt: skip
    inv_m, I_z, k_ax, c_x, hh, e_ax, lim, g_lim, dt, vx_min = (
        prm[10], prm[11], prm[12], prm[13], prm[14], prm[15], prm[16], prm[17], prm[18], prm[19],
    )  # fmt: skip
    h = f0.shape[1]
    n_f = 7 * h
    xs = np.empty((K, n + 1, 6))
    us = np.empty((K, n, 2))
    x = x0.copy()
    a = a0.copy()
    up = up0.copy()
    f = f0.copy()
    xn = np.empty((K, 6))
    an = np.empty((K, 2))
    z = np.empty((K, n_f + 4))
    for k in range(K):
        for i in range(6):
            xs[k, 0, i] = x[k, i]
    n_layers = len(wts)
    for j in range(n):
        for k in range(K):
            # the tracking law: preview-point arc with understeer, speed feed-forward + feedback
            X, Y, psi, vx = x[k, 0], x[k, 1], x[k, 2], x[k, 3]
            dx = tx[k, j] - X
            dy = ty[k, j] - Y
            yb = math.cos(psi) * dy - math.sin(psi) * dx
            d2 = dx * dx + dy * dy
            den = d2 if d2 != d2 else max(d2, ld2_min)  # NaN kept, as np.maximum
            tan_d = Lw2 * yb / den * (1.0 + K_us * vx * vx)
            u1 = _clip(math.atan(tan_d), -dmax, dmax)
            lo, hi = _friction_bounds(vx, x[k, 5], fric, f_dv, f_floor)
            u0 = _clip(a_ff[k, j] - k_v * vx, max(lo, ax_lo), min(hi, ax_hi))
            us[k, j, 0] = u0
            us[k, j, 1] = u1
            # f_dyn: substeps of explicit Euler with the actuator state
            du0 = up[k, 0] - u0
            du1 = up[k, 1] - u1
            ax_a, dl_a = a[k, 0], a[k, 1]
            vy, r = x[k, 4], x[k, 5]
            for s in range(n_sub):
                if act_lag:
                    w = w_delay[s]
                    if w == 0.0:
                        ua, ud = u0, u1
                    else:
                        ua, ud = u0 + w * du0, u1 + w * du1
                    zz = (ud - dl_a) * g_lim
                    zz = zz / (1.0 + (zz * zz) * (zz * zz)) ** 0.25
                    ax_a, dl_a = ua + (ax_a - ua) * e_ax, dl_a + lim * zz
                else:
                    ax_a, dl_a = u0, u1
                vxs = vx if vx >= vx_min else (vx if vx != vx else vx_min)
                v2 = vx * vx
                alpha_f = dl_a - math.atan2(vy + l_f * r, vxs)
                alpha_r = -math.atan2(vy - l_r * r, vxs)
                L_f = 1.0 + k_f * v2
                L_r = 1.0 + k_r * v2
                if tire_sat:
                    F_yf = Fyf_max * L_f * math.tanh(ratio_f * alpha_f)
                    F_yr = Fyr_max * L_r * math.tanh(ratio_r * alpha_r)
                else:
                    F_yf = C_f * L_f * alpha_f
                    F_yr = C_r * L_r * alpha_r
                F_f = F_yf * math.cos(dl_a)
                c, sn = math.cos(psi), math.sin(psi)
                d_X = vx * c - vy * sn
                d_Y = vx * sn + vy * c
                d_psi = r
                d_vx = k_ax * ax_a - c_x * vx * abs(vx) + vy * r
                d_vy = (F_f + F_yr) * inv_m - vx * r
                d_r = (l_f * F_f - l_r * F_yr) / I_z
                X = X + hh * d_X
                Y = Y + hh * d_Y
                psi = psi + hh * d_psi
                vx = vx + hh * d_vx
                vy = vy + hh * d_vy
                r = r + hh * d_r
            xn[k, 0], xn[k, 1], xn[k, 2] = X, Y, psi
            xn[k, 3], xn[k, 4], xn[k, 5] = vx, vy, r
            an[k, 0], an[k, 1] = ax_a, dl_a
            if use_res:
                for q in range(h):
                    for i in range(7):
                        z[k, 7 * q + i] = f[k, q, i]
                z[k, n_f] = u0 / io_scale[0]
                z[k, n_f + 1] = u1 / io_scale[1]
                z[k, n_f + 2] = a[k, 0] / io_scale[2]
                z[k, n_f + 3] = a[k, 1] / io_scale[3]
        if use_res:
            # f_res: the MLP batched over the candidates
            y = z
            for li in range(n_layers):
                y = np.dot(y, wts[li])
                b = bs[li]
                last = li == n_layers - 1
                for k in range(K):
                    for i in range(y.shape[1]):
                        y[k, i] = y[k, i] + b[i] if last else _tanh(y[k, i] + b[i])
            for k in range(K):
                vx_o, vy_o = x[k, 3], x[k, 4]
                vx = xn[k, 3] + bound[0] * math.tanh(y[k, 0])
                vy = xn[k, 4] + bound[1] * math.tanh(y[k, 1])
                r = xn[k, 5] + bound[2] * math.tanh(y[k, 2])
                xn[k, 3], xn[k, 4], xn[k, 5] = vx, vy, r
                for q in range(h - 1):
                    for i in range(7):
                        f[k, q, i] = f[k, q + 1, i]
                f[k, h - 1, 0] = vx / feat_scale[0]
                f[k, h - 1, 1] = vy / feat_scale[1]
                f[k, h - 1, 2] = r / feat_scale[2]
                f[k, h - 1, 3] = ((vx - vx_o) / dt - vy * r) / feat_scale[3]
                f[k, h - 1, 4] = ((vy - vy_o) / dt + vx * r) / feat_scale[4]
                f[k, h - 1, 5] = us[k, j, 0] / feat_scale[5]
                f[k, h - 1, 6] = us[k, j, 1] / feat_scale[6]
        for k in range(K):
            for i in range(6):
                x[k, i] = xn[k, i]
                xs[k, j + 1, i] = xn[k, i]
            a[k, 0], a[k, 1] = an[k, 0], an[k, 1]
            up[k, 0], up[k, 1] = us[k, j, 0], us[k, j, 1]
    return xs, us


@njit(cache=True)
def interaction_steps(
    x0: np.ndarray,  # (N, 4) opponent states [s − s_ego(t), l, v_s, v_l], N = B J
    c_ego: np.ndarray,  # (B, H, D) the ego's part of the first layer per step
    c_tr: np.ndarray,  # (N, D) the opponent's constant part (intention, bias)
    table: np.ndarray,  # (3G, D + 4) context table (columns D, D + 1: v_p, κ)
    inv_ds: float,  # [1/m] context cells per metre
    s_cell0: np.ndarray,  # (N,) cell offset of the ego's s at t (+ L)
    ego_r: np.ndarray,  # (H+1, B, 3) the ego's [s − s_ego(t), l, v_s] per step
    keep: np.ndarray,  # (B, 1+J) which of [ego, opponents] exist
    w1x: np.ndarray,  # (4, D)
    w_f: np.ndarray,  # (2, D)
    w2: np.ndarray,  # (D, D)
    b2: np.ndarray,  # (D,)
    m: np.ndarray,  # (4, 4)
    wh: np.ndarray,  # (D, 4)
    cn: np.ndarray,  # (N, 4)
    q_pace: np.ndarray,  # (N, 4)
    e_s: np.ndarray,  # (4,)
    follow_every: int,
    lane2: float,  # [m²] squared lane half-width
    follow_m: float,  # [m]
    inv_t_h: float,  # [1/s]
    s_dv: float,  # [m/s]
) -> np.ndarray:
    """The recursive transition of ``interaction.equations._rollout`` (step 4, with ``_follow``):
    states (H+1, N, 4), row 0 = x0."""
    N, D = c_tr.shape
    H = c_ego.shape[1]
    n_b, n_j1 = keep.shape
    n_j = n_j1 - 1
    n_t = table.shape[0]
    out = np.empty((H + 1, N, 4))
    x = x0.copy()
    out[0] = x
    f_w = np.zeros((N, D))
    pre = np.empty((N, D))
    gi = np.empty(N, dtype=np.intp)
    new = np.empty(4)
    for k in range(H):
        for i in range(N):
            v = x[i, 0] * inv_ds + s_cell0[i]
            gi[i] = 0 if not v >= 0.0 else min(int(v), n_t - 1)
        if k % follow_every == 0:
            for b in range(n_b):
                for jo in range(n_j):
                    i = b * n_j + jo
                    s_i, l_i, v_i = x[i, 0], x[i, 1], x[i, 2]
                    g_min = follow_m
                    v_min = 1.0e3
                    for c in range(n_j1):
                        if c == 0:
                            cs, cl, cv = ego_r[k, b, 0], ego_r[k, b, 1], ego_r[k, b, 2]
                        else:
                            ic = b * n_j + c - 1
                            cs, cl, cv = x[ic, 0], x[ic, 1], x[ic, 2]
                        gap = cs - s_i
                        dlat = cl - l_i
                        if keep[b, c] and gap > 0.5 and dlat * dlat < lane2:
                            g_min = min(g_min, gap)
                            v_min = min(v_min, cv + gap * inv_t_h)
                    f0 = min(g_min, follow_m) * (1.0 / follow_m)
                    f1 = min(v_min - v_i, s_dv) * (1.0 / s_dv)
                    for d in range(D):
                        f_w[i, d] = f0 * w_f[0, d] + f1 * w_f[1, d]
        for i in range(N):
            g = gi[i]
            b = i // n_j
            for d in range(D):
                acc = x[i, 0] * w1x[0, d] + x[i, 1] * w1x[1, d]
                acc = acc + x[i, 2] * w1x[2, d] + x[i, 3] * w1x[3, d]
                z = acc + (c_ego[b, k, d] + c_tr[i, d]) + table[g, d] + f_w[i, d]
                pre[i, d] = 0.0 if z <= 0.0 else z  # relu, NaN kept
        hid = np.dot(pre, w2)
        for i in range(N):
            for d in range(D):
                z = hid[i, d] + b2[d]
                hid[i, d] = 0.0 if z <= 0.0 else z
        for i in range(N):
            g = gi[i]
            vp, kap = table[g, D], table[g, D + 1]
            lv = x[i, 1] * x[i, 2]
            for c in range(4):
                acc = x[i, 0] * m[0, c] + x[i, 1] * m[1, c] + x[i, 2] * m[2, c] + x[i, 3] * m[3, c]
                hw = 0.0
                for d in range(D):
                    hw += hid[i, d] * wh[d, c]
                new[c] = acc + hw + cn[i, c] + vp * q_pace[i, c] + (kap * lv) * e_s[c]
            for c in range(4):
                x[i, c] = new[c]
        out[k + 1] = x
    return out
