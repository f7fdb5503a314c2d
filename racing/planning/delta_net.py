"""The learned multimodal delta planner φ (S5.2, eq. supp_delta_traj) and its best-of-K
update (S7.5, eq. supp_planner_update).

Δτ^k = φ^k(w_{t−h:t}; θ_φ), k = 1 … K_φ, is a small transformer over three kinds of token,
all in the ego's frame at t (s measured from the ego's s_t, wrapped on the circuit):

* one **ego history** token: the last h planner cycles' (s − s_t, l, v_x) (3h values);
* **opponent history** tokens, one per slot for the J opponents nearest in s now (within
  ``opp_range_m``), each with its last h cycles' (s − s_t, l, v_s, seen) (4h values); empty
  slots are masked out of the attention;
* **local track** tokens, one per knot u_m of the path (M of them): (u_m, reach, κ, w_left,
  w_right, l_ref, v_ref) at s_t + u_m · reach, with l_ref and v_ref the main decision
  trajectory τ_ref's.

Pre-LN encoder layers (multi-head self-attention and a ReLU feed-forward), then the ego
token's output and the masked mean of all tokens go through a ReLU head to K_φ × M lateral
offsets ``dl_max · tanh(·)`` [m] at the knots u_m = m/M (m = 1 … M; Δl(0) = 0). Between the
knots the offsets are a clamped cubic spline (zero slope at both ends: a mode leaves τ_ref
tangentially and holds its offset at the end), evaluated on the planner's node grid.

:class:`LearnedDeltaPlanner` (``"learned"`` in ``DELTA_PLANNERS``) keeps the history, adds the
hold mode (Δl = 0, so that τ_ref itself and the S5.5 braking fallback stay candidates) to
the K_φ = 8 learned ones, clips every mode's target positions into the track as the
geometric manifold does, and crosses them with the same speed rows: 9 × 4 = 36 candidates.

:func:`train_delta_net` minimises eq. supp_planner_update, Σ min_k ‖τ^gt − τ^k‖², on the
knots the realised future covers (a mask), plus ``all_modes_weight`` × the mean over all
modes (a relaxed winner-takes-all, so that no head is left untrained). Deployment is numpy
(:class:`DeltaNet`); torch is needed for training only.
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.interpolate import CubicSpline

from racing.geometry import wrap_progress
from racing.planning.candidates import (
    DELTA_PLANNERS,
    CandidateSettings,
    DeltaModes,
    cross_speed_rows,
    geometric_lateral,
    lane_bounds,
)
from racing.planning.decision import Reference, soft_clip
from racing.track import Track
from racing.world_model.rollout import WorldState

__all__ = [
    "DELTA_DIR",
    "TOKEN_FORMAT",
    "DeltaHistory",
    "DeltaNet",
    "DeltaNetSettings",
    "DeltaTokens",
    "LearnedDeltaPlanner",
    "best_of_k_error",
    "delta_version",
    "knots",
    "load_delta_net",
    "mirrored",
    "save_delta_net",
    "spline_on_nodes",
    "train_delta_net",
]

FloatArray = npt.NDArray[np.float64]

#: the shipped planner weights: ``delta.npz`` and ``metadata.json``
DELTA_DIR = Path(__file__).resolve().parents[2] / "models" / "planner"
#: what the tokens hold; a file trained on another layout is refused
TOKEN_FORMAT = "limitrace.delta_tokens/1"
_TRACK_FEATURES = 7


@dataclass(frozen=True)
class DeltaNetSettings:
    """φ's inputs, size and training (S5.2, S7.5)."""

    h: int = 10  # [-] history length, in planner cycles (1 s at 10 Hz)
    J: int = 4  # [-] opponent slots
    M: int = 8  # [-] knots (and track tokens) along the path
    K: int = 4  # [-] learned modes (the hold mode and the fixed anchors come on top)
    d_model: int = 32  # [-] token width
    heads: int = 4
    layers: int = 2
    ffn: int = 64  # [-] feed-forward width
    head_hidden: int = 64  # [-] output head width
    dl_max: float = 8.0  # [m] largest lateral offset a mode can ask for
    opp_range_m: float = 100.0  # [m] opponents within this |s − s_t| fill the slots
    # training
    steps: int = 4000
    batch: int = 256
    lr: float = 2e-3
    all_modes_weight: float = 0.02  # [-] relaxed winner-takes-all
    weight_decay: float = 0.0  # [-] AdamW's decoupled weight decay
    mirror: bool = True  # [-] also train on every sample mirrored left ↔ right
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("h", "J", "M", "K", "d_model", "heads", "layers", "ffn", "steps", "batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"DeltaNetSettings.{name} must be >= 1")
        if self.d_model % self.heads:
            raise ValueError("DeltaNetSettings.d_model must be a multiple of heads")
        if not self.dl_max > 0.0:
            raise ValueError("DeltaNetSettings.dl_max must be > 0")


def knots(M: int) -> FloatArray:
    """u_m = m / M, m = 1 … M (M,): the knots' fractions of the path's reach."""
    return np.arange(1, M + 1, dtype=np.float64) / M


def spline_on_nodes(dl_knots: FloatArray, u_nodes: FloatArray) -> FloatArray:
    """(K, N) offsets [m] on nodes at fractions u_nodes (N,) ∈ [0, 1] of the reach, from
    (K, M) offsets at :func:`knots`: a clamped cubic through (0, 0) and the knots."""
    dl = np.asarray(dl_knots, dtype=np.float64)
    M = dl.shape[-1]
    u = np.concatenate(([0.0], knots(M)))
    y = np.concatenate((np.zeros((*dl.shape[:-1], 1)), dl), axis=-1)
    cs = CubicSpline(u, y, axis=-1, bc_type="clamped")
    return np.asarray(cs(np.clip(u_nodes, 0.0, 1.0)), dtype=np.float64)


# --------------------------------------------------------------------------- tokens
@dataclass(frozen=True)
class DeltaTokens:
    """One sample's inputs: ego (3h,), opponents (J, 4h) with their mask (J,), track (M, 7)."""

    ego: FloatArray
    opp: FloatArray
    opp_mask: npt.NDArray[np.bool_]
    track: FloatArray


@dataclass(frozen=True)
class _Frame:
    s: float
    l: float  # noqa: E741
    v: float
    opponents: dict[int, tuple[float, float, float]]  # id -> s, l, v_s


class DeltaHistory:
    """w_{t−h:t} as φ reads it: the last h frames of the ego and the opponents (by id)."""

    def __init__(self, settings: DeltaNetSettings | None = None) -> None:
        self.settings = settings or DeltaNetSettings()
        self.frames: deque[_Frame] = deque(maxlen=self.settings.h)

    def reset(self) -> None:
        self.frames.clear()

    def push(self, w: WorldState) -> None:
        """Add w_t (one planner cycle)."""
        opp = np.asarray(w.opponents, dtype=np.float64).reshape(-1, 4)
        ids = np.asarray(w.ids, dtype=np.int64).reshape(-1)
        self.frames.append(
            _Frame(
                s=float(w.ego_frenet[0]),
                l=float(w.ego_frenet[1]),
                v=float(w.x[3]),
                opponents={
                    int(i): (float(o[0]), float(o[1]), float(o[2]))
                    for i, o in zip(ids, opp, strict=True)
                },
            )
        )

    def step(self, w: WorldState, ref: Reference, s_nodes: FloatArray, track: Track) -> DeltaTokens:
        """One planning cycle: push w_t, then the tokens for τ_ref on the path nodes s_nodes
        (N,) [m, unwrapped] (their span is the reach)."""
        self.push(w)
        return self.tokens(ref, float(s_nodes[-1] - s_nodes[0]), track)

    def tokens(self, ref: Reference, reach: float, track: Track) -> DeltaTokens:
        """The tokens of the latest frame (push first), for τ_ref and a path of ``reach`` [m]."""
        if not self.frames:
            raise ValueError("DeltaHistory.tokens: no frame pushed yet")
        st = self.settings
        frames = list(self.frames)
        frames = [frames[0]] * (st.h - len(frames)) + frames  # pad with the oldest
        now = frames[-1]
        L = track.L
        ego = np.array(
            [(float(wrap_progress(f.s - now.s, L)) / 20.0, f.l / 5.0, f.v / 50.0) for f in frames]
        ).reshape(-1)
        near = sorted(
            (
                (abs(float(wrap_progress(o[0] - now.s, L))), i)
                for i, o in now.opponents.items()
                if abs(float(wrap_progress(o[0] - now.s, L))) <= st.opp_range_m
            )
        )[: st.J]
        opp = np.zeros((st.J, 4 * st.h))
        mask = np.zeros(st.J, dtype=bool)
        for j, (_, i) in enumerate(near):
            mask[j] = True
            rows = []
            for f in frames:
                o = f.opponents.get(i)
                if o is None:
                    rows.append((0.0, 0.0, 0.0, 0.0))
                else:
                    ds = float(wrap_progress(o[0] - now.s, L))
                    rows.append((ds / 50.0, o[1] / 5.0, o[2] / 50.0, 1.0))
            opp[j] = np.asarray(rows).reshape(-1)
        u = knots(st.M)
        s_k = ref.s[0] + u * reach
        q = track.interp(s_k)
        trk = np.stack(
            (
                u,
                np.full_like(u, reach / 200.0),
                q.kappa * 30.0,
                q.w_left / 8.0,
                q.w_right / 8.0,
                ref.l_at(s_k) / 5.0,
                ref.v_at(s_k) / 50.0,
            ),
            axis=-1,
        )
        return DeltaTokens(ego=ego, opp=opp, opp_mask=mask, track=trk)


def stack_tokens(toks: list[DeltaTokens]) -> dict[str, FloatArray]:
    """A batch: ``ego`` (B, 3h), ``opp`` (B, J, 4h), ``opp_mask`` (B, J), ``track`` (B, M, 7)."""
    return {
        "ego": np.stack([t.ego for t in toks]),
        "opp": np.stack([t.opp for t in toks]),
        "opp_mask": np.stack([t.opp_mask for t in toks]),
        "track": np.stack([t.track for t in toks]),
    }


# --------------------------------------------------------------------------- numpy forward
def _layer_norm(x: FloatArray, g: FloatArray, b: FloatArray, eps: float = 1e-5) -> FloatArray:
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)
    return np.asarray((x - mu) / np.sqrt(var + eps) * g + b)


