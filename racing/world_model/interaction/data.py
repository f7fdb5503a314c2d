"""Training and evaluation windows of the interaction model from recorded episodes
(D_real, S7.1)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from racing.world_model.dataset import RecordedEpisode, world_accelerations

__all__ = ["InteractionWindows", "windows"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class InteractionWindows:
    """Samples ``(w_t, ego_{t:t+H}, o_{t:t+H})`` of recorded episodes (D_real, S7.1).

    N windows, each an episode row t with H future rows inside the same episode.
    """

    ego_future: FloatArray  # (N, H+1, 4) ego [s, l, v_s, v_l] at t … t+H
    opponents: FloatArray  # (N, 4, 4) opponent states at t
    present: BoolArray  # (N, 4) present at t (the model's input mask)
    accel: FloatArray  # (N, 4) observed along-track accelerations a_obs at t [m/s²]
    target: FloatArray  # (N, 4, H+1, 4) recorded opponent states at t … t+H
    relevant: BoolArray  # (N, 4) present over the whole window and |Δs| ≤ relevance_m at t
    track_length: FloatArray  # (N,) L [m]
    track: npt.NDArray[np.str_]  # (N,) the episode's circuit (a name load_track reads)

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

    parts: dict[str, list[Any]] = {k: [] for k in ("e", "o", "p", "a", "y", "r", "L", "n")}
    for ep in episodes:
        world = ep.world
        t_n = world.shape[0]
        if t_n < H + 1:
            continue
        name = ep.meta["track"]
        length = float(load_track(name).L)
        idx = np.arange(t_n - H)[:, None] + np.arange(H + 1)[None, :]  # (n, H+1)
        win = world[idx]  # (n, H+1, 5, 5)
        accel = world_accelerations(world)[: t_n - H, 1:]  # (n, 4) at each window's t
        ego = win[:, :, 0, :4]
        opp = win[:, :, 1:, :].transpose(0, 2, 1, 3)  # (n, 4, H+1, 5)
        pres = opp[..., 4] > 0.5
        ds0 = np.mod(opp[:, :, 0, 0] - ego[:, None, 0, 0], length)
        ds0 = np.where(ds0 > 0.5 * length, ds0 - length, ds0)
        parts["e"].append(ego)
        parts["o"].append(opp[:, :, 0, :4])
        parts["p"].append(pres[:, :, 0])
        parts["a"].append(accel)
        parts["y"].append(opp[..., :4])
        parts["r"].append(pres.all(-1) & (np.abs(ds0) <= relevance_m))
        parts["L"].append(np.full(len(idx), length))
        parts["n"].append(np.full(len(idx), name))
    if not parts["e"]:
        raise ValueError(f"no episode has the {H + 1} rows a {H}-step window needs")
    return InteractionWindows(
        ego_future=np.concatenate(parts["e"]),
        opponents=np.concatenate(parts["o"]),
        present=np.concatenate(parts["p"]),
        accel=np.concatenate(parts["a"]),
        target=np.concatenate(parts["y"]),
        relevant=np.concatenate(parts["r"]),
        track_length=np.concatenate(parts["L"]),
        track=np.concatenate(parts["n"]),
    )
