"""``limitrace train policy``: the learned decision layer (S5.1, S7.4) and the BC and SAC
baselines (S8.4), written to ``models/policy/``.

1. **D_real** (S7.1): seeded scenarios (seeds ``--seed-base`` + i, apart from the 0–999 that
   ``bench scenarios`` measures on) with the world-model planner in the loop, deciding with
   the rule state machine plus held Gaussian exploration of scale σ ∈ ``--sigmas`` (cycled
   over the episodes; racing.planning.learned.ExploringPolicy). Every cycle's s_t, the action
   a_t that went into f_tran, the rule's own a^e and τ*'s predicted η_lim are kept; each
   episode becomes 1-s transitions with the documented reward
   (racing.planning.learned.episode_transitions). Episodes are cached in ``--data`` (one
   ``.npz`` per seed), so an interrupted run resumes.
2. **D_wm** (S7.3): ``--wm-episodes`` imagined 20-s episodes inside the shipped world model
   (racing.planning.imagination: wider gaps and opponent speeds, μ, tire temperatures and
   near-limit entries than the benchmark's scenarios), cached in ``--data``'s parent as
   ``wm.npz`` for the same settings and bundle;
3. **world_model** (ours): offline SAC with the CQL regulariser and the BC term toward a^e
   (eqs. supp_cql_loss, supp_policy_loss) on D = D_real ∪ D_wm.
4. **bc**: the actor fitted to a^e alone (behaviour cloning of the best driver in the data,
   the rule state machine), the same state, action and update budget;
5. **sac**: model-free SAC trained online in the simulator (S8.4): ``--sac-rounds`` rounds,
   each recording ``episodes / rounds`` scenarios with the current actor (a ~ π(·|s_t), held
   1 s) deciding for the rule planner's own trajectory (no world-model scoring), then
   ``steps / rounds`` updates on everything recorded so far; the same episode and update
   budget as ours.

Held out: the episodes of every ``--holdout``-th seed; their TD error, BC error and the
critic's value of the policy against the data's return are in the metadata. Seeded; torch on
one thread is deterministic.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import progress_bar
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = [
    "TrainPolicySettings",
    "add_arguments",
    "changed_options",
    "check_recorded_training",
    "files_hash",
    "main",
    "record_episode",
    "record_missing",
    "train",
]

INCIDENTS = ("collision", "boundary", "instability")


@dataclass(frozen=True)
class TrainPolicySettings:
    """``limitrace train policy``: data, learners and where the weights go."""

    episodes: int = 200  # D_real episodes (20 s scenarios)
    wm_episodes: int = 600  # D_wm imagined episodes (0: none)
    seed_base: int = 10_000  # first scenario seed of D_real
    sigmas: tuple[float, ...] = (0.0, 0.15, 0.3, 0.5)  # exploration scales, cycled
    holdout: int = 8  # every this-many-th episode is held out (0: none)
    data: str = "data/policy/real"  # episode cache
    out: str = "models/policy"  # weights and metadata.json
    steps: int = 10_000  # gradient steps per learner
    learners: tuple[str, ...] = ("world_model", "bc", "sac")  # which to train
    sac_rounds: int = 20  # online SAC: collect-then-update rounds
    seed: int = 0  # initialisation and batches
    workers: int = 2  # episodes recorded in parallel
    threads: int = 1  # torch threads (1: bitwise reproducible)

    def __post_init__(self) -> None:
        check_recorded_training(self)
        unknown = set(self.learners) - {"world_model", "bc", "sac"}
        if unknown or not self.learners:
            raise ValueError(f"--learners: choose from world_model, bc, sac (got {unknown})")
        if not 1 <= self.sac_rounds <= self.episodes:
            raise ValueError("--sac-rounds must be in [1, episodes]")


def check_recorded_training(st: Any) -> None:
    """The checks every recorded-then-trained settings class shares: ``episodes``,
    ``sigmas``, ``steps`` and ``holdout``."""
    if st.episodes < 2:
        raise ValueError(f"--episodes must be >= 2, not {st.episodes}")
    if not st.sigmas or any(s < 0 for s in st.sigmas):
        raise ValueError("--sigmas must be non-negative scales")
    if st.steps < 1 or st.holdout < 0:
        raise ValueError("--steps must be >= 1 and --holdout >= 0")
    if st.holdout == 1:
        raise ValueError("--holdout 1 would hold out every episode")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, TrainPolicySettings)


# --------------------------------------------------------------------------- D_real
def record_episode(
    seed: int,
    sigma: float,
    *,
    planner: str = "world_model_rule",
    actor: Any = None,
    models: str = "",
    explore: bool = True,
    extra: Sequence[Any] = (),
) -> dict[str, Any]:
    """One episode: the cycles' arrays and the trial's row. The ``planner`` variant decides by
    its rule policy with exploration ``sigma``, or, given an ``actor``, by π (sampled, or its
    mean without ``explore``: the deployed agent); ``models`` is the world-model bundle."""
    import logging

    from racing.planning.learned import Cycle, ExploringPolicy, LearnedDecisionPolicy, cycle_of
    from services.harness.trial import TrialSettings, run_trial

    logging.disable(logging.WARNING)  # the per-cycle warnings of a busy machine
    cycles: list[Cycle] = []
    box: dict[str, Any] = {}

    def on_planner(planner: Any) -> None:
        track, ref = planner.track, planner.reference
        pol: Any = (
            ExploringPolicy(planner.policy, track, ref, sigma=sigma, seed=seed)
            if actor is None
            else LearnedDecisionPolicy(track, ref, actor, explore=explore, seed=seed)
        )
        planner.policy = pol
        box["planner"], box["policy"] = planner, pol

    def on_cycle(w: Any, envelope: Any, result: Any) -> None:
        if result.mode.name != "normal":
            return  # a braking cycle (emergency stop, a late futures reply) decided nothing
        p = box["planner"]
        a_e, a = box["policy"].last
        ctx = result.context
        eta = float(result.scores.eta_lim_max[result.selected])
        cycles.append(cycle_of(w, p.track, p.reference, ctx.envelope, ctx.intention, a, a_e, eta))

    row = run_trial(
        seed,
        TrialSettings(planner=planner, models=models),
        on_planner=on_planner,
        on_cycle=on_cycle,
        extra=extra,
    )
    J = max((c.opponent_ids.size for c in cycles), default=0)
    ids = np.full((len(cycles), J), -1, dtype=np.int64)
    opp_s = np.zeros((len(cycles), J))
    for i, c in enumerate(cycles):
        ids[i, : c.opponent_ids.size] = c.opponent_ids
        opp_s[i, : c.opponent_s.size] = c.opponent_s
    return {
        "state": np.asarray([c.state for c in cycles]),
        "action": np.asarray([c.action for c in cycles]),
        "expert": np.asarray([c.expert for c in cycles]),
        "s": np.asarray([c.s for c in cycles]),
        "opponent_ids": ids,
        "opponent_s": opp_s,
        "eta_max": np.asarray([c.eta_max for c in cycles]),
        "row": row,
    }


def _cycles(z: Any) -> list[Any]:
    from racing.planning.learned import Cycle

    out = []
    for i in range(z["state"].shape[0]):
        keep = z["opponent_ids"][i] >= 0
        out.append(
            Cycle(
                state=z["state"][i],
                action=z["action"][i],
                expert=z["expert"][i],
                s=float(z["s"][i]),
                opponent_ids=z["opponent_ids"][i][keep],
                opponent_s=z["opponent_s"][i][keep],
                eta_max=float(z["eta_max"][i]),
            )
        )
    return out


def _record_job(args: tuple[int, float, str]) -> tuple[int, str]:
    seed, sigma, folder = args
    ep = record_episode(seed, sigma)
    row = ep.pop("row")
    path = Path(folder) / f"episode_{seed:06d}.npz"
    np.savez_compressed(path, **ep, row=json.dumps(row), sigma=sigma)
    return seed, str(row["status"])


def ensure_episodes(st: TrainPolicySettings) -> list[Path]:
    """Record the D_real episodes the cache lacks; the episode files, in seed order."""
    return record_missing(st, _record_job, "D_real")


def record_missing(st: Any, job: Any, label: str) -> list[Path]:
    """Run ``job((seed, sigma, folder))`` in a process pool for every seed (``st.seed_base`` +
    i, i < ``st.episodes``, σ cycling over ``st.sigmas``) whose ``st.data``/
    ``episode_{seed:06d}.npz`` is missing (an interrupted run resumes), on ``st.workers``
    processes with a progress bar; the episode files, in seed order. ``job`` returns
    (seed, outcome)."""
    folder = Path(st.data)
    seeds = [st.seed_base + i for i in range(st.episodes)]
    sigmas = [st.sigmas[i % len(st.sigmas)] for i in range(st.episodes)]
    folder.mkdir(parents=True, exist_ok=True)
    path = {s: folder / f"episode_{s:06d}.npz" for s in seeds}
    todo = [(s, sg) for s, sg in zip(seeds, sigmas, strict=True) if not path[s].exists()]
    print(f"{label}: {len(seeds) - len(todo)} episodes on record in {folder}, {len(todo)} to run")
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, st.workers)) as pool:
        jobs = [(s, sg, str(folder)) for s, sg in todo]
        for i, (_, status) in enumerate(pool.map(job, jobs), start=1):
            progress_bar(
                i,
                len(todo),
                f"{label}: {i}/{len(todo)} episodes, last {status} "
                f"({time.perf_counter() - t0:.0f} s)",
            )
    if todo:
        print()
    return [path[s] for s in seeds]


def load_transitions(paths: list[Path], track_length: float) -> tuple[Any, list[dict[str, Any]]]:
    """D from episode files: the joined transitions and each episode's row."""
    from racing.planning.learned import episode_transitions
    from racing.planning.policy import Transitions

    parts, rows = [], []
    for p in paths:
        with np.load(p) as z:
            row = json.loads(str(z["row"]))
            cycles = _cycles(z)
        rows.append(row)
        if len(cycles) >= 2:
            parts.append(episode_transitions(cycles, row["status"] in INCIDENTS, track_length))
    return Transitions.concat(parts), rows


