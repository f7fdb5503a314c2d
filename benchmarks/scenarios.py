"""``limitrace bench scenarios``: the interaction benchmark of S8.3 on LocalBus.

Each trial is one seeded 20 s scenario of the simulator (2–4 opponents of every behaviour,
varied μ and tire temperature) with the whole decision stack in the loop: the planner
variant under test, the world model (E_t for everyone, futures for the ``world_model``
planner) and the controller tracking the planner's trajectory. ``--perception
ground_truth`` gives the stack the true ego state and opponents; ``stack`` runs the
localizer and LiDAR/radar perception instead.

A trial succeeds when the scenario's horizon passes without a collision, a boundary
violation or a loss of control (S3.1). Rows go to a CSV per (planner, track, perception)
under ``--out`` as trials finish, so an interrupted run resumes where it stopped; trials run
in parallel on ``--workers`` processes. The summary gives rates with Wilson 95 % intervals,
safe mileage (distance per incident), average speed and overtakes per km, and the
interaction metrics measured against each scenario's free run (racing.sim.free_run: the ego
alone on the racing line's profile from its start state, the opponents reacting to it):

* **racing success**: a success at an average speed ≥ 75 % of the free run's over the same
  stretch of track (a car that crawls through 20 s survives, but does not race);
* **reachable overtakes**: opponents ahead at the start that the free run has passed at the
  horizon; **overtake conversion** = completed overtakes ÷ reachable ones (ForzaETH's
  "overtaking success"; above 1 where the ego passes a car its free run would not have);
* **collision per interaction**: collisions ÷ trials in which an opponent came within
  30 m (body to body) at some point.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from benchmarks.report import (
    PlotReportSettings,
    format_table,
    progress_bar,
    publish,
    save_figure,
)
from racing.planning import PLANNERS
from racing.track import DEFAULT_TRACK
from services.harness.engine import EngineSettings, content_of, engine_of, run_jobs
from services.harness.outcomes import summarize, wilson
from services.harness.trial import FIELDS, TrialSettings, run_trial
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = [
    "ScenariosBenchSettings",
    "add_arguments",
    "main",
    "run_trials",
    "summarize",
    "table_row",
    "wilson",
]


def _rate(s: dict[str, float], key: str) -> str:
    return f"{s[key]:.2f} [{s[key + '_ci_lo']:.2f}, {s[key + '_ci_hi']:.2f}]"


def _tag(name: str, candidates: str = "geometric") -> str:
    """The variant with its decision weights' hash where it has any (``world_model-1a2b3c4d``)
    and, with learned candidates, φ's (``…-phi-5e6f7a8b``): retrained weights start a CSV of
    their own instead of resuming another's."""
    from racing.planning.delta_net import delta_version
    from racing.planning.learned import policy_version

    v = policy_version(PLANNERS[name].decision)
    tag = f"{name}-{v}" if v else name
    return f"{tag}-phi-{delta_version()}" if candidates == "learned" else tag


def _label(track: str) -> str:
    """The circuit's name (a file's stem, or the name its header gives): safe in a file name
    where the ``--track`` argument, a path, is not."""
    from racing.track import load_track

    return load_track(track).name


def _read(path: Path, digest: str = "") -> list[dict[str, Any]]:
    """The rows of a trial CSV. A file with other columns (an older version's), or one made
    from other inputs than ``digest`` (``content_of``: the circuit and the weights, kept
    beside it in ``*.content``), is moved aside to ``*.old.csv``, and its trials run again."""
    stamp = path.with_suffix(".content")
    if digest and path.is_file():
        made_from = stamp.read_text().strip() if stamp.is_file() else "unknown inputs"
        if made_from != digest:
            old = path.with_suffix(".old.csv")
            path.replace(old)
            print(f"{path}: trials of other weights or circuit; moved to {old}, they run again")
    if digest:
        path.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest + "\n")
    if not path.is_file():
        return []
    with path.open() as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        columns = tuple(reader.fieldnames or ())
    if columns != FIELDS:
        old = path.with_suffix(".old.csv")
        path.replace(old)
        print(f"{path}: columns of another version; moved to {old}, its trials run again")
        return []
    return rows


