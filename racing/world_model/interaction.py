"""Interaction prediction (S4.2): an attention-based model of how the opponents move over
the next H steps, given the world state at t and the ego candidate's future.

Track (Frenet) coordinates, docs/conventions.md: ``s`` arc length in ``[0, L)`` [m], ``l``
lateral offset, left positive [m], ``v_s`` / ``v_l`` the velocity along / across the
centerline [m/s]. Every agent state is ``[s, l, v_s, v_l]``.

The model, per opponent j (S4.2):

0. **Local track context** (part of w_t): the model is built for one circuit
   (``settings.track``) and holds its centerline curvature ``κ(s)`` and a curvature-limited
   speed profile ``v_p(s)`` (:func:`track_context`), looked up at each agent's ``s``.
1. **Encoding at t.** The opponent relative to the ego: ``Δs`` (wrapped to ``(−L/2, L/2]``),
   ``Δl``, ``Δv_s``, ``Δv_l``, plus its own ``l``, ``v_s``, ``v_p`` around it (−25 … +50 m),
   ``κ`` and ``v_s / v_p``, through the opponent encoder MLP, plus a learned slot embedding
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
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor, nn

from racing.world_model.dataset import MAX_OPPONENTS, WORLD_HZ, RecordedEpisode

__all__ = [
    "FORMAT",
    "DisplacementErrors",
    "InteractionKernel",
    "InteractionMetrics",
    "InteractionModel",
    "InteractionSettings",
    "InteractionTrainReport",
    "InteractionWindows",
    "constant_velocity",
    "displacement_errors",
    "evaluate",
    "load",
    "save",
    "track_context",
    "train_interaction",
    "windows",
]

FORMAT = "limitrace.interaction/1"
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
A = Any  # an np.ndarray or a Tensor: the shared math (_rollout) runs on both

# Feature scales (inputs are divided by these so they are O(1)).
_S_DS = 50.0  # [m] longitudinal gap
_S_L = 5.0  # [m] lateral offsets
_S_DV = 10.0  # [m/s] speed differences
_S_V = 50.0  # [m/s] speeds
_S_VL = 2.0  # [m/s] lateral speeds
_S_A = 10.0  # [m/s²] ego accelerations
_CTX_OFFSETS = (-25.0, 0.0, 25.0, 50.0)  # [m] where the encoder samples v_p around an agent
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


@dataclass(frozen=True)
class InteractionSettings:
    """Network size and training of the interaction model (S4.2, S7.2)."""

    dt: float = 1.0 / WORLD_HZ  # [s] rollout step (the 10 Hz world rate, S8.2)
    horizon_steps: int = 30  # [-] H, training / evaluation horizon (3 s)
    hidden: int = 32  # [-] width of every MLP layer and of the attention
    latent: int = 8  # [-] size of the latent intention z_j
    sectors: int = 8  # [-] relative-bearing sectors of the slot embedding
    relevance_m: float = 100.0  # [m] evaluate / train on opponents within |Δs| ≤ this at t
    track: str = "yas_north"  # circuit whose local context (κ, speed profile) the model holds
    profile_a_lat: float = 22.0  # [m/s²] lateral acceleration of the context speed profile
    profile_a_acc: float = 8.0  # [m/s²] its acceleration limit
    profile_a_brake: float = 25.0  # [m/s²] its braking limit
    profile_v_max: float = 68.0  # [m/s] its top speed
    epochs: int = 60  # [-] passes over the training windows
    batch: int = 512  # [-] windows per gradient step
    lr: float = 5e-3  # [-] Adam learning rate (cosine-decayed to lr / 20)
    grad_clip: float = 1.0  # [-] gradient-norm clip
    velocity_weight: float = 0.2  # [s] weight of the velocity error [m/s] in the loss [m]
    max_train_s: float = 540.0  # [s] wall-clock budget of train_interaction
    seed: int = 0  # [-] torch seed of initialisation and shuffling

    def __post_init__(self) -> None:
        positive = (
            "dt",
            "lr",
            "grad_clip",
            "max_train_s",
            "relevance_m",
            "profile_a_lat",
            "profile_a_acc",
            "profile_a_brake",
            "profile_v_max",
        )
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(
                    f"InteractionSettings.{name} must be > 0, got {getattr(self, name)}"
                )
        for name in ("horizon_steps", "hidden", "latent", "sectors", "epochs", "batch"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"InteractionSettings.{name} must be an int ≥ 1, got {v!r}")
        if self.sectors < 2:
            raise ValueError(f"InteractionSettings.sectors must be ≥ 2, got {self.sectors}")
        if self.velocity_weight < 0.0:
            raise ValueError(f"velocity_weight must be ≥ 0, got {self.velocity_weight}")

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> InteractionSettings:
        data = json.loads(text)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown InteractionSettings keys {unknown}; known: {sorted(known)}")
        return cls(**data)


# ---------------------------------------------------------------------- shared math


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
    track_length: float,
    dt: float,
    sectors: int,
    compiled: bool = False,
) -> A:
    """The interaction rollout W^H (eq. supp_wm_rollout), written once for numpy and torch.

    Args:
        p: the parameters by name (see :meth:`InteractionModel._shapes`).
        table: (3G, D + 2) the context table of :func:`_context_table`.
        ego_future: (B, H+1, 4) ego ``[s, l, v_s, v_l]`` at t … t+H.
        opponents: (B, J, 4) opponent states at t.
        present: (B, J) bool.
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
    ctx = table[:n_g, -2:]  # (G, 2) [v_p, κ]
    e0 = ego_future[:, 0]  # (B, 4)
    a_ego = (ego_future[:, 1:, 2:4] - ego_future[:, :-1, 2:4]) * (1.0 / dt)  # (B, H, 2)

    # 1. encodings at t
    o_s, o_l = opponents[..., 0].reshape(n), opponents[..., 1].reshape(n)
    o_vs, o_vl = opponents[..., 2].reshape(n), opponents[..., 3].reshape(n)
    e0_rep = xp.repeat_rows(e0, n_j)  # (N, 4)
    ds0 = _wrap_half(xp, o_s - e0_rep[:, 0], track_length)  # (N,) [m]
    dl0 = o_l - e0_rep[:, 1]
    c0 = ctx[xp.cell(o_s, inv_ds, track_length, n_g)]  # (N, 2) [v_p, κ] at the opponent
    v_p0 = c0[:, 0]
    # the speed profile around it (where it brakes, where it accelerates)
    v_near = [ctx[xp.cell(o_s + off, inv_ds, track_length, n_g)][:, 0] for off in _CTX_OFFSETS]
    pace0 = o_vs / (xp.relu(v_p0 - 1.0) + 1.0)  # [-] its speed / the context speed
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
            pace0,
        ],
        -1,
    )  # (N, 8 + len(_CTX_OFFSETS))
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
    # acceleration / S_A (Wa), the context at the agent [v_p/S_V, κ S_K] (Wctx) and the car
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
        g = xp.take_rows(table, x[:, 0] * inv_ds + s_cell0)  # (N, D + 2)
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
    """(3G, D + 2): per context cell ``[[v_p/S_V, κ S_K] @ Wctx, v_p, κ]``, three laps long
    so that a cell index needs no wrap (``x_0 + s_ego(t) + L`` stays in [0, 3L) while
    ``|x_0| < L/2 − 210 m``). Depends on the weights only: the kernel computes it once."""
    feat = xp.stack([ctx[:, 0] * (1.0 / _S_V), ctx[:, 1] * _S_K], -1) @ p["tr.Wctx"]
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


