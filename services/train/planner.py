"""``limitrace train planner``: the multimodal delta planner φ (S5.2) by best-of-K supervision
(S7.5, eq. supp_planner_update), written to ``models/planner/``.

1. **Data** (S7.5's pairs (w_{t−h:t}, τ_t^gt)): seeded scenarios (seeds ``--seed-base`` + i,
   apart from the benchmark's 0–999 and the policy's) with the world-model planner in the
   loop on the geometric manifold, deciding by the rule state machine with held exploration
   of scale σ ∈ ``--sigmas`` (racing.planning.learned.ExploringPolicy), so the executed
   paths vary. Every planning cycle keeps φ's tokens of w_{t−h:t}, the path's reach and τ_ref's
   lateral offset at the knots, and the geometric modes' offsets there. Episodes are cached
   in ``--data`` (one ``.npz`` per seed), so an interrupted run resumes.
2. **Targets**: τ_t^gt is the path the car then drove: its lateral offset l at s_t + u_m ·
   reach, minus τ_ref's, at each knot u_m the rest of the episode reaches (a mask marks the
   others).
3. **φ**: :func:`racing.planning.delta_net.train_delta_net` on the training episodes; held out
   are every ``--holdout``-th seed's. The metadata gives the held-out best-of-K error of φ's
   modes, of the geometric manifold's nine lateral modes and of τ_ref alone (the hold mode).

D_wm (world-model rollouts) is not used for φ yet: the imagined episodes hold no planner
tokens. Seeded; torch on one thread is deterministic.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import progress_bar
from services.runtime.settings import add_settings_args, settings_from_args
from services.train.policy import (
    changed_options,
    check_recorded_training,
    files_hash,
    record_missing,
)

__all__ = [
    "TrainPlannerSettings",
    "add_arguments",
    "episode_samples",
    "main",
    "record_planner_episode",
    "train",
]

#: the token arrays of a sample (racing.planning.delta_net.stack_tokens's keys)
TOKEN_KEYS = ("ego", "opp", "opp_mask", "track")


@dataclass(frozen=True)
class TrainPlannerSettings:
    """``limitrace train planner``: data, φ's training and where the weights go."""

    episodes: int = 160  # recorded 20 s scenarios
    seed_base: int = 20_000  # first scenario seed
    sigmas: tuple[float, ...] = (0.0, 0.15, 0.3, 0.5)  # exploration scales, cycled
    holdout: int = 8  # every this-many-th episode is held out (0: none)
    data: str = "data/planner/real"  # episode cache
    out: str = "models/planner"  # delta.npz and metadata.json
    steps: int = 4000  # gradient steps
    seed: int = 0  # initialisation and batches
    workers: int = 2  # episodes recorded in parallel
    threads: int = 1  # torch threads (1: bitwise reproducible)
    plots: str = ""  # folder for the figure of held-out modes (e.g. docs/img; "": none)

    def __post_init__(self) -> None:
        check_recorded_training(self)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, TrainPlannerSettings)


# --------------------------------------------------------------------------- recording
class _RecordingDelta:
    """Wraps the planner's delta planner: keeps φ's inputs and the geometric modes per cycle."""

    def __init__(self, inner: Any) -> None:
        from racing.planning.delta_net import DeltaHistory

        self.inner = inner
        self.history = DeltaHistory()
        self.rows: list[dict[str, Any]] = []

    def reset(self) -> None:
        self.inner.reset()
        self.history.reset()

    def modes(self, ref: Any, s_nodes: Any, track: Any, w: Any = None) -> Any:
        from racing.planning.delta_net import knots

        m = self.inner.modes(ref, s_nodes, track, w)
        tok = self.history.step(w, ref, s_nodes, track)
        reach = float(s_nodes[-1] - s_nodes[0])
        s_k = float(s_nodes[0]) + knots(self.history.settings.M) * reach
        lateral = np.nonzero(m.speed_factor == m.speed_factor[m.hold_index])[0]
        geo = np.stack([np.interp(s_k, s_nodes, m.dl[i]) for i in lateral])
        self.rows.append(
            {
                "ego": tok.ego,
                "opp": tok.opp,
                "opp_mask": tok.opp_mask,
                "track": tok.track,
                "s": float(w.ego_frenet[0]),
                "l": float(w.ego_frenet[1]),
                "reach": reach,
                "l_ref": ref.l_at(s_k),
                "geometric": geo,
            }
        )
        return m


