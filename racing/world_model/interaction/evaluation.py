"""ADE / FDE of the interaction model against the constant-velocity baseline (S3.1,
eq. supp_ade, supp_fde)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from racing.world_model.dataset import RecordedEpisode
from racing.world_model.interaction.data import windows
from racing.world_model.interaction.model import (
    InteractionKernel,
    InteractionModel,
    constant_velocity,
    track_context,
)

__all__ = ["DisplacementErrors", "InteractionMetrics", "displacement_errors", "evaluate"]

FloatArray = npt.NDArray[np.float64]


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


def _displacements(pred: FloatArray, target: FloatArray, length: float) -> FloatArray:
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
    ``episodes`` (see :func:`windows`), for the model (its float64 kernel, on each
    episode's circuit) and the CV baseline. Raises ValueError if no window has a relevant
    opponent."""
    from racing.track import load_track

    source, settings = model_or_kernel, model_or_kernel.settings
    wins = windows(episodes, H, relevance_m=relevance_m)
    ade, fde, ade_cv, fde_cv = [], [], [], []
    for name in np.unique(wins.track):
        context = track_context(load_track(str(name)), settings)
        kernel = (
            source.kernel(context) if isinstance(source, InteractionModel) else source.on(context)
        )
        L = context.length
        idx = np.flatnonzero((wins.track == name) & wins.relevant.any(-1))
        for i in range(0, idx.size, batch):
            b = idx[i : i + batch]
            pred = kernel.rollout(
                wins.ego_future[b], wins.opponents[b], wins.present[b], float(L), wins.accel[b]
            )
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
    return DisplacementErrors(a, f, ac, fc, H * settings.dt)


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