# --------------------------------------------------------------------------- D_wm
_WM: dict[str, Any] = {}


def _wm_init() -> None:
    """Per worker: the shipped world model on Yas North."""
    import logging

    from racing.planning import ReferenceLine, racing_line
    from racing.track import DEFAULT_TRACK, load_track
    from racing.vehicle import Envelope, car_envelope
    from racing.world_model.bundle import load_bundle

    logging.disable(logging.WARNING)
    track = load_track(DEFAULT_TRACK)
    b = load_bundle()
    _WM.update(
        track=track,
        ref=ReferenceLine(racing_line(track, car_envelope()), track),
        model=b.world_model(track),
        E0=Envelope(b.E0),
        version=b.version,
    )


def _wm_job(args: tuple[int, float]) -> tuple[Any, str]:
    from racing.planning.imagination import imagine_episode
    from racing.planning.learned import RewardSettings, episode_transitions

    if not _WM:
        _wm_init()
    seed, sigma = args
    ep = imagine_episode(seed, _WM["track"], _WM["ref"], _WM["model"], _WM["E0"], sigma=sigma)
    if len(ep.cycles) < 2:
        return None, ep.outcome
    tr = episode_transitions(
        ep.cycles, ep.outcome in INCIDENTS, _WM["track"].L, RewardSettings(macro_cycles=1)
    )
    return tr, ep.outcome


