"""Interaction prediction (S4.2): an attention-based model of how the opponents move over
the next H steps, given the world state at t and the ego candidate's future.

Track (Frenet) coordinates, docs/conventions.md: ``s`` arc length in ``[0, L)`` [m], ``l``
lateral offset, left positive [m], ``v_s`` / ``v_l`` the velocity along / across the
centerline [m/s]. Every agent state is ``[s, l, v_s, v_l]``.

The model, per opponent j (S4.2):

0. **Local track context** (part of w_t), of the circuit in use, given with each rollout
   (:func:`track_context`): the centerline curvature ``κ(s)``, the widths ``w_left(s)``,
   ``w_right(s)`` and a curvature-limited reference speed ``v_p(s)``, looked up at each
   agent's ``s``. The weights hold no circuit.
1. **Encoding at t.** The opponent relative to the ego: ``Δs`` (wrapped to ``(−L/2, L/2]``),
   ``Δl``, ``Δv_s``, ``Δv_l``, plus its own ``l``, ``v_s``, ``v_p`` around it (−25 … +50 m),
   ``κ`` at it and ahead (+25, +50 m), the widths at it, its observed along-track
   acceleration ``a_obs`` (the history w_{t−h:t}: the slope of ``v_s`` over the last
   ``HISTORY_S``, :func:`racing.world_model.dataset.observed_acceleration`) and its pace estimate
   ``(v_s + τ a_obs) / v_p`` (τ [s] learned: a car still accelerating towards its pace is
   faster than its present speed says), through the opponent encoder MLP, plus a learned
   slot embedding
   indexed by the relative bearing ``atan2(Δl, Δs)`` bucketed into ``sectors`` (ahead /
   behind × left / right …). The ego ``[l, v_s, v_l]`` and its acceleration go through the
   ego encoder MLP.
2. **Scene.** Masked attention pooling: each opponent queries the ego and the present
   opponents (absent ones are masked out) → its scene representation ``c_j``.
3. **Intention.** ``[h_j, c_j, h_ego]`` is decoded into a lateral reference ``l_ref`` [m]
   and a target speed ``v_tgt(s) = ρ_j v_p(s)`` [m/s] (ρ_j its pace relative to the
   profile) and a latent ``z_j``: attack, defend, hold and yield are implicit in them.
4. **Transition.** An MLP (ReLU) predicts the per-step increments from the opponent's
   state relative to the ego's state at that step (``ego_future``, the candidate's
   behaviour), its own state, the context at its ``s``, the nearest car ahead in its lane
   (the ego or a predicted opponent: gap and the speed it allows, re-evaluated every
   ``_FOLLOW_EVERY`` steps), its intention and ``z_j``, applied recursively
   (eq. supp_wm_rollout)::

       a_s = k_v (ρ_j v_p(s) − v_s) + A·u_0       a_l = k_l (l_ref − l) − c_l v_l + A·u_1
       Δv_s = a_s dt                              Δv_l = a_l dt
       Δs = (v_s + g_κ κ l v_s + u_2) dt + ½ a_s dt²
       Δl = (v_l + u_3) dt + ½ a_l dt²

   with ``u`` the MLP output, ``k_v, k_l, c_l, g_κ`` learned gains (``g_κ κ l v_s`` the
   first-order ``ṡ = v_s / (1 − κ l)`` correction). The gains and the last layer start at
   zero, so the untrained model is the constant-velocity baseline
   (:func:`constant_velocity`).

Training (S7.2, eq. supp_s7_update_int) is supervised world-state prediction, in its
multi-step form: the full H-step rollout is compared with the recorded future and the
error is back-propagated through time (no teacher forcing; the CV start keeps the long
rollouts stable from the first step).

The network's math is written once (:func:`_rollout`) over a small array namespace, run by
torch (:class:`InteractionModel`, for training) and by numpy (:class:`InteractionKernel`,
float64, for the planner's 36 candidates) — the two agree to 1e-9.

This module holds that math (private functions over ``xp``); the torch model and the numpy
kernel that run it are in :mod:`racing.world_model.interaction.model`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from racing.world_model.dataset import MAX_OPPONENTS

A = Any  # an np.ndarray or a Tensor: the shared math (_rollout) runs on both

# Feature scales (inputs are divided by these so they are O(1)).
_S_DS = 50.0  # [m] longitudinal gap
_S_L = 5.0  # [m] lateral offsets
_S_DV = 10.0  # [m/s] speed differences
_S_V = 50.0  # [m/s] speeds
_S_VL = 2.0  # [m/s] lateral speeds
_S_A = 10.0  # [m/s²] ego accelerations
_CTX_OFFSETS = (-25.0, 0.0, 25.0, 50.0)  # [m] where the encoder samples v_p around an agent
_KAPPA_AHEAD = (25.0, 50.0)  # [m] where it samples κ ahead of the agent (and at it)
_S_W = 10.0  # [m] track widths
_N_ENC_O = 6 + len(_CTX_OFFSETS) + 1 + len(_KAPPA_AHEAD) + 2 + 2  # opponent encoder inputs
_LANE_M = 2.3  # [m] a car within this lateral distance is in the same lane
_FOLLOW_M = 60.0  # [m] cars ahead in lane within this distance are followed
_T_H = 1.0  # [s] headway of the car-following feature v_k + gap / T_h
_FOLLOW_EVERY = 3  # [-] steps the car-following features are held (they cost ~1 µs × 30)
_S_K = 50.0  # [m] curvature feature κ·S_K
_GAIN_SCALE = 5.0  # [-] the gains are stored / 5 so Adam moves them faster
_A_OUT = 5.0  # [m/s²] scale of the transition MLP's acceleration corrections
_MASKED = -1.0e9  # attention score of an absent opponent
_E_KV = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 0.0]])  # v_s → a_s
_E_KL = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 0.0], [0.0, 0.0]])  # l → a_l
_E_CL = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 1.0]])  # v_l → a_l


class _Ops:
    """The handful of array operations :func:`_rollout` needs, for numpy or torch."""

    def __init__(self, lib: Any) -> None:
        self.lib = lib
        self.is_torch = lib is torch

    def cat(self, xs: Sequence[A], axis: int) -> A:
        return self.lib.cat(xs, axis) if self.is_torch else np.concatenate(xs, axis)

    def stack(self, xs: Sequence[A], axis: int) -> A:
        return self.lib.stack(xs, axis)

    def tanh(self, x: A) -> A:
        return self.lib.tanh(x)

    def exp(self, x: A) -> A:
        return self.lib.exp(x)

    def where(self, c: A, x: A, y: A | float) -> A:
        return self.lib.where(c, x, y)

    def mod(self, x: A, m: float) -> A:
        return self.lib.remainder(x, m)

    def atan2(self, y: A, x: A) -> A:
        return self.lib.atan2(y, x) if self.is_torch else np.arctan2(y, x)

    def amax(self, x: A) -> A:  # max over the last axis, kept
        if self.is_torch:
            return x.amax(-1, keepdim=True)
        return x.max(-1, keepdims=True)

    def sum_last(self, x: A) -> A:
        if self.is_torch:
            return x.sum(-1, keepdim=True)
        return x.sum(-1, keepdims=True)

    def sector(self, bearing: A, k: int) -> A:
        """Sector index in [0, k) of a bearing in [−π, π] (as an integer array)."""
        b = (bearing + math.pi) * (k / (2.0 * math.pi))
        if self.is_torch:
            return b.floor().long().clamp(0, k - 1)
        return np.clip(np.floor(b).astype(np.intp), 0, k - 1)

    def repeat_rows(self, x: A, k: int) -> A:  # each row of axis 0 k times, in order
        if self.is_torch:
            return x.repeat_interleave(k, 0)
        return np.repeat(x, k, axis=0)

    def like(self, a: np.ndarray, ref: A) -> A:  # a constant numpy array as ref's type
        if self.is_torch:
            return torch.as_tensor(a, dtype=ref.dtype)
        return np.asarray(a, dtype=ref.dtype)

    def cell(self, s: A, inv_ds: float, length: float, n_g: int) -> A:
        """Context cell index of progress ``s`` [m] (any real), in [0, n_g)."""
        i = self.lib.remainder(s, length) * inv_ds
        if self.is_torch:
            return i.long().clamp(0, n_g - 1)
        return np.minimum(i.astype(np.intp), n_g - 1)

    def relu(self, x: A) -> A:
        return self.lib.relu(x) if self.is_torch else np.maximum(x, 0.0)

    def amin(self, x: A) -> A:  # min over the last (short) axis, pairwise: no slow reduce
        if self.is_torch:
            return x.amin(-1)
        out = x[..., 0]
        for i in range(1, x.shape[-1]):
            out = np.minimum(out, x[..., i])
        return out

    def minimum(self, x: A, c: float) -> A:
        return self.lib.clamp(x, max=c) if self.is_torch else np.minimum(x, c)

    def take_rows(self, table: A, i: A) -> A:
        """Rows ``table[floor(i)]`` for i ≥ 0, clipped to the table."""
        if self.is_torch:
            return table[i.long().clamp(0, table.shape[0] - 1)]
        return table.take(i.astype(np.intp), axis=0, mode="clip")

    def ones_like_col(self, x: A) -> A:  # (B, 1) ones of x's dtype, x (B, n)
        if self.is_torch:
            return torch.ones_like(x[:, :1])
        return np.ones_like(x[:, :1])


_NP: _Ops = _Ops(np)
_TORCH: _Ops = _Ops(torch)


def _wrap_half(xp: _Ops, d: A, length: float) -> A:
    """Signed progress difference wrapped to ``(−L/2, L/2]`` [m] (Track.delta_s)."""
    m = xp.mod(d, length)
    return xp.where(m > 0.5 * length, m - length, m)


def _mlp2(xp: _Ops, p: Mapping[str, A], name: str, x: A) -> A:
    """Two tanh layers: ``tanh(tanh(x W1 + b1) W2 + b2)``."""
    h = xp.tanh(x @ p[f"{name}.W1"] + p[f"{name}.b1"])
    return xp.tanh(h @ p[f"{name}.W2"] + p[f"{name}.b2"])


def _rollout(
    xp: _Ops,
    p: Mapping[str, A],
    table: A,
    ego_future: A,
    opponents: A,
    present: A,
    accel: A,
    track_length: float,
    dt: float,
    sectors: int,
    compiled: bool = False,
) -> A:
    """The interaction rollout W^H (eq. supp_wm_rollout), written once for numpy and torch.

    Args:
        p: the parameters by name (see :meth:`InteractionModel._shapes`).
        table: (3G, D + 4) the context table of :func:`_context_table`.
        ego_future: (B, H+1, 4) ego ``[s, l, v_s, v_l]`` at t … t+H.
        opponents: (B, J, 4) opponent states at t.
        present: (B, J) bool.
        accel: (B, J) each opponent's observed along-track acceleration a_obs [m/s²] at t
            (``dataset.observed_acceleration``; 0 where its history is unknown).
        track_length: L [m].
        compiled: (numpy) run the recursive transition compiled (``_jit.interaction_steps``).
    Returns (B, J, H+1, 4): the predicted opponent states, index 0 the input state, ``s``
    wrapped to [0, L). Rows of absent opponents are their constant-velocity extrapolation.
    """
    n_b, n_j = opponents.shape[0], opponents.shape[1]
    horizon = ego_future.shape[1] - 1
    n = n_b * n_j
    if n_j == 0:
        return opponents[:, :, None, :] + 0.0 * ego_future[:, None, :, :]  # (B, 0, H+1, 4)
    n_g = table.shape[0] // 3
    inv_ds = n_g / track_length  # [1/m] context cells per metre
    ctx = table[:n_g, p["tr.b2"].shape[0] :]  # (G, 4) [v_p, κ, w_left, w_right]
    e0 = ego_future[:, 0]  # (B, 4)
    a_ego = (ego_future[:, 1:, 2:4] - ego_future[:, :-1, 2:4]) * (1.0 / dt)  # (B, H, 2)

    # 1. encodings at t
    o_s, o_l = opponents[..., 0].reshape(n), opponents[..., 1].reshape(n)
    o_vs, o_vl = opponents[..., 2].reshape(n), opponents[..., 3].reshape(n)
    e0_rep = xp.repeat_rows(e0, n_j)  # (N, 4)
    ds0 = _wrap_half(xp, o_s - e0_rep[:, 0], track_length)  # (N,) [m]
    dl0 = o_l - e0_rep[:, 1]
    # the context at the opponent and around it: the speed profile (where it brakes, where
    # it accelerates) and the bends ahead
    near = {
        off: ctx[xp.cell(o_s + off, inv_ds, track_length, n_g)]
        for off in sorted({0.0, *_CTX_OFFSETS, *_KAPPA_AHEAD})
    }  # (N, 4) each
    c0 = near[0.0]
    v_p0 = c0[:, 0]
    v_near = [near[off][:, 0] for off in _CTX_OFFSETS]
    k_ahead = [near[off][:, 1] for off in _KAPPA_AHEAD]
    a_o = accel.reshape(n)
    # [-] its pace: its speed, ahead by what its acceleration adds in τ, / the context speed
    pace0 = (o_vs + p["pace_tau"][0] * a_o) / (xp.relu(v_p0 - 1.0) + 1.0)
    x_o = xp.stack(
        [
            ds0 * (1.0 / _S_DS),
            dl0 * (1.0 / _S_L),
            (o_vs - e0_rep[:, 2]) * (1.0 / _S_DV),
            (o_vl - e0_rep[:, 3]) * (1.0 / _S_VL),
            o_l * (1.0 / _S_L),
            o_vs * (1.0 / _S_V),
            *(v * (1.0 / _S_V) for v in v_near),
            c0[:, 1] * _S_K,
            *(k * _S_K for k in k_ahead),
            c0[:, 2] * (1.0 / _S_W),
            c0[:, 3] * (1.0 / _S_W),
            a_o * (1.0 / _S_A),
            pace0,
        ],
        -1,
    )  # (N, _N_ENC_O)
    slot = p["slot"][xp.sector(xp.atan2(dl0, ds0), sectors)]  # (N, D) by relative bearing
    h_o = _mlp2(xp, p, "enc_o", x_o) + slot  # (N, D)
    x_e = xp.cat(
        [
            xp.stack(
                [e0[:, 1] * (1.0 / _S_L), e0[:, 2] * (1.0 / _S_V), e0[:, 3] * (1.0 / _S_VL)], -1
            ),
            a_ego[:, 0] * (1.0 / _S_A),
        ],
        -1,
    )  # (B, 5)
    h_e = _mlp2(xp, p, "enc_e", x_e)  # (B, D)
    d = h_e.shape[-1]

    # 2. masked attention pooling: each opponent queries [ego, opponents]
    tokens = xp.cat([h_e[:, None, :], h_o.reshape(n_b, n_j, d)], 1)  # (B, 1+J, D)
    q = (h_o @ p["att.Wq"]).reshape(n_b, n_j, d)
    k = tokens @ p["att.Wk"]
    v = tokens @ p["att.Wv"]
    scores = (q @ k.swapaxes(-1, -2)) * (1.0 / math.sqrt(d))  # (B, J, 1+J)
    keep = xp.cat([xp.ones_like_col(present) > 0, present], -1)[:, None, :]  # (B, 1, 1+J)
    scores = xp.where(keep, scores, _MASKED)
    w = xp.exp(scores - xp.amax(scores))
    w = w / xp.sum_last(w)
    c = (w @ v).reshape(n, d)  # (N, D)

    # 3. intention: lateral reference l_ref [m], target pace ρ (v_tgt = ρ v_p(s)), latent z
    y = _mlp2(xp, p, "int", xp.cat([h_o, c, xp.repeat_rows(h_e, n_j)], -1))
    y = y @ p["int.W3"] + p["int.b3"]  # (N, 2 + d_z)
    l_ref = o_l + _S_L * y[:, 0]  # (N,) [m]
    rho = pace0 + 0.1 * y[:, 1]  # (N,) [-]
    z = y[:, 2:]  # (N, d_z)

    # 4. recursive transition. The state is x = [s − s_ego(t), l, v_s, v_l] (N, 4), s
    # counted from the ego at t without wrapping (3 s never approach L/2); the ego's
    # progress since t is unwrapped once, so Δs_k = x_0 − Δs_ego,k needs no wrap per step.
    # Transition MLP (ReLU) features at step k (Wx rows): [Δs/S_DS, Δl/S_L, Δv_s/S_DV,
    # Δv_l/S_VL, l/S_L, v_s/S_V, v_l/S_VL], then [l_ref/S_L, ρ, z] (Wc), the ego's
    # acceleration / S_A (Wa), the context at the agent [v_p/S_V, κ S_K, w/S_W] (Wctx), the car
    # ahead in lane [gap, allowed speed] (Wf). Its first layer is
    # x @ W1x + C1[k] + T[cell(s)] + f @ Wf, T the context table times Wctx.
    wx = p["tr.Wx"]  # (7, D)
    w1x = xp.stack(
        [
            wx[0] * (1.0 / _S_DS),
            wx[1] * (1.0 / _S_L) + wx[4] * (1.0 / _S_L),
            wx[2] * (1.0 / _S_DV) + wx[5] * (1.0 / _S_V),
            wx[3] * (1.0 / _S_VL) + wx[6] * (1.0 / _S_VL),
        ],
        0,
    )  # (4, D)
    w1e = -xp.stack(
        [wx[0] * (1.0 / _S_DS), wx[1] * (1.0 / _S_L), wx[2] * (1.0 / _S_DV), wx[3] * (1.0 / _S_VL)],
        0,
    )  # (4, D): the ego's [Δs_ego, l, v_s, v_l] at step k
    ds_ego = _wrap_half(xp, ego_future[:, :, 0] - e0[:, None, 0], track_length)  # (B, H+1)
    ego_x = xp.cat([ds_ego[:, :-1, None], ego_future[:, :-1, 1:4]], -1)  # (B, H, 4)
    c_ego = ego_x @ w1e + a_ego @ (p["tr.Wa"] * (1.0 / _S_A))  # (B, H, D)
    c_tr = xp.cat([xp.stack([l_ref * (1.0 / _S_L), rho], -1), z], -1) @ p["tr.Wc"] + p["tr.b1"]
    # The update is affine in x and the hidden layer h, plus the context terms:
    #   a = [a_s, a_l] = x @ Ka + h @ (A W3[:, :2]) + [k_v ρ v_p(s), k_l l_ref] + A b3[:2]
    #   x' = x @ P + [u_2 dt + g_κ κ l v_s dt, u_3 dt, 0, 0] + a @ Q,
    #   u_{2,3} = h @ W3[:, 2:] + b3[2:]
    # with P = I + dt (v → position), Q = [[½dt², 0, dt, 0], [0, ½dt², 0, dt]], and
    # g_κ κ l v_s ≈ ṡ − v_s the centerline-speed correction ṡ = v_s / (1 − κ l).
    gains = p["gains"] * _GAIN_SCALE
    k_v, k_l, c_l, g_k = gains[0], gains[1], gains[2], gains[3]
    w3, b3 = p["tr.W3"], p["tr.b3"]
    # Ka (4, 2), rows x, l, v_s, v_l: a_s −= k_v v_s, a_l −= k_l l + c_l v_l
    ka = -(k_v * xp.like(_E_KV, w3) + k_l * xp.like(_E_KL, w3) + c_l * xp.like(_E_CL, w3))
    q = xp.like(np.array([[0.5 * dt * dt, 0.0, dt, 0.0], [0.0, 0.5 * dt * dt, 0.0, dt]]), w3)
    pmat = xp.like(np.eye(4) + dt * (np.eye(4, k=-2)), w3)  # (4, 4)
    pos = xp.like(np.array([[dt, 0.0, 0.0, 0.0], [0.0, dt, 0.0, 0.0]]), w3)  # (2, 4)
    m = pmat + ka @ q
    wh = (_A_OUT * w3[:, :2]) @ q + w3[:, 2:] @ pos  # (D, 4)
    cn = (k_l * l_ref)[:, None] * q[1] + (_A_OUT * b3[:2]) @ q + b3[2:] @ pos  # (N, 4)
    q_pace = (k_v * rho)[:, None] * q[0]  # (N, 4): times v_p(s) gives k_v ρ v_p's share
    e_s = xp.like(np.array([dt, 0.0, 0.0, 0.0]), w3) * g_k  # (4,)
    x = xp.stack([ds0, o_l, o_vs, o_vl], -1)  # (N, 4)
    s_cell0 = (e0_rep[:, 0] + track_length) * inv_ds
    # car following (S4.2's interaction): the ego's [Δs_ego, l, v_s] per step (H, B, 3)
    ego_r = xp.cat([ds_ego[..., None], ego_future[..., 1:3]], -1).swapaxes(0, 1)
    w_f = p["tr.Wf"]  # (2, D)
    w2, b2 = p["tr.W2"], p["tr.b2"]
    if compiled and not xp.is_torch:
        from racing.world_model._jit import interaction_steps

        c = np.ascontiguousarray
        steps = interaction_steps(
            c(x), c(c_ego), c(c_tr), table, inv_ds, c(s_cell0), c(ego_r), c(keep[:, 0, :]),
            c(w1x), w_f, w2, b2, c(m), c(wh), c(cn), c(q_pace), c(e_s), _FOLLOW_EVERY, _LANE_M**2,
            _FOLLOW_M, 1.0 / _T_H, _S_DV,
        )  # fmt: skip
        return _finish(xp, steps.transpose(1, 0, 2), opponents, present, e0, track_length, dt)
    c1 = xp.repeat_rows(c_ego, n_j).swapaxes(0, 1) + c_tr  # (H, N, D)
    states = [x]
    for k_step in range(horizon):
        g = xp.take_rows(table, x[:, 0] * inv_ds + s_cell0)  # (N, D + 4)
        if k_step % _FOLLOW_EVERY == 0:
            f_w = _follow(xp, x.reshape(n_b, n_j, 4), ego_r[k_step], keep).reshape(n, 2) @ w_f
        h = xp.relu(x @ w1x + c1[k_step] + g[:, :d] + f_w)
        h = xp.relu(h @ w2 + b2)
        x = (
            x @ m
            + h @ wh
            + cn
            + g[:, d : d + 1] * q_pace
            + (g[:, d + 1 : d + 2] * (x[:, 1:2] * x[:, 2:3])) * e_s
        )
        states.append(x)
    return _finish(xp, xp.stack(states, 1), opponents, present, e0, track_length, dt)


def _finish(
    xp: _Ops, states: A, opponents: A, present: A, e0: A, track_length: float, dt: float
) -> A:
    """(B, J, H+1, 4) from the transition's states (N, H+1, 4): s back to absolute and
    wrapped, absent opponents at constant velocity."""
    n_b, n_j = opponents.shape[0], opponents.shape[1]
    horizon = states.shape[1] - 1
    if not xp.is_torch:  # in place on a fresh array, and no extrapolation when none is absent
        out = np.ascontiguousarray(states).reshape(n_b, n_j, horizon + 1, 4)
        out[..., 0] = np.mod(out[..., 0] + e0[:, None, None, 0], track_length)
        if present.all():
            return out
        cv = _constant_velocity(xp, opponents, horizon, dt, track_length)
        return np.where(present[:, :, None, None], out, cv)
    out = states.reshape(n_b, n_j, horizon + 1, 4)  # (B, J, H+1, 4)
    s_abs = xp.mod(out[..., :1] + e0[:, None, None, 0:1], track_length)
    out = xp.cat([s_abs, out[..., 1:]], -1)
    cv = _constant_velocity(xp, opponents, horizon, dt, track_length)
    return xp.where(present[:, :, None, None], out, cv)


def _context_table(xp: _Ops, p: Mapping[str, A], ctx: A) -> A:
    """(3G, D + 4): per context cell ``[[v_p/S_V, κ S_K, w_l/S_W, w_r/S_W] @ Wctx, v_p, κ,
    w_l, w_r]`` of ctx (G, 4), three laps long so that a cell index needs no wrap
    (``x_0 + s_ego(t) + L`` stays in [0, 3L) while ``|x_0| < L/2 − 210 m``). Depends on the
    weights and the circuit only: a kernel computes it once. The compiled transition reads
    columns D (v_p) and D + 1 (κ)."""
    feat = (
        xp.stack(
            [
                ctx[:, 0] * (1.0 / _S_V),
                ctx[:, 1] * _S_K,
                ctx[:, 2] * (1.0 / _S_W),
                ctx[:, 3] * (1.0 / _S_W),
            ],
            -1,
        )
        @ p["tr.Wctx"]
    )
    table = xp.cat([feat, ctx], -1)
    return xp.cat([table, table, table], 0)


def _follow(xp: _Ops, xs: A, er: A, keep: A) -> A:
    """Car-following features (B, J, 2) of each opponent: the gap to the nearest car ahead
    in its lane (the ego or a present opponent) / _FOLLOW_M, capped at 1, and the speed
    that car allows, ``v_k + gap / T_h − v_j`` / S_DV, capped at 1.

    xs (B, J, 4) opponent states ``[s − s_ego(t), l, v_s, v_l]``; er (B, 3) the ego's
    ``[s − s_ego(t), l, v_s]``; keep (B, 1, 1+J) which of [ego, opponents] exist.
    """
    er = er[:, None, :]  # (B, 1, 3)
    gap = xp.cat([er[..., 0], xs[..., 0]], 1)[:, None, :] - xs[..., 0:1]  # (B, J, 1+J)
    dlat = xp.cat([er[..., 1], xs[..., 1]], 1)[:, None, :] - xs[..., 1:2]
    ahead = keep & (gap > 0.5) & (dlat * dlat < _LANE_M**2)
    v_all = xp.cat([er[..., 2], xs[..., 2]], 1)[:, None, :]
    g_min = xp.amin(xp.where(ahead, gap, _FOLLOW_M))  # (B, J)
    v_cap = xp.amin(xp.where(ahead, v_all + gap * (1.0 / _T_H), 1.0e3)) - xs[..., 2]
    return xp.stack(
        [
            xp.minimum(g_min, _FOLLOW_M) * (1.0 / _FOLLOW_M),
            xp.minimum(v_cap, _S_DV) * (1.0 / _S_DV),
        ],
        -1,
    )


def _constant_velocity(xp: _Ops, opponents: A, horizon: int, dt: float, length: float) -> A:
    t = xp.lib.arange(horizon + 1, dtype=opponents.dtype) * dt  # (H+1,) [s]
    o = opponents[:, :, None, :]  # (B, J, 1, 4)
    s = o[..., 0] + o[..., 2] * t
    out = xp.stack(
        [
            xp.mod(s, length) if length > 0 else s,
            o[..., 1] + o[..., 3] * t,
            o[..., 2] + 0.0 * t,
            o[..., 3] + 0.0 * t,
        ],
        -1,
    )
    return out  # (B, J, H+1, 4)


def _check_length(track_length: float, expected: float, track: str) -> None:
    if abs(float(track_length) - expected) > 1e-3:
        raise ValueError(
            f"track_length {track_length} m does not match the kernel's circuit {track!r} "
            f"(L = {expected:.3f} m): use the kernel of the circuit the car is on"
        )


def _check_inputs(
    ego_future: Any, opponents: Any, present: Any, accel: Any, track_length: float
) -> None:
    if ego_future.ndim != 3 or ego_future.shape[-1] != 4 or ego_future.shape[1] < 2:
        raise ValueError(
            f"ego_future must be (B, H+1, 4) with H ≥ 1, got {tuple(ego_future.shape)}"
        )
    b = ego_future.shape[0]
    if opponents.ndim != 3 or opponents.shape[0] != b or opponents.shape[-1] != 4:
        raise ValueError(f"opponents must be (B={b}, J, 4), got {tuple(opponents.shape)}")
    if opponents.shape[1] > MAX_OPPONENTS:
        raise ValueError(f"at most {MAX_OPPONENTS} opponents, got J={opponents.shape[1]}")
    if tuple(present.shape) != tuple(opponents.shape[:2]):
        raise ValueError(
            f"present must be (B, J) = {tuple(opponents.shape[:2])}, got {tuple(present.shape)}"
        )
    if tuple(accel.shape) != tuple(opponents.shape[:2]):
        raise ValueError(
            f"accel must be (B, J) = {tuple(opponents.shape[:2])}, got {tuple(accel.shape)}"
        )
    if not track_length > 0.0:
        raise ValueError(f"track_length must be > 0 m, got {track_length}")
