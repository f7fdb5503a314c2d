"""Training and evaluation windows of the ego-dynamics model (S4.1, S7) from recorded
trajectories."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor

__all__ = ["Episodes"]

Episodes = Sequence[tuple[npt.ArrayLike | Tensor, npt.ArrayLike | Tensor]]
"""Trajectories of any lengths: (states (T, 6), controls (T, 2)) per episode, sampled every
``dt``; controls[k] is the command held from states[k] to states[k + 1]."""
_VEL = slice(3, 6)  # (vx, vy, r) in the state


def _as_tensor(a: npt.ArrayLike | Tensor, dtype: torch.dtype) -> Tensor:
    if isinstance(a, Tensor):
        return a.detach().to(dtype=dtype, device="cpu")
    return torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=dtype)


def _windows(
    episodes: Episodes, h: int, H: int, dtype: torch.dtype
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """All windows of all episodes: history x (W, h, 6), history u (W, h, 2), future u
    (W, H, 2), target x_{t+1..t+H} (W, H, 6). Episodes shorter than h + H + 1 give none."""
    parts: list[tuple[Tensor, Tensor, Tensor, Tensor]] = []
    for states, controls in episodes:
        S, U = _as_tensor(states, dtype), _as_tensor(controls, dtype)
        if S.ndim != 2 or S.shape[-1] != 6 or U.shape != (S.shape[0], 2):
            raise ValueError(
                f"states (T, 6) and controls (T, 2) expected, got {S.shape}, {U.shape}"
            )
        if S.shape[0] - H <= h:
            continue  # too short
        starts = torch.arange(h, S.shape[0] - H)  # t: needs u_{t−h} and x_{t+H}
        t = starts[:, None]
        parts.append(
            (
                S[t - h + 1 + torch.arange(h)],  # x_{t−h+1..t}
                U[t - h + torch.arange(h)],  # u_{t−h..t−1}
                U[t + torch.arange(H)],  # u_{t..t+H−1}
                S[t + 1 + torch.arange(H)],  # x_{t+1..t+H}
            )
        )
    if not parts:
        raise ValueError(f"no episode is long enough for h={h}, H={H} (needs {h + H + 1} steps)")
    xh, uh, uF, Y = (torch.cat(c) for c in zip(*parts, strict=True))
    return xh, uh, uF, Y


def _accelerations(x0: Tensor, X: Tensor, dt: float) -> Tensor:
    """(a_x, a_y) (W, H, 2) over steps x0 (W, 6) → X (W, H, 6) by forward differences."""
    seq = torch.cat((x0[:, None], X), dim=1)
    v = seq[..., _VEL]
    dv = (v[:, 1:, :2] - v[:, :-1, :2]) / dt
    vx, vy, r = v[:, :-1, 0], v[:, :-1, 1], v[:, :-1, 2]
    return torch.stack((dv[..., 0] - vy * r, dv[..., 1] + vx * r), dim=-1)