def run_trials(
    trial: TrialSettings,
    seeds: list[int],
    path: Path,
    *,
    engine: EngineSettings | None = None,
    label: str = "",
    timing: dict[str, float] | None = None,
) -> list[dict[str, Any]]:
    """The rows of ``seeds`` under ``trial``: those on record in the CSV ``path``, and the
    others run on ``engine`` (a local pool of two processes by default) and appended as they
    finish (an interrupted run resumes where it stopped). Rows in the order of ``seeds``;
    ``timing``, where given, receives how many trials ran and their wall time."""
    path.parent.mkdir(parents=True, exist_ok=True)
    digest = content_of(trial.track, models=trial.models).digest
    done = {int(r["seed"]): r for r in _read(path, digest)}
    todo = [s for s in seeds if s not in done]
    if done:
        print(f"{path}: {len(done)} trials on record, {len(todo)} to run")
    label = label or trial.planner
    engine = engine or EngineSettings()
    new_file = not path.is_file()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        if new_file:
            w.writeheader()
        t0 = time.perf_counter()
        rows = run_jobs(
            run_trial,
            [(s, trial) for s in todo],
            engine,
            track=trial.track,
            models=trial.models,
        )
        for i, row in enumerate(rows, start=1):
            w.writerow(row)
            f.flush()
            done[int(row["seed"])] = row
            progress_bar(
                i,
                len(todo),
                f"{label}: {i}/{len(todo)} trials ({time.perf_counter() - t0:.0f} s)",
            )
        if todo:
            wall = time.perf_counter() - t0
            rate = 60.0 * len(todo) / wall
            print(f"\n{label}: {len(todo)} trials in {wall:.0f} s, {rate:.1f} trials/min on "
                  f"{engine.engine} ({engine.workers} workers)")  # fmt: skip
            if timing is not None:
                timing.update(trials_run=len(todo), sweep_wall_s=wall)
    return [done[s] for s in seeds]


def table_row(name: str, s: dict[str, float]) -> list[Any]:
    """One line of :data:`HEADERS` from a :func:`summarize` result."""
    return [
        name,
        int(s["trials"]),
        _rate(s, "success_rate"),
        _rate(s, "racing_success_rate"),
        f"{s['collision_rate']:.2f}",
        f"{s['collision_per_interaction']:.3f}",
        f"{s['boundary_rate']:.2f}",
        f"{s['instability_rate']:.2f}",
        s["safe_mileage_km"],
        s["v_avg_mps"],
        s["overtakes_per_km"],
        f"{s['overtake_conversion']:.2f} ({int(s['reachable_overtakes'])})",
        s["planner_cycle_p95_ms"],
        s["trial_wall_s_median"],
    ]


HEADERS = (
    "planner",
    "trials",
    "success [95 % CI]",
    "racing success",
    "collision",
    "collision / interaction",
    "boundary",
    "instability",
    "safe mileage [km]",
    "v_avg [m/s]",
    "overtakes/km",
    "conversion (reachable)",
    "cycle p95 [ms]",
    "trial wall [s]",
)