class DeltaNet:
    """φ in numpy: the arrays of a trained network (names as :func:`_torch_net` makes)."""

    def __init__(self, arrays: dict[str, FloatArray], settings: DeltaNetSettings) -> None:
        self.a = {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}
        self.settings = settings

    def __call__(self, batch: dict[str, FloatArray]) -> FloatArray:
        """(B, K, M) lateral offsets [m] at the knots for a batch of :func:`stack_tokens`."""
        a, st = self.a, self.settings
        lin = lambda x, n: x @ a[f"{n}.weight"].T + a[f"{n}.bias"]  # noqa: E731
        ego = lin(batch["ego"], "emb_ego")[:, None, :] + a["type_ego"]
        opp = lin(batch["opp"], "emb_opp") + a["type_opp"]
        trk = lin(batch["track"], "emb_track") + a["type_track"]
        x = np.concatenate((ego, opp, trk), axis=1)  # (B, T, d)
        B, T, d = x.shape
        valid = np.concatenate(
            (np.ones((B, 1), bool), batch["opp_mask"].astype(bool), np.ones((B, st.M), bool)),
            axis=1,
        )
        bias = np.where(valid, 0.0, -1e9)[:, None, None, :]  # (B, 1, 1, T)
        nh, dh = st.heads, d // st.heads
        for i in range(st.layers):
            p = f"layers.{i}"
            h = _layer_norm(x, a[f"{p}.ln1.weight"], a[f"{p}.ln1.bias"])
            qkv = lin(h, f"{p}.qkv").reshape(B, T, 3, nh, dh).transpose(2, 0, 3, 1, 4)
            q, k, v = qkv[0], qkv[1], qkv[2]  # (B, nh, T, dh)
            att = q @ k.transpose(0, 1, 3, 2) / math.sqrt(dh) + bias
            att = np.exp(att - att.max(-1, keepdims=True))
            att = att / att.sum(-1, keepdims=True)
            o = (att @ v).transpose(0, 2, 1, 3).reshape(B, T, d)
            x = x + lin(o, f"{p}.out")
            h = _layer_norm(x, a[f"{p}.ln2.weight"], a[f"{p}.ln2.bias"])
            x = x + lin(np.maximum(lin(h, f"{p}.ff1"), 0.0), f"{p}.ff2")
        x = _layer_norm(x, a["ln_f.weight"], a["ln_f.bias"])
        wv = valid[..., None].astype(np.float64)
        pooled = np.concatenate((x[:, 0], (x * wv).sum(1) / wv.sum(1)), axis=-1)
        out = lin(np.maximum(lin(pooled, "head1"), 0.0), "head2")
        return np.asarray(st.dl_max * np.tanh(out.reshape(B, st.K, st.M)), dtype=np.float64)


