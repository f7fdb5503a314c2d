"""Training of the interaction model (S7.2, eq. supp_s7_update_int): multi-step supervised
world-state prediction, back-propagated through the full H-step rollout."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from racing.world_model.dataset import RecordedEpisode
from racing.world_model.interaction.data import windows
from racing.world_model.interaction.model import InteractionModel, TrackContext, track_context
from racing.world_model.interaction.persistence import FORMAT
from racing.world_model.interaction.settings import InteractionSettings

__all__ = ["InteractionTrainReport", "train_interaction"]


@dataclass(frozen=True)
class InteractionTrainReport:
    """What :func:`train_interaction` did."""

    epoch_losses: list[float]  # per epoch, mean training loss [m]
    train_s: float  # [s] wall-clock time
    n_windows: int  # training windows with at least one relevant opponent
    n_samples: int  # relevant opponent trajectories
    metadata: dict[str, Any]  # JSON-serialisable, for the saved model


def _loss(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    length: Tensor,
    velocity_weight: float,
    horizon_weight: float = 0.0,
) -> Tensor:
    """Multi-step eq. supp_s7_update_int: mean over relevant opponents, and over steps
    k = 1…H with weights ∝ ``1 + horizon_weight k/H`` (mean 1), of the displacement
    ``‖(Δs, Δl)‖`` [m] plus ``velocity_weight`` × ``‖(Δv_s, Δv_l)‖``."""
    ds = torch.remainder(pred[..., 1:, 0] - target[..., 1:, 0], length[:, None, None])
    ds = torch.where(ds > 0.5 * length[:, None, None], ds - length[:, None, None], ds)
    dl = pred[..., 1:, 1] - target[..., 1:, 1]
    pos = torch.sqrt(ds * ds + dl * dl + 1e-4)
    dv = pred[..., 1:, 2:4] - target[..., 1:, 2:4]
    vel = torch.sqrt((dv * dv).sum(-1) + 1e-4)
    n_h = pos.shape[-1]
    w = 1.0 + horizon_weight * torch.arange(1, n_h + 1, dtype=pos.dtype) / n_h
    per = ((pos + velocity_weight * vel) * (w / w.mean())).mean(-1)  # (B, J)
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
    losses and metadata (settings, sample counts, time, data files). Each batch holds
    windows of one circuit, rolled out on that circuit's context.
    """
    from racing.track import load_track

    st = settings or model.settings
    if model.settings.hidden != st.hidden or model.settings.latent != st.latent:
        raise ValueError("settings must describe the model's network (hidden, latent)")
    t0 = time.perf_counter()
    wins = windows(train_episodes, st.horizon_steps, relevance_m=st.relevance_m)
    keep = wins.relevant.any(-1)
    ego = torch.as_tensor(wins.ego_future[keep], dtype=torch.float32)
    opp = torch.as_tensor(wins.opponents[keep], dtype=torch.float32)
    pres = torch.as_tensor(wins.present[keep])
    acc = torch.as_tensor(wins.accel[keep], dtype=torch.float32)
    tgt = torch.as_tensor(wins.target[keep], dtype=torch.float32)
    rel = torch.as_tensor(wins.relevant[keep])
    length = torch.as_tensor(wins.track_length[keep], dtype=torch.float32)
    names = wins.track[keep]
    n = int(ego.shape[0])
    if n == 0:
        raise ValueError("no training window has a relevant opponent")
    circuits = sorted(set(names.tolist()))
    contexts: dict[str, TrackContext] = {c: track_context(load_track(c), st) for c in circuits}
    of_circuit = {c: torch.as_tensor((names == c).nonzero()[0]) for c in circuits}
    model.float().train()
    gen = torch.Generator().manual_seed(st.seed)
    opt = torch.optim.Adam(model.parameters(), lr=st.lr)
    steps_per_epoch = sum(math.ceil(len(i) / st.batch) for i in of_circuit.values())
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(
        opt, T_max=st.epochs * steps_per_epoch, eta_min=st.lr / 20.0
    )
    losses: list[float] = []
    for epoch in range(st.epochs):
        shuffled = {
            c: idx[torch.randperm(len(idx), generator=gen)] for c, idx in of_circuit.items()
        }
        batches = [
            (c, idx[i : i + st.batch])
            for c, idx in shuffled.items()
            for i in range(0, len(idx), st.batch)
        ]
        order = torch.randperm(len(batches), generator=gen).tolist()
        total, count = 0.0, 0
        for c, b in (batches[k] for k in order):
            pred = model.rollout(ego[b], opp[b], pres[b], contexts[c], acc[b])
            loss = _loss(pred, tgt[b], rel[b], length[b], st.velocity_weight, st.horizon_weight)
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