def constant_velocity(
    opponents: npt.ArrayLike, H: int, dt: float, track_length: float | None = None
) -> FloatArray:
    """The constant-velocity baseline in track coordinates: ``s += v_s dt``, ``l += v_l dt``.

    Args:
        opponents: (B, J, 4) ``[s, l, v_s, v_l]`` at t [m, m, m/s, m/s].
        H: number of steps; dt: step [s]; track_length: L [m], to wrap ``s`` to [0, L)
            (``None``: ``s`` keeps counting).
    Returns (B, J, H+1, 4), index 0 the input state.
    """
    o = np.asarray(opponents, dtype=np.float64)
    if o.ndim != 3 or o.shape[-1] != 4:
        raise ValueError(f"opponents must be (B, J, 4), got {o.shape}")
    if H < 0:
        raise ValueError(f"H must be ≥ 0, got {H}")
    return _constant_velocity(_NP, o, H, dt, 0.0 if track_length is None else float(track_length))


def track_context(settings: InteractionSettings) -> tuple[FloatArray, float]:
    """The local track context of ``settings.track`` (S4.2's w_t): (G, 2) ``[v_p, κ]`` on
    the centerline grid ``s_i = i L / G`` and L [m].

    ``κ`` [1/m] is the centerline curvature, ``v_p`` [m/s] a curvature-limited speed
    profile (``√(a_lat/|κ|)`` capped at ``v_max``, then acceleration / braking passes with
    the ``profile_*`` limits) — where a racing car can go fast and where it must brake.
    """
    from racing.sim.opponents import OpponentSettings, speed_profile
    from racing.track import load_track

    track = load_track(settings.track)
    v_p = speed_profile(
        track,
        OpponentSettings(
            a_lat=settings.profile_a_lat,
            a_acc=settings.profile_a_acc,
            a_brake=settings.profile_a_brake,
            v_max=settings.profile_v_max,
        ),
    )
    return np.column_stack([v_p, track.kappa]).astype(np.float64), float(track.L)