def ensure_imagined(st: TrainPolicySettings) -> tuple[Any, dict[str, int]]:
    """D_wm (module docstring, item 2): the transitions (source 1) and the outcomes."""
    from racing.planning.policy import Transitions
    from racing.world_model.bundle import load_bundle

    if st.wm_episodes == 0:
        return None, {}
    key = f"{st.wm_episodes}:{st.seed_base}:{st.sigmas}:{load_bundle().version}"
    cache = Path(st.data).parent / "wm.npz"
    if cache.exists():
        with np.load(cache, allow_pickle=False) as z:
            if str(z["key"]) == key:
                print(f"D_wm: {int(z['s'].shape[0])} transitions on record in {cache}")
                fields = ("s", "a", "r", "s_next", "done", "source", "a_expert")
                tr = Transitions(**{k: z[k] for k in fields})
                return tr, json.loads(str(z["outcomes"]))
    seeds = [st.seed_base + 200_000 + i for i in range(st.wm_episodes)]
    jobs = [(s, st.sigmas[i % len(st.sigmas)]) for i, s in enumerate(seeds)]
    parts, outcomes = [], {o: 0 for o in ("success", *INCIDENTS)}
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, st.workers), initializer=_wm_init) as pool:
        for i, (tr, outcome) in enumerate(pool.map(_wm_job, jobs, chunksize=4), start=1):
            outcomes[outcome] += 1
            if tr is not None:
                parts.append(tr)
            progress_bar(
                i,
                len(jobs),
                f"D_wm: {i}/{len(jobs)} imagined episodes ({time.perf_counter() - t0:.0f} s)",
            )
    print()
    d = Transitions.concat(parts)
    d = replace(d, source=np.ones(d.N, dtype=np.int8))
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        cache, key=key, outcomes=json.dumps(outcomes), s=d.s, a=d.a, r=d.r, s_next=d.s_next,
        done=d.done, source=d.source, a_expert=d.expert,
    )  # fmt: skip
    return d, outcomes


