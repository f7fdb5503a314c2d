"""Training of the ego-dynamics model (S7, eq. supp_s7_update_dyn): Adam on CPU, seeded."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import torch

from racing.world_model.dynamics.data import _VEL, Episodes, _windows
from racing.world_model.dynamics.evaluation import ChannelRMSE, evaluate_rmse
from racing.world_model.dynamics.model import EgoDynamicsModel
from racing.world_model.dynamics.settings import BackboneParams, DynamicsSettings, _settings_dict

__all__ = ["TrainingReport", "train_dynamics"]


@dataclass(frozen=True)
class TrainingReport:
    """What :func:`train_dynamics` did."""

    epoch_losses: tuple[float, ...]  # [-] mean normalised loss of each epoch
    rmse_before: ChannelRMSE  # multi-step RMSE on the training data before training
    rmse_after: ChannelRMSE  # ... and after
    params: BackboneParams  # identified θ_dyn
    n_windows: int  # [-] training windows per epoch
    seconds: float  # [s] wall time of the optimisation
    metadata: dict[str, Any] = field(default_factory=dict)  # JSON-serialisable summary


def train_dynamics(
    model: EgoDynamicsModel,
    episodes: Episodes,
    settings: DynamicsSettings | None = None,
    *,
    progress: Callable[[int, float], None] | None = None,
) -> TrainingReport:
    """Fit θ_dyn and θ_res by eq. supp_s7_update_dyn with Adam, on CPU, seeded.

    The loss of a window is the squared next-state error of (vx, vy, r), each divided by its
    ``loss_scale``, plus ``multistep_weight`` times the same error averaged over a recursive
    rollout of ``multistep_horizon`` steps (the pose is the backbone's kinematics, not
    fitted). With ``use_residual=False`` only θ_dyn is fitted.

    Args:
        model: the model to train (in place), in its own dtype.
        episodes: trajectories of any lengths, each (states (T, 6), controls (T, 2)) sampled
            every ``settings.dt`` [s]; controls[k] is held from states[k] to states[k + 1].
        settings: training settings (the model's if None).
        progress: called with (epoch, mean loss) after each epoch.

    Returns:
        The :class:`TrainingReport`.
    """
    s = settings or model.settings
    dtype = next(model.parameters()).dtype
    episodes = list(episodes)
    rmse_before = evaluate_rmse(model, episodes, horizon=s.eval_horizon, dt=s.dt)
    H = s.multistep_horizon
    xh, uh, uF, Y = _windows(episodes, model.h, H, dtype)
    W = xh.shape[0]
    scale = torch.tensor(s.loss_scale, dtype=dtype)
    groups: list[dict[str, Any]] = [
        {"params": list(model.backbone.parameters()), "lr": s.lr_backbone}
    ]
    if model.use_residual:
        groups.append({"params": list(model.residual.parameters()), "lr": s.lr_residual})
    opt = torch.optim.Adam(groups)
    gen = torch.Generator().manual_seed(s.seed)
    losses: list[float] = []
    t0 = time.perf_counter()
    model.train()
    for epoch in range(s.epochs):
        perm = torch.randperm(W, generator=gen)
        total = 0.0
        for i in range(0, W, s.batch_size):
            b = perm[i : i + s.batch_size]
            P = model.rollout(xh[b], uh[b], uF[b], s.dt)
            e2 = (((P[..., _VEL] - Y[b][..., _VEL]) / scale) ** 2).sum(-1)  # (B, H)
            loss = e2[:, 0].mean() + s.multistep_weight * e2.mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * b.numel()
        losses.append(total / W)
        if progress is not None:
            progress(epoch, losses[-1])
    model.eval()
    seconds = time.perf_counter() - t0
    rmse_after = evaluate_rmse(model, episodes, horizon=s.eval_horizon, dt=s.dt)
    params = model.params()
    metadata = {
        "settings": _settings_dict(s),
        "params": asdict(params),
        "rmse_before": asdict(rmse_before),
        "rmse_after": asdict(rmse_after),
        "epoch_losses": losses,
        "n_windows": W,
        "seconds": seconds,
    }
    return TrainingReport(
        epoch_losses=tuple(losses),
        rmse_before=rmse_before,
        rmse_after=rmse_after,
        params=params,
        n_windows=W,
        seconds=seconds,
        metadata=metadata,
    )