def _plot(path: Path, summaries: dict[str, dict[str, float]]) -> None:
    """Three panels per variant: outcome rates with their 95 % intervals, v_avg, and
    overtakes/km beside the overtake conversion."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(summaries)
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    rates = ("success_rate", "racing_success_rate", "collision_rate", "boundary_rate")
    w = 0.8 / len(rates)
    for i, key in enumerate(rates):
        v = np.array([summaries[n][key] for n in names])
        lo = v - np.array([summaries[n][f"{key}_ci_lo"] for n in names])
        hi = np.array([summaries[n][f"{key}_ci_hi"] for n in names]) - v
        label = key.removesuffix("_rate").replace("_", " ")
        axes[0].bar(x + (i - 1.5) * w, v, w, yerr=[lo, hi], capsize=2, label=label)
    axes[0].set_ylabel("fraction of trials (95 % CI)")
    axes[0].set_ylim(0.0, 1.05)
    axes[1].bar(x, [summaries[n]["v_avg_mps"] for n in names], 0.6, color="tab:gray")
    axes[1].set_ylabel("v_avg [m/s]")
    axes[2].bar(x - 0.2, [summaries[n]["overtakes_per_km"] for n in names], 0.4,
                label="overtakes / km")  # fmt: skip
    conv = [summaries[n]["overtake_conversion"] for n in names]
    axes[2].bar(x + 0.2, np.nan_to_num(conv), 0.4, label="overtake conversion")
    axes[2].set_ylabel("per km | fraction of reachable")
    for ax in axes:
        ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[2].legend(fontsize=7)
    save_figure(fig, path)


@dataclass(frozen=True)
class ScenariosBenchSettings(PlotReportSettings):
    planner: tuple[str, ...] = field(
        default=("world_model",), metadata={"choices": tuple(PLANNERS)}
    )  # planner variant(s)
    trials: int = 20  # seeded scenarios per planner
    seed: int = 0  # first scenario seed
    track: str = DEFAULT_TRACK  # circuit name or track file
    perception: Literal["ground_truth", "stack"] = "ground_truth"  # opponents: truth or stack
    candidates: Literal["geometric", "learned"] = "geometric"  # delta planner (S5.2)
    models: str = ""  # world-model bundle (default: the shipped one)
    workers: int = 2  # trials run in parallel (processes, or a local Ray's CPUs)
    engine: Literal["local", "ray"] = "local"  # local process pool | Ray (limitrace[cluster])
    address: str = ""  # Ray head HOST:PORT to join ("": a local Ray)
    out: str = "runs/scenarios"  # folder of the per-trial CSVs

    def __post_init__(self) -> None:
        unknown = [n for n in self.planner if n not in PLANNERS]
        if unknown:
            raise ValueError(f"unknown planner {unknown}; known: {', '.join(PLANNERS)}")
        if self.trials < 1:
            raise ValueError(f"--trials must be >= 1, not {self.trials}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, ScenariosBenchSettings)


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(ScenariosBenchSettings, args)
    out = Path(st.out)
    seeds = list(range(st.seed, st.seed + st.trials))
    summaries: dict[str, dict[str, float]] = {}
    for name in st.planner:
        trial = TrialSettings(
            planner=name,
            candidates=st.candidates,
            track=st.track,
            perception=st.perception,
            models=st.models,
        )
        path = out / f"{_tag(name, st.candidates)}_{_label(st.track)}_{st.perception}.csv"
        timing: dict[str, float] = {}
        rows = run_trials(trial, seeds, path, engine=engine_of(st), timing=timing)
        summaries[name] = summarize(rows) | timing
    table = format_table(list(HEADERS), [table_row(n, s) for n, s in summaries.items()])
    text = (
        f"{st.trials} seeded scenarios (seeds {seeds[0]}–{seeds[-1]}) on {st.track}, "
        f"perception `{st.perception}`, {st.candidates} candidates; command: `limitrace bench "
        f"scenarios --planner {' '.join(st.planner)} --trials {st.trials} --seed {st.seed}"
        f"{' --candidates learned' if st.candidates == 'learned' else ''}`.\n\n{table}"
    )
    metrics = dict(summaries[st.planner[0]])
    for n, s in summaries.items():
        metrics.update({f"{n}_{k}": v for k, v in s.items()})
    publish(
        st,
        f"scenarios_{_label(st.track)}_{st.perception}",
        text,
        metrics,
        figures={"scenarios.png": lambda p: _plot(p, summaries)},
    )
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