def _check_length(track_length: float, expected: float, track: str) -> None:
    if abs(float(track_length) - expected) > 1e-3:
        raise ValueError(
            f"track_length {track_length} m does not match the model's track {track!r} "
            f"(L = {expected:.3f} m)"
        )


def _check_inputs(ego_future: Any, opponents: Any, present: Any, track_length: float) -> None:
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
    if not track_length > 0.0:
        raise ValueError(f"track_length must be > 0 m, got {track_length}")


# ---------------------------------------------------------------------- torch model


class InteractionModel(nn.Module):
    """The interaction prediction model of S4.2 (torch, for training; see the module doc)."""

    def __init__(self, settings: InteractionSettings | None = None) -> None:
        super().__init__()
        self.settings = st = settings or InteractionSettings()
        ctx, self.track_length = track_context(st)
        self.ctx: Tensor
        self.register_buffer("ctx", torch.as_tensor(ctx, dtype=torch.float32), persistent=False)
        torch.manual_seed(st.seed)
        self.p = nn.ParameterDict()
        for name, shape in self._shapes().items():
            if name in ("tr.W3", "gains"):
                t = torch.zeros(shape)  # the untrained model is constant velocity
            elif ".b" in name:
                t = torch.zeros(shape)
            elif name == "slot":
                t = 0.1 * torch.randn(shape)
            else:
                t = torch.randn(shape) / math.sqrt(shape[0])
            self.p[name.replace(".", "__")] = nn.Parameter(t)

    def _shapes(self) -> dict[str, tuple[int, ...]]:
        st = self.settings
        d, z = st.hidden, st.latent
        return {
            "enc_o.W1": (8 + len(_CTX_OFFSETS), d),
            "enc_o.b1": (d,),
            "enc_o.W2": (d, d),
            "enc_o.b2": (d,),
            "slot": (st.sectors, d),
            "enc_e.W1": (5, d),
            "enc_e.b1": (d,),
            "enc_e.W2": (d, d),
            "enc_e.b2": (d,),
            "att.Wq": (d, d),
            "att.Wk": (d, d),
            "att.Wv": (d, d),
            "int.W1": (3 * d, d),
            "int.b1": (d,),
            "int.W2": (d, d),
            "int.b2": (d,),
            "int.W3": (d, 2 + z),
            "int.b3": (2 + z,),
            "tr.Wx": (7, d),
            "tr.Wc": (2 + z, d),
            "tr.Wa": (2, d),
            "tr.Wctx": (2, d),
            "tr.Wf": (2, d),
            "tr.b1": (d,),
            "tr.W2": (d, d),
            "tr.b2": (d,),
            "tr.W3": (d, 4),
            "tr.b3": (4,),
            "gains": (4,),  # k_v [1/s], k_l [1/s²], c_l [1/s], g_κ [-], each / _GAIN_SCALE
        }

    def params(self) -> dict[str, Tensor]:
        """The parameters by their dotted names (the layout :func:`_rollout` reads)."""
        return {k.replace("__", "."): v for k, v in self.p.items()}

    def rollout(
        self, ego_future: Tensor, opponents: Tensor, present: Tensor, track_length: float
    ) -> Tensor:
        """Predicted opponent states (B, J, H+1, 4) [m, m, m/s, m/s] (eq. supp_wm_rollout).

        Args:
            ego_future: (B, H+1, 4) the ego candidate's ``[s, l, v_s, v_l]`` at t … t+H.
            opponents: (B, J, 4) opponent states at t, J ∈ 0…4.
            present: (B, J) bool, absent opponents do not influence the others.
            track_length: L [m].
        Index 0 of the result is the input state; ``s`` is wrapped to [0, L); absent
        opponents' rows are their constant-velocity extrapolation. Computed in the
        parameters' dtype.
        """
        _check_inputs(ego_future, opponents, present, track_length)
        _check_length(track_length, self.track_length, self.settings.track)
        dtype = self.p["gains"].dtype
        params = self.params()
        return _rollout(
            _TORCH,
            params,
            _context_table(_TORCH, params, self.ctx.to(dtype)),
            ego_future.to(dtype),
            opponents.to(dtype),
            present.to(torch.bool),
            float(track_length),
            self.settings.dt,
            self.settings.sectors,
        )

    def kernel(self) -> InteractionKernel:
        """A float64 numpy snapshot of the current weights."""
        with torch.no_grad():
            weights = {
                k: v.detach().to(torch.float64).numpy().copy() for k, v in self.params().items()
            }
        return InteractionKernel(
            weights,
            self.ctx.to(torch.float64).numpy().copy(),
            self.track_length,
            dt=self.settings.dt,
            sectors=self.settings.sectors,
            track=self.settings.track,
        )


