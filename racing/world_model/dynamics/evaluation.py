"""Multi-step prediction error of the ego-dynamics model (S3.1, eq. supp_ego_rmse)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from racing.world_model.dynamics.data import _VEL, Episodes, _accelerations, _windows
from racing.world_model.dynamics.model import EgoDynamicsModel

__all__ = ["ChannelRMSE", "evaluate_rmse"]


@dataclass(frozen=True)
class ChannelRMSE:
    """Multi-step prediction RMSE per channel (S3.1, eq. supp_ego_rmse) over a horizon of
    ``horizon`` steps."""

    vx: float  # [m/s]
    vy: float  # [m/s]
    r: float  # [rad/s]
    a_x: float  # [m/s²] a_x = v̇_x − v_y r from finite differences
    a_y: float  # [m/s²] a_y = v̇_y + v_x r from finite differences
    horizon: int  # [steps]
    n_windows: int = 0  # [-] windows averaged over


def evaluate_rmse(
    model: EgoDynamicsModel,
    episodes: Episodes,
    *,
    horizon: int | None = None,
    dt: float | None = None,
    chunk: int = 4096,
) -> ChannelRMSE:
    """Multi-step RMSE (S3.1, eq. supp_ego_rmse) of recursive :meth:`EgoDynamicsModel.rollout`
    over all windows of the episodes (each (states (T, 6), controls (T, 2)), sampled every
    ``dt`` [s], the model's if None), averaged over the ``horizon`` steps (the settings'
    ``eval_horizon`` if None); channels vx, vy, r, a_x, a_y."""
    H = horizon or model.settings.eval_horizon
    dt = dt or model.settings.dt
    dtype = next(model.parameters()).dtype
    xh, uh, uF, Y = _windows(episodes, model.h, H, dtype)
    sq = torch.zeros(5, dtype=dtype)
    with torch.no_grad():
        for i in range(0, xh.shape[0], chunk):
            sl = slice(i, i + chunk)
            P = model.rollout(xh[sl], uh[sl], uF[sl], dt)
            x0 = xh[sl, -1]
            err = torch.cat(
                (
                    P[..., _VEL] - Y[sl][..., _VEL],
                    _accelerations(x0, P, dt) - _accelerations(x0, Y[sl], dt),
                ),
                dim=-1,
            )
            sq += (err**2).sum(dim=(0, 1))
    W = int(xh.shape[0])
    rmse = torch.sqrt(sq / (W * H)).tolist()
    return ChannelRMSE(
        vx=rmse[0], vy=rmse[1], r=rmse[2], a_x=rmse[3], a_y=rmse[4], horizon=H, n_windows=W
    )