# --------------------------------------------------------------------------- torch (training)
def _torch_net(st: DeltaNetSettings) -> Any:
    """φ as a torch module with the same math as :class:`DeltaNet`."""
    import torch
    import torch.nn as nn

    class Layer(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.ln1 = nn.LayerNorm(st.d_model)
            self.qkv = nn.Linear(st.d_model, 3 * st.d_model)
            self.out = nn.Linear(st.d_model, st.d_model)
            self.ln2 = nn.LayerNorm(st.d_model)
            self.ff1 = nn.Linear(st.d_model, st.ffn)
            self.ff2 = nn.Linear(st.ffn, st.d_model)

        def forward(self, x: Any, bias: Any) -> Any:
            B, T, d = x.shape
            nh, dh = st.heads, d // st.heads
            qkv = self.qkv(self.ln1(x)).reshape(B, T, 3, nh, dh).permute(2, 0, 3, 1, 4)
            att = qkv[0] @ qkv[1].transpose(-1, -2) / math.sqrt(dh) + bias
            o = (torch.softmax(att, -1) @ qkv[2]).transpose(1, 2).reshape(B, T, d)
            x = x + self.out(o)
            return x + self.ff2(torch.relu(self.ff1(self.ln2(x))))

    class Phi(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            d = st.d_model
            self.emb_ego = nn.Linear(3 * st.h, d)
            self.emb_opp = nn.Linear(4 * st.h, d)
            self.emb_track = nn.Linear(_TRACK_FEATURES, d)
            self.type_ego = nn.Parameter(0.1 * torch.randn(d))
            self.type_opp = nn.Parameter(0.1 * torch.randn(d))
            self.type_track = nn.Parameter(0.1 * torch.randn(st.M, d))
            self.layers = nn.ModuleList([Layer() for _ in range(st.layers)])
            self.ln_f = nn.LayerNorm(d)
            self.head1 = nn.Linear(2 * d, st.head_hidden)
            self.head2 = nn.Linear(st.head_hidden, st.K * st.M)

        def forward(self, ego: Any, opp: Any, opp_mask: Any, track: Any) -> Any:
            B = ego.shape[0]
            x = torch.cat(
                (
                    (self.emb_ego(ego) + self.type_ego)[:, None, :],
                    self.emb_opp(opp) + self.type_opp,
                    self.emb_track(track) + self.type_track,
                ),
                dim=1,
            )
            ones = torch.ones(B, 1, dtype=torch.bool)
            valid = torch.cat((ones, opp_mask, ones.expand(B, st.M)), dim=1)
            bias = torch.where(valid, 0.0, -1e9)[:, None, None, :].to(x.dtype)
            for layer in self.layers:
                x = layer(x, bias)
            x = self.ln_f(x)
            wv = valid[..., None].to(x.dtype)
            pooled = torch.cat((x[:, 0], (x * wv).sum(1) / wv.sum(1)), dim=-1)
            out = self.head2(torch.relu(self.head1(pooled)))
            return st.dl_max * torch.tanh(out.reshape(B, st.K, st.M))

    return Phi()


def best_of_k_error(pred: FloatArray, target: FloatArray, mask: FloatArray) -> FloatArray:
    """(B,) min_k of the masked mean squared error [m²] between modes (B, K, M) and the
    realised future (B, M) on the knots it covers (mask (B, M), 1 = covered)."""
    m = np.asarray(mask, dtype=np.float64)
    se = ((np.asarray(pred) - np.asarray(target)[:, None, :]) ** 2 * m[:, None, :]).sum(-1)
    return np.asarray(se.min(1) / np.maximum(m.sum(-1), 1.0), dtype=np.float64)


def mirrored(
    batch: dict[str, FloatArray], target: FloatArray, st: DeltaNetSettings
) -> tuple[dict[str, FloatArray], FloatArray]:
    """The samples on the mirror image of their circuit (left ↔ right): every l, κ and τ_ref's
    l change sign, the widths swap, the target offsets change sign. A racing situation and its
    mirror image call for mirrored paths, so this doubles the data without inventing any."""
    ego = np.array(batch["ego"], dtype=np.float64, copy=True)
    ego[:, 1::3] *= -1.0
    opp = np.array(batch["opp"], dtype=np.float64, copy=True)
    opp[..., 1::4] *= -1.0
    trk = np.array(batch["track"], dtype=np.float64, copy=True)
    trk[..., 2] *= -1.0
    trk[..., [3, 4]] = trk[..., [4, 3]]
    trk[..., 5] *= -1.0
    out = {"ego": ego, "opp": opp, "opp_mask": np.asarray(batch["opp_mask"]), "track": trk}
    return out, -np.asarray(target, dtype=np.float64)


def train_delta_net(
    batch: dict[str, FloatArray],
    target: FloatArray,
    mask: FloatArray,
    settings: DeltaNetSettings | None = None,
    *,
    progress: Any = None,
) -> tuple[DeltaNet, list[float]]:
    """Eq. supp_planner_update on samples ``batch`` (:func:`stack_tokens`) with the realised
    offsets ``target`` (B, M) [m] at the knots and their ``mask`` (B, M). Returns the numpy
    network and the loss per 100 steps. Seeded; deterministic on one torch thread."""
    import torch

    st = settings or DeltaNetSettings()
    torch.manual_seed(st.seed)
    rng = np.random.default_rng(st.seed)
    if st.mirror:
        m_batch, m_target = mirrored(batch, target, st)
        batch = {k: np.concatenate((batch[k], m_batch[k])) for k in batch}
        target, mask = np.concatenate((target, m_target)), np.concatenate((mask, mask))
    net = _torch_net(st)  # float32 to train; deployed in float64
    opt = torch.optim.AdamW(net.parameters(), lr=st.lr, weight_decay=st.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=st.steps)
    data = {
        k: torch.as_tensor(v if k == "opp_mask" else np.asarray(v, dtype=np.float32))
        for k, v in batch.items()
    }
    y = torch.as_tensor(np.asarray(target, dtype=np.float32))
    m = torch.as_tensor(np.asarray(mask, dtype=np.float32))
    N = y.shape[0]
    curve: list[float] = []
    run = 0.0
    for step in range(1, st.steps + 1):
        idx = torch.as_tensor(rng.integers(0, N, size=min(st.batch, N)))
        pred = net(data["ego"][idx], data["opp"][idx], data["opp_mask"][idx], data["track"][idx])
        mi = m[idx]
        se = ((pred - y[idx][:, None, :]) ** 2 * mi[:, None, :]).sum(-1) / mi.sum(-1).clamp(
            min=1.0
        )[:, None]
        loss = se.min(1).values.mean() + st.all_modes_weight * se.mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        run += float(loss.detach())
        if step % 100 == 0:
            curve.append(run / 100)
            run = 0.0
        if progress is not None:
            progress(step, st.steps)
    arrays = {k: v.detach().double().numpy().copy() for k, v in net.state_dict().items()}
    return DeltaNet(arrays, st), curve


# --------------------------------------------------------------------------- files
def save_delta_net(folder: Path, net: DeltaNet, meta: dict[str, Any]) -> Path:
    """Write ``folder/delta.npz`` and ``folder/metadata.json`` (settings, token format and
    ``meta``); returns the weights' path."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "delta.npz"
    arrays: dict[str, Any] = dict(net.a)
    np.savez(path, **arrays)
    info = {"token_format": TOKEN_FORMAT, "settings": asdict(net.settings), **meta}
    (folder / "metadata.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    return path


def load_delta_net(folder: Path | str | None = None) -> DeltaNet:
    """The trained φ of a folder (the shipped one by default); clear errors for a missing
    file or a token layout this code does not make."""
    root = Path(folder) if folder else DELTA_DIR
    path = root / "delta.npz"
    if not path.exists():
        raise FileNotFoundError(
            f"{path}: no trained delta planner (train it with `limitrace train planner`)"
        )
    meta = json.loads((root / "metadata.json").read_text())
    if meta.get("token_format") != TOKEN_FORMAT:
        raise ValueError(
            f"{path} was trained on tokens {meta.get('token_format')!r}, this code makes "
            f"{TOKEN_FORMAT!r}: retrain with `limitrace train planner`"
        )
    known = {f.name for f in fields(DeltaNetSettings)}
    st = DeltaNetSettings(**{k: v for k, v in meta["settings"].items() if k in known})
    with np.load(path) as z:
        return DeltaNet({k: z[k] for k in z.files}, st)


def delta_version(folder: Path | str | None = None) -> str:
    """A short content hash of the shipped φ weights ('' if there are none)."""
    path = (Path(folder) if folder else DELTA_DIR) / "delta.npz"
    if not path.exists():
        return ""
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()[:8]


# --------------------------------------------------------------------------- the planner
class LearnedDeltaPlanner:
    """The hold mode, the fixed anchors (``CandidateSettings.anchors_m``: ±3 and ±8 m, as the
    geometric manifold builds them) and φ's K_φ = 4 modes, clipped into the track, × the
    speed rows: (1 + 4 + 4) × 4 = 36."""

    def __init__(self, settings: CandidateSettings | None = None, net: DeltaNet | None = None):
        self.settings = settings or CandidateSettings()
        self.net = net or load_delta_net()
        self.history = DeltaHistory(self.net.settings)
        n_lat = 1 + 2 * len(self.settings.anchors_m) + self.net.settings.K
        n_geo = 1 + 2 * len(self.settings.amplitudes_m)
        if n_lat != n_geo:
            raise ValueError(
                f"φ's {self.net.settings.K} modes with the hold mode and "
                f"{len(self.settings.anchors_m)} anchors per side make {n_lat} lateral modes, "
                f"not the {n_geo} of the candidate set ({self.settings.K} candidates)"
            )

    def reset(self) -> None:
        self.history.reset()

    def modes(
        self, ref: Reference, s_nodes: FloatArray, track: Track, w: WorldState | None = None
    ) -> DeltaModes:
        if w is None:
            raise ValueError("the learned delta planner needs the world state w_t")
        st = self.settings
        s0, reach = float(s_nodes[0]), float(s_nodes[-1] - s_nodes[0])
        tok = self.history.step(w, ref, s_nodes, track)
        dl_k = self.net(stack_tokens([tok]))[0]  # (K_φ, M)
        l_ref = ref.l_at(s_nodes)
        lo, hi = lane_bounds(track, s_nodes, st)
        raw = spline_on_nodes(dl_k, (s_nodes - s0) / max(reach, 1e-9))  # (K_φ, N)
        lat, names, amps = geometric_lateral(ref, s_nodes, track, st, st.anchors_m)
        for i, d in enumerate(raw, start=1):
            lat.append(soft_clip(l_ref + d, lo, hi, st.soft_clip_m) - l_ref)
            names.append(f"M{i}")
            amps.append(float(np.mean(lat[-1])))
        return cross_speed_rows(lat, names, amps, st)


DELTA_PLANNERS["learned"] = LearnedDeltaPlanner