class InteractionKernel:
    """The interaction model in numpy float64, for the planner (no torch in its methods).

    ``rollout`` takes and returns the shapes of :meth:`InteractionModel.rollout`.
    """

    def __init__(
        self,
        weights: Mapping[str, FloatArray],
        ctx: FloatArray,
        track_length: float,
        *,
        dt: float,
        sectors: int,
        track: str,
        compiled: bool = True,
    ) -> None:
        self.weights = {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in weights.items()}
        self.compiled = compiled  # the transition compiled (``_jit``); False: numpy steps
        self.ctx = np.ascontiguousarray(ctx, dtype=np.float64)  # (G, 2) [v_p, κ]
        self.track_length = float(track_length)  # [m] L of the context's track
        self.dt = float(dt)  # [s] step
        self.sectors = int(sectors)
        self.track = track
        self._table = _context_table(_NP, self.weights, self.ctx)  # (3G, D + 2)

    def rollout(
        self,
        ego_future: npt.ArrayLike,
        opponents: npt.ArrayLike,
        present: npt.ArrayLike,
        track_length: float,
    ) -> FloatArray:
        """(B, J, H+1, 4) predicted opponent states; see :meth:`InteractionModel.rollout`."""
        e = np.asarray(ego_future, dtype=np.float64)
        o = np.asarray(opponents, dtype=np.float64)
        pr = np.asarray(present, dtype=bool)
        _check_inputs(e, o, pr, track_length)
        _check_length(track_length, self.track_length, self.track)
        return _rollout(
            _NP,
            self.weights,
            self._table,
            e,
            o,
            pr,
            float(track_length),
            self.dt,
            self.sectors,
            self.compiled,
        )


# ---------------------------------------------------------------------- data


@dataclass(frozen=True)
class InteractionWindows:
    """Samples ``(w_t, ego_{t:t+H}, o_{t:t+H})`` of recorded episodes (D_real, S7.1).

    N windows, each an episode row t with H future rows inside the same episode.
    """

    ego_future: FloatArray  # (N, H+1, 4) ego [s, l, v_s, v_l] at t … t+H
    opponents: FloatArray  # (N, 4, 4) opponent states at t
    present: BoolArray  # (N, 4) present at t (the model's input mask)
    target: FloatArray  # (N, 4, H+1, 4) recorded opponent states at t … t+H
    relevant: BoolArray  # (N, 4) present over the whole window and |Δs| ≤ relevance_m at t
    track_length: FloatArray  # (N,) L [m]

    def __len__(self) -> int:
        return int(self.ego_future.shape[0])