def files_hash(paths: list[Path]) -> str:
    """A 16-hex sha256 over the files' bytes, in order (the data hash a model cites)."""
    h = hashlib.sha256()
    for p in paths:
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


# --------------------------------------------------------------------------- learners
def _evaluate(learner: Any, data: Any) -> dict[str, float]:
    """Held-out TD error of the critics, BC error of the mean, Q(s, π) against Q(s, a)."""
    import torch

    n, st = learner.nets, learner.settings
    s = torch.as_tensor(data.s, dtype=torch.float32)
    a = torch.as_tensor(data.a, dtype=torch.float32)
    with torch.no_grad():
        _, _, mean = n.sample(s)
        out = {"bc_error": float(((mean - torch.as_tensor(data.expert)) ** 2).sum(1).mean())}
        if not st.bc_only:
            s2 = torch.as_tensor(data.s_next, dtype=torch.float32)
            _, _, m2 = n.sample(s2)
            t1, t2 = n.q(s2, m2, target=True)
            r = torch.as_tensor(data.r, dtype=torch.float32)
            d = torch.as_tensor(data.done, dtype=torch.float32)
            y = r + st.gamma * (1 - d) * torch.min(t1, t2)
            q1, q2 = n.q(s, a)
            qp1, qp2 = n.q(s, mean)
            out.update(
                td_error=float(((q1 - y) ** 2).mean()),
                q_data=float(torch.min(q1, q2).mean()),
                q_policy=float(torch.min(qp1, qp2).mean()),
            )
    return out