def record_planner_episode(seed: int, sigma: float) -> dict[str, Any]:
    """One episode's per-cycle arrays (module docstring, item 1) and the trial's row."""
    import logging

    from racing.planning.learned import ExploringPolicy
    from services.harness.trial import TrialSettings, run_trial

    logging.disable(logging.WARNING)  # the per-cycle warnings of a busy machine
    box: dict[str, Any] = {}

    def on_planner(planner: Any) -> None:
        planner.policy = ExploringPolicy(
            planner.policy, planner.track, planner.reference, sigma=sigma, seed=seed
        )
        box["rec"] = planner.delta = _RecordingDelta(planner.delta)

    row = run_trial(seed, TrialSettings(planner="world_model_rule"), on_planner=on_planner)
    rows = box["rec"].rows
    out = {k: np.asarray([r[k] for r in rows]) for k in rows[0]} if rows else {}
    return {**out, "row": row}


def _record_job(args: tuple[int, float, str]) -> tuple[int, str]:
    seed, sigma, folder = args
    ep = record_planner_episode(seed, sigma)
    row = ep.pop("row")
    np.savez_compressed(
        Path(folder) / f"episode_{seed:06d}.npz", **ep, row=json.dumps(row), sigma=sigma
    )
    return seed, str(row["status"])


# --------------------------------------------------------------------------- samples
def episode_samples(z: Any, track_length: float) -> dict[str, np.ndarray]:
    """One episode's samples: the tokens, the realised offsets ``target`` (n, M) [m] at the
    knots relative to τ_ref, their ``mask`` (n, M), and the geometric modes (n, 9, M) and
    τ_ref (zeros) on the same knots. Cycles whose future covers no knot are dropped."""
    from racing.geometry import wrap_progress
    from racing.planning.delta_net import knots

    if "s" not in z or len(z["s"]) < 2:
        return {}
    s = np.asarray(z["s"], dtype=np.float64)
    ahead = np.concatenate(([0.0], np.cumsum(wrap_progress(np.diff(s), track_length))))
    ahead = np.maximum.accumulate(ahead)  # the path in space: a car that stops holds its s
    l = np.asarray(z["l"], dtype=np.float64)  # noqa: E741
    M = z["l_ref"].shape[1]
    u = knots(M)
    target = np.zeros((s.size, M))
    mask = np.zeros((s.size, M))
    for i in range(s.size - 1):
        d = ahead[i + 1 :] - ahead[i]
        want = u * float(z["reach"][i])
        ok = want <= d[-1]
        if ok.any():
            # from the car's position now (Δs = 0, l_i) along the frames that followed
            ds = np.concatenate(([0.0], d))
            ls = np.concatenate(([l[i]], l[i + 1 :]))
            target[i, ok] = np.interp(want[ok], ds, ls) - z["l_ref"][i, ok]
            mask[i, ok] = 1.0
    keep = mask.sum(1) > 0
    return {
        "ego": z["ego"][keep],
        "opp": z["opp"][keep],
        "opp_mask": z["opp_mask"][keep].astype(bool),
        "track": z["track"][keep],
        "target": target[keep],
        "mask": mask[keep],
        "geometric": z["geometric"][keep],
    }


def load_samples(paths: list[Path], track_length: float) -> dict[str, np.ndarray]:
    """The samples of episode files, joined."""
    parts = []
    for p in paths:
        with np.load(p) as z:
            part = episode_samples({k: z[k] for k in z.files}, track_length)
        if part:
            parts.append(part)
    if not parts:
        raise ValueError("no planner samples in the recorded episodes")
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _errors(net: Any, d: dict[str, np.ndarray]) -> dict[str, float]:
    """Held-out best-of-K RMSE [m] over the covered knots: φ's modes, the deployed set (φ's
    with the hold mode and the fixed anchors), the geometric manifold, τ_ref alone."""
    from racing.planning.candidates import CandidateSettings
    from racing.planning.delta_net import best_of_k_error

    cs = CandidateSettings()
    anchors = [0]  # hold, then ±a in the geometric rows' order (hold, L a1, R a1, …)
    for a in cs.anchors_m:
        i = cs.amplitudes_m.index(a)
        anchors += [1 + 2 * i, 2 + 2 * i]
    batch = {k: d[k] for k in TOKEN_KEYS}
    pred = np.concatenate([net({k: v[i : i + 512] for k, v in batch.items()}) for i in
                           range(0, d["target"].shape[0], 512)])  # fmt: skip
    deployed = np.concatenate((d["geometric"][:, anchors], pred), axis=1)
    zero = np.zeros_like(d["target"])[:, None, :]

    def rmse(modes: np.ndarray) -> float:
        return float(np.sqrt(best_of_k_error(modes, d["target"], d["mask"]).mean()))

    return {
        "samples": float(d["target"].shape[0]),
        "phi_rmse_m": rmse(pred),
        "deployed_rmse_m": rmse(deployed),
        "geometric_rmse_m": rmse(d["geometric"]),
        "hold_rmse_m": rmse(zero),
    }