def windows(
    episodes: Sequence[RecordedEpisode], H: int = 30, *, relevance_m: float = 100.0
) -> InteractionWindows:
    """All H-step windows of the episodes (stride one row, never across an episode's end).

    An opponent is *relevant* in a window when it is present at every row t … t+H and
    within ``|Δs| ≤ relevance_m`` [m] of the ego at t (Δs wrapped at the start/finish line);
    only relevant opponents are trained on and evaluated.
    """
    from racing.track import load_track

    parts: dict[str, list[Any]] = {k: [] for k in ("e", "o", "p", "y", "r", "L")}
    for ep in episodes:
        world = ep.world
        t_n = world.shape[0]
        if t_n < H + 1:
            continue
        length = float(load_track(ep.meta["track"]).L)
        idx = np.arange(t_n - H)[:, None] + np.arange(H + 1)[None, :]  # (n, H+1)
        win = world[idx]  # (n, H+1, 5, 5)
        ego = win[:, :, 0, :4]
        opp = win[:, :, 1:, :].transpose(0, 2, 1, 3)  # (n, 4, H+1, 5)
        pres = opp[..., 4] > 0.5
        ds0 = np.mod(opp[:, :, 0, 0] - ego[:, None, 0, 0], length)
        ds0 = np.where(ds0 > 0.5 * length, ds0 - length, ds0)
        parts["e"].append(ego)
        parts["o"].append(opp[:, :, 0, :4])
        parts["p"].append(pres[:, :, 0])
        parts["y"].append(opp[..., :4])
        parts["r"].append(pres.all(-1) & (np.abs(ds0) <= relevance_m))
        parts["L"].append(np.full(len(idx), length))
    if not parts["e"]:
        raise ValueError(f"no episode has the {H + 1} rows a {H}-step window needs")
    return InteractionWindows(
        ego_future=np.concatenate(parts["e"]),
        opponents=np.concatenate(parts["o"]),
        present=np.concatenate(parts["p"]),
        target=np.concatenate(parts["y"]),
        relevant=np.concatenate(parts["r"]),
        track_length=np.concatenate(parts["L"]),
    )


# ---------------------------------------------------------------------- training


@dataclass(frozen=True)
class InteractionTrainReport:
    """What :func:`train_interaction` did."""

    epoch_losses: list[float]  # per epoch, mean training loss [m]
    train_s: float  # [s] wall-clock time
    n_windows: int  # training windows with at least one relevant opponent
    n_samples: int  # relevant opponent trajectories
    metadata: dict[str, Any]  # JSON-serialisable, for the saved model


def _loss(
    pred: Tensor, target: Tensor, mask: Tensor, length: Tensor, velocity_weight: float
) -> Tensor:
    """Multi-step eq. supp_s7_update_int: mean over steps 1…H and relevant opponents of the
    displacement ``‖(Δs, Δl)‖`` [m] plus ``velocity_weight`` × ``‖(Δv_s, Δv_l)‖``."""
    ds = torch.remainder(pred[..., 1:, 0] - target[..., 1:, 0], length[:, None, None])
    ds = torch.where(ds > 0.5 * length[:, None, None], ds - length[:, None, None], ds)
    dl = pred[..., 1:, 1] - target[..., 1:, 1]
    pos = torch.sqrt(ds * ds + dl * dl + 1e-4)
    dv = pred[..., 1:, 2:4] - target[..., 1:, 2:4]
    vel = torch.sqrt((dv * dv).sum(-1) + 1e-4)
    per = (pos + velocity_weight * vel).mean(-1)  # (B, J)
    m = mask.to(per.dtype)
    return (per * m).sum() / m.sum().clamp(min=1.0)