def _fit(name: str, data: Any, held: Any | None, sac: Any, st: TrainPolicySettings) -> Any:
    from racing.planning.policy import OfflineSAC

    learner = OfflineSAC(data, sac, seed=st.seed)
    t0 = time.perf_counter()

    def progress(i: int, total: int) -> None:
        progress_bar(i, total, f"{name}: step {i}/{total} ({time.perf_counter() - t0:.0f} s)")

    curves = learner.train(st.steps, every=max(1, st.steps // 50), progress=progress)
    print()
    metrics = _evaluate(learner, held) if held is not None else {}
    return learner, curves, metrics, time.perf_counter() - t0


def train(st: TrainPolicySettings, argv: list[str] | None = None) -> dict[str, Any]:
    """Record, train ours and bc, write the weights; returns the metadata written."""
    import torch

    from racing.planning.learned import RewardSettings, save_actor
    from racing.planning.policy import SACSettings, Transitions
    from racing.track import DEFAULT_TRACK, load_track

    torch.set_num_threads(st.threads)
    paths = ensure_episodes(st)
    L = float(load_track(DEFAULT_TRACK).L)
    held_paths = [p for i, p in enumerate(paths) if st.holdout and i % st.holdout == 0]
    train_paths = [p for p in paths if p not in held_paths]
    real, rows = load_transitions(train_paths, L)
    held = load_transitions(held_paths, L)[0] if held_paths else None
    outcomes = {o: sum(r["status"] == o for r in rows) for o in ("success", *INCIDENTS)}
    print(f"D_real: {real.N} transitions from {len(train_paths)} episodes {outcomes}")
    imagined, wm_outcomes = ensure_imagined(st)
    data = Transitions.concat([real, imagined]) if imagined is not None else real
    common = {
        "command": "limitrace train policy " + " ".join(argv or []),
        "data": st.data,
        "data_sha256": files_hash(paths),
        "episodes": len(train_paths),
        "held_out_episodes": len(held_paths),
        "transitions": data.N,
        "transitions_real": real.N,
        "transitions_wm": data.N - real.N,
        "wm_episodes": st.wm_episodes,
        "wm_outcomes": wm_outcomes,
        "seeds": [st.seed_base, st.seed_base + st.episodes - 1],
        "sigmas": list(st.sigmas),
        "outcomes": outcomes,
        "reward": asdict(RewardSettings()),
        "seed": st.seed,
        "steps": st.steps,
        "trained": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    offline = {
        "world_model": SACSettings(),  # SAC + CQL + BC (S7.4)
        "bc": SACSettings(bc_only=True),
    }
    out = Path(st.out)
    meta: dict[str, Any] = {}
    for name in st.learners:
        if name == "sac":
            sac = SACSettings(cql_alpha=0.0, bc_weight=0.0)
            learner, curves, secs, online = train_sac_online(st, sac, L)
            metrics = _evaluate(learner, held) if held is not None else {}
            extra: dict[str, Any] = {"online": online}
        else:
            sac = offline[name]
            learner, curves, metrics, secs = _fit(name, data, held, sac, st)
            extra = {}
        meta[name] = {
            **common,
            **extra,
            "learner": asdict(sac),
            "held_out": metrics,
            "curves": curves,
            "train_s": round(secs, 1),
        }
        save_actor(out, name, learner.nets.mean_actor(), meta[name])
        print(f"{name}: {out / (name + '.npz')}  held out {metrics}")
    return meta


def _online_job(args: tuple[int, Any]) -> dict[str, Any]:
    seed, actor = args
    return record_episode(seed, 0.0, planner="rule", actor=actor)


def train_sac_online(st: TrainPolicySettings, sac: Any, L: float) -> tuple[Any, Any, float, Any]:
    """Model-free SAC in the simulator (module docstring, item 4): the learner, its update
    curves, the seconds and per round the episodes' mean return and outcomes."""
    from racing.planning.learned import RewardSettings, episode_transitions
    from racing.planning.policy import OfflineSAC, PolicyNetworks, Transitions
    from racing.planning.policy_state import STATE_DIM

    per_round = max(1, st.episodes // st.sac_rounds)
    steps = max(1, st.steps // st.sac_rounds)
    actor = PolicyNetworks(STATE_DIM, sac, st.seed).mean_actor()  # the learner's own init
    parts: list[Any] = []
    learner: Any = None
    curves: list[dict[str, float]] = []
    online: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    seed0 = st.seed_base + 500_000  # apart from D_real's seeds
    with ProcessPoolExecutor(max_workers=max(1, st.workers)) as pool:
        for r in range(st.sac_rounds):
            seeds = [seed0 + r * per_round + i for i in range(per_round)]
            eps = list(pool.map(_online_job, [(s, actor) for s in seeds]))
            returns, status = [], []
            for ep in eps:
                row = ep.pop("row")
                status.append(row["status"])
                cyc = _cycles(ep)
                if len(cyc) >= 2:
                    tr = episode_transitions(cyc, row["status"] in INCIDENTS, L)
                    parts.append(tr)
                    # the episode's return: one transition per n cycles, end to end
                    returns.append(float(tr.r[:: RewardSettings().macro_cycles].sum()))
            data = Transitions.concat(parts)
            if learner is None:
                learner = OfflineSAC(data, sac, seed=st.seed)
            else:
                learner.use(data)
            for c in learner.train(steps, every=steps):
                curves.append({**c, "step": float(r * steps + c["step"])})
            actor = learner.nets.mean_actor()
            online.append(
                {
                    "round": r,
                    "return_mean": float(np.mean(returns)) if returns else float("nan"),
                    "success": sum(s == "success" for s in status),
                    "episodes": len(status),
                }
            )
            progress_bar(
                r + 1,
                st.sac_rounds,
                f"sac online: round {r + 1}/{st.sac_rounds}, return "
                f"{online[-1]['return_mean']:.1f}, {online[-1]['success']}/{len(status)} "
                f"success ({time.perf_counter() - t0:.0f} s)",
            )
    print()
    return learner, curves, time.perf_counter() - t0, online


def changed_options(st: Any) -> list[str]:
    """The options of a settings dataclass that differ from its defaults, as they are
    spelled on the command line (the command a model's metadata cites)."""
    base, out = type(st)(), []
    for k, v in asdict(st).items():
        if v != getattr(base, k):
            vals = v if isinstance(v, tuple | list) else (v,)
            out += [f"--{k.replace('_', '-')}", *(str(x) for x in vals)]
    return out


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(TrainPolicySettings, args)
    try:
        train(st, changed_options(st))
    except (FileNotFoundError, ValueError) as exc:
        print(f"train policy: {exc}", file=sys.stderr)
        return 2
    return 0