def train(st: TrainPlannerSettings, argv: list[str] | None = None) -> dict[str, Any]:
    """Record, train φ, write ``models/planner/``; returns the metadata written."""
    import torch

    from racing.planning.delta_net import DeltaNetSettings, save_delta_net, train_delta_net
    from racing.track import DEFAULT_TRACK, load_track

    torch.set_num_threads(st.threads)
    paths = record_missing(st, _record_job, "planner data")
    L = float(load_track(DEFAULT_TRACK).L)
    held_paths = [p for i, p in enumerate(paths) if st.holdout and i % st.holdout == 0]
    train_paths = [p for p in paths if p not in held_paths]
    data = load_samples(train_paths, L)
    held = load_samples(held_paths, L) if held_paths else None
    print(f"planner data: {data['target'].shape[0]} samples from {len(train_paths)} episodes")
    ns = DeltaNetSettings(steps=st.steps, seed=st.seed)
    t0 = time.perf_counter()

    def progress(i: int, total: int) -> None:
        if i % 20 == 0 or i == total:
            progress_bar(i, total, f"φ: step {i}/{total} ({time.perf_counter() - t0:.0f} s)")

    batch = {k: data[k] for k in TOKEN_KEYS}
    net, curve = train_delta_net(batch, data["target"], data["mask"], ns, progress=progress)
    print()
    secs = time.perf_counter() - t0
    meta = {
        "command": "limitrace train planner " + " ".join(argv or []),
        "data": st.data,
        "data_sha256": files_hash(paths),
        "episodes": len(train_paths),
        "held_out_episodes": len(held_paths),
        "samples": int(data["target"].shape[0]),
        "seeds": [st.seed_base, st.seed_base + st.episodes - 1],
        "sigmas": list(st.sigmas),
        "train": _errors(net, data),
        "held_out": _errors(net, held) if held is not None else {},
        "curve": curve,
        "train_s": round(secs, 1),
        "trained": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    path = save_delta_net(Path(st.out), net, meta)
    print(f"φ: {path}  held out {meta['held_out']}")
    if st.plots and held is not None:
        fig_path = Path(st.plots) / "delta_modes.png"
        plot_modes(fig_path, net, held)
        print(f"figure: {fig_path}")
    return meta


def plot_modes(path: Path, net: Any, d: dict[str, np.ndarray], n: int = 6) -> None:
    """Six held-out cycles (the ones whose driven path strays furthest from τ_ref): φ's modes,
    the geometric manifold's and the path the car drove, as Δl from τ_ref along the reach."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from benchmarks.report import save_figure
    from racing.planning.delta_net import knots

    covered = d["mask"].all(1)
    spread = np.where(covered, np.abs(d["target"]).max(1), -1.0)
    picks = np.argsort(spread)[::-1][: n * 20 : 20]  # varied, among the ones that stray
    u = np.concatenate(([0.0], knots(d["target"].shape[1])))
    fig, axes = plt.subplots(1, len(picks), figsize=(3.0 * len(picks), 3.2), sharey=True)
    for ax, i in zip(np.atleast_1d(axes), picks, strict=True):
        one = {k: d[k][i : i + 1] for k in TOKEN_KEYS}
        pred = net(one)[0]
        for j, g in enumerate(d["geometric"][i]):
            ax.plot(u, np.r_[0.0, g], color="0.7", lw=1, label="geometric" if j == 0 else None)
        for j, p in enumerate(pred):
            ax.plot(u, np.r_[0.0, p], color="C0", lw=1.2, label="φ" if j == 0 else None)
        ax.plot(u, np.r_[0.0, d["target"][i]], "k--", lw=2, label="driven")
        ax.set_xlabel("fraction of the reach")
    np.atleast_1d(axes)[0].set_ylabel("Δl from τ_ref [m]")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.suptitle("held-out planning cycles: φ's modes, the geometric manifold, the driven path")
    save_figure(fig, path)


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(TrainPlannerSettings, args)
    try:
        train(st, changed_options(st))
    except (FileNotFoundError, ValueError) as exc:
        print(f"train planner: {exc}", file=sys.stderr)
        return 2
    return 0