def train_interaction(
    model: InteractionModel,
    train_episodes: Sequence[RecordedEpisode],
    settings: InteractionSettings | None = None,
    *,
    progress: Callable[[int, float], None] | None = None,
) -> InteractionTrainReport:
    """Fit ``model`` by multi-step supervised world-state prediction (S7.2,
    eq. supp_s7_update_int): full H-step rollouts (BPTT), Adam with a cosine schedule.

    Stops after ``settings.epochs`` or when ``settings.max_train_s`` [s] have passed.
    ``progress(epoch, mean_loss)`` is called after each epoch. Returns the per-epoch
    losses and metadata (settings, sample counts, time, data files).
    """
    st = settings or model.settings
    if model.settings.hidden != st.hidden or model.settings.latent != st.latent:
        raise ValueError("settings must describe the model's network (hidden, latent)")
    t0 = time.perf_counter()
    wins = windows(train_episodes, st.horizon_steps, relevance_m=st.relevance_m)
    keep = wins.relevant.any(-1)
    ego = torch.as_tensor(wins.ego_future[keep], dtype=torch.float32)
    opp = torch.as_tensor(wins.opponents[keep], dtype=torch.float32)
    pres = torch.as_tensor(wins.present[keep])
    tgt = torch.as_tensor(wins.target[keep], dtype=torch.float32)
    rel = torch.as_tensor(wins.relevant[keep])
    length = torch.as_tensor(wins.track_length[keep], dtype=torch.float32)
    n = int(ego.shape[0])
    if n == 0:
        raise ValueError("no training window has a relevant opponent")
    for ep in train_episodes:
        if ep.meta.get("track") != st.track:
            raise ValueError(
                f"{ep.path}: track {ep.meta.get('track')!r}, the model's is {st.track!r}"
            )
    model.float().train()
    gen = torch.Generator().manual_seed(st.seed)
    opt = torch.optim.Adam(model.parameters(), lr=st.lr)
    steps_per_epoch = math.ceil(n / st.batch)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(
        opt, T_max=st.epochs * steps_per_epoch, eta_min=st.lr / 20.0
    )
    losses: list[float] = []
    for epoch in range(st.epochs):
        perm = torch.randperm(n, generator=gen)
        total, count = 0.0, 0
        for i in range(0, n, st.batch):
            b = perm[i : i + st.batch]
            pred = model.rollout(ego[b], opp[b], pres[b], model.track_length)
            loss = _loss(pred, tgt[b], rel[b], length[b], st.velocity_weight)
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), st.grad_clip)
            opt.step()
            sched.step()
            total += float(loss.detach()) * b.numel()
            count += b.numel()
        losses.append(total / count)
        if progress is not None:
            progress(epoch, losses[-1])
        if time.perf_counter() - t0 > st.max_train_s:
            break
    model.eval()
    train_s = time.perf_counter() - t0
    metadata = {
        "format": FORMAT,
        "settings": dataclasses.asdict(st),
        "epochs_run": len(losses),
        "final_loss_m": losses[-1],
        "train_s": train_s,
        "n_windows": n,
        "n_samples": int(rel.sum()),
        "episodes": [ep.path.name for ep in train_episodes],
        "torch": torch.__version__,
    }
    return InteractionTrainReport(losses, train_s, n, int(rel.sum()), metadata)


# ---------------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class InteractionMetrics:
    """ADE / FDE (S3.1, eq. supp_ade, supp_fde) of relevant opponents in (s, l) [m]."""

    ade_mean_m: float
    ade_median_m: float
    fde_mean_m: float
    fde_median_m: float
    ade_cv_mean_m: float  # the constant-velocity baseline
    ade_cv_median_m: float
    fde_cv_mean_m: float
    fde_cv_median_m: float
    n_samples: int  # opponent trajectories evaluated
    horizon_s: float  # [s] H dt


def _displacements(pred: FloatArray, target: FloatArray, length: FloatArray) -> FloatArray:
    """(…, H) ‖(Δs, Δl)‖ [m] at steps 1…H, Δs wrapped; pred / target (…, H+1, 4)."""
    ds = np.mod(pred[..., 1:, 0] - target[..., 1:, 0], length)
    ds = np.where(ds > 0.5 * length, ds - length, ds)
    return np.asarray(np.hypot(ds, pred[..., 1:, 1] - target[..., 1:, 1]))


@dataclass(frozen=True)
class DisplacementErrors:
    """Per opponent trajectory (N,): ADE and FDE [m] of the model and of constant velocity."""

    ade: FloatArray
    fde: FloatArray
    ade_cv: FloatArray
    fde_cv: FloatArray
    horizon_s: float  # [s] H dt


def displacement_errors(
    model_or_kernel: InteractionModel | InteractionKernel,
    episodes: Sequence[RecordedEpisode],
    *,
    H: int = 30,
    relevance_m: float = 100.0,
    batch: int = 4096,
) -> DisplacementErrors:
    """ADE / FDE (S3.1) over H steps of every relevant opponent in every window of
    ``episodes`` (see :func:`windows`), for the model (its float64 kernel) and the CV
    baseline. Raises ValueError if no window has a relevant opponent."""
    kernel = (
        model_or_kernel.kernel()
        if isinstance(model_or_kernel, InteractionModel)
        else model_or_kernel
    )
    wins = windows(episodes, H, relevance_m=relevance_m)
    ade, fde, ade_cv, fde_cv = [], [], [], []
    for L in np.unique(wins.track_length):
        idx = np.flatnonzero((wins.track_length == L) & wins.relevant.any(-1))
        for i in range(0, idx.size, batch):
            b = idx[i : i + batch]
            pred = kernel.rollout(wins.ego_future[b], wins.opponents[b], wins.present[b], float(L))
            cv = constant_velocity(wins.opponents[b], H, kernel.dt, float(L))
            m = wins.relevant[b]
            d = _displacements(pred, wins.target[b], L)[m]  # (n, H)
            d_cv = _displacements(cv, wins.target[b], L)[m]
            ade.append(d.mean(-1))
            fde.append(d[:, -1])
            ade_cv.append(d_cv.mean(-1))
            fde_cv.append(d_cv[:, -1])
    if not ade:
        raise ValueError("no relevant opponent trajectory to evaluate")
    a, f, ac, fc = (np.concatenate(x) for x in (ade, fde, ade_cv, fde_cv))
    return DisplacementErrors(a, f, ac, fc, H * kernel.dt)


def evaluate(
    model_or_kernel: InteractionModel | InteractionKernel,
    episodes: Sequence[RecordedEpisode],
    *,
    H: int = 30,
    relevance_m: float = 100.0,
    batch: int = 4096,
) -> InteractionMetrics:
    """Means and medians of :func:`displacement_errors`."""
    e = displacement_errors(model_or_kernel, episodes, H=H, relevance_m=relevance_m, batch=batch)
    return InteractionMetrics(
        ade_mean_m=float(e.ade.mean()),
        ade_median_m=float(np.median(e.ade)),
        fde_mean_m=float(e.fde.mean()),
        fde_median_m=float(np.median(e.fde)),
        ade_cv_mean_m=float(e.ade_cv.mean()),
        ade_cv_median_m=float(np.median(e.ade_cv)),
        fde_cv_mean_m=float(e.fde_cv.mean()),
        fde_cv_median_m=float(np.median(e.fde_cv)),
        n_samples=int(e.ade.size),
        horizon_s=e.horizon_s,
    )


# ---------------------------------------------------------------------- persistence


def save(
    model: InteractionModel, path: str | Path, metadata: Mapping[str, Any] | None = None
) -> None:
    """Write ``{format, settings (JSON), state_dict, metadata (JSON)}`` with torch.save."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "format": FORMAT,
            "settings": model.settings.to_json(),
            "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "metadata": json.dumps(dict(metadata or {}), sort_keys=True),
        },
        path,
    )


def load(path: str | Path) -> tuple[InteractionModel, dict[str, Any]]:
    """Read a file written by :func:`save` (``torch.load(weights_only=True)``)."""
    data = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ValueError(f"{path}: not an interaction model (format {got!r}, want {FORMAT!r})")
    model = InteractionModel(InteractionSettings.from_json(data["settings"]))
    state = data["state_dict"]
    dtype = next(iter(state.values())).dtype
    model.to(dtype)
    model.load_state_dict(state)
    model.eval()
    meta: dict[str, Any] = json.loads(data["metadata"])
    return model, meta
