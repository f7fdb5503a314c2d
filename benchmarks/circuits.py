"""``limitrace bench circuits``: the agent on circuits it was not trained on (Fig. 5e).

The world model is trained on Yas Marina North only (S10.4); every other circuit is raced
zero-shot, with the track context of the circuit in use. Per circuit:

1. **preparation**: the racing line and its speed profile solved cold (the cache off) and
   the world model's track context, timed;
2. **flying lap**: the controller on the racing line (``bench lap``): lap time, v_max,
   mean |e_y| and boundary violations;
3. **scenarios**: ``--trials`` seeded 20 s scenarios of S8.3 with the planner under test
   (``bench scenarios``): success, collision, overtakes/km, v_avg, v_max and the
   world-model queries that got no answer;
4. **interaction**: ADE / FDE (3 s) of the shipped interaction model on held-out
   episodes recorded on that circuit (recorded first when absent), against constant
   velocity. Yas North's are on its standard held-out set (``data/world_model/test``).

Results are kept per circuit under ``--out`` (trial CSVs, and one JSON per circuit and
part), so an interrupted run resumes. ``--json`` has ``<circuit>_<metric>`` keys with the
names ``limitrace tracks`` prints; ``--plots`` draws success, speeds and ADE / FDE per
circuit.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

import numpy as np

from benchmarks.report import PlotReportSettings, format_table, publish, save_figure
from racing.control.registry import CONTROLLER_NAMES, check_controller
from racing.planning import PLANNERS
from racing.track.io import AUTHORED_TRACKS, DEFAULT_TRACK, TUM_TRACKS
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["CIRCUITS", "CircuitsBenchSettings", "add_arguments", "check", "main"]

#: the circuits of the zero-shot table: the authored ones besides the training circuit,
#: then the eight real ones (TUM racetrack-database)
CIRCUITS: tuple[str, ...] = (*(t for t in AUTHORED_TRACKS if t != DEFAULT_TRACK), *TUM_TRACKS)
PARTS = ("prep", "lap", "scenarios", "interaction")
YAS_NORTH_TEST = "data/world_model/test"  # the world model's own held-out set

# the Done-when bars of the circuits issue, checked by `check`
BARS = {
    "success_rate": 0.90,  # ≥, over the trials
    "v_avg_mps": 35.0,  # ≥, scenario average speed
    "wm_errors": 0,  # ==
    "v_max_mps": 65.0,  # ≥, flying lap
    "boundary_violations": 0,  # ==, flying lap
    "interaction_ratio": 1.25,  # ≤, ADE and FDE against Yas North's
}


@dataclass(frozen=True)
class CircuitsBenchSettings(PlotReportSettings):
    circuits: tuple[str, ...] = (DEFAULT_TRACK, *CIRCUITS)  # names or track files
    parts: tuple[str, ...] = field(default=PARTS, metadata={"choices": PARTS})  # what to run
    trials: int = 30  # seeded scenarios per circuit
    seed: int = 0  # first scenario seed
    planner: str = field(default="world_model_rule", metadata={"choices": tuple(PLANNERS)})
    controller: str = field(default="cilqr", metadata={"choices": CONTROLLER_NAMES})
    episodes: int = 30  # held-out episodes recorded per circuit for ADE / FDE
    models: str = ""  # world-model bundle (default: the shipped one)
    workers: int = 2  # trials and recordings in parallel
    engine: Literal["local", "ray"] = "local"  # trials: local process pool | Ray
    address: str = ""  # Ray head HOST:PORT to join ("": a local Ray)
    out: str = "runs/circuits"  # per-circuit results (resumable)
    data: str = "data/circuits"  # recorded held-out episodes, one folder per circuit

    def __post_init__(self) -> None:
        check_controller(self.controller)
        if self.planner not in PLANNERS:
            raise ValueError(f"unknown planner {self.planner!r}; known: {', '.join(PLANNERS)}")
        if self.trials < 1 or self.episodes < 1:
            raise ValueError(f"--trials and --episodes must be ≥ 1: {self.trials}, {self.episodes}")
        if not self.circuits:
            raise ValueError("--circuits: name at least one circuit")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, CircuitsBenchSettings)


# ---------------------------------------------------------------------------------- parts


@lru_cache(maxsize=4)
def _bundle(models: str) -> Any:
    """The world-model bundle under test, loaded once per run (``""``: the shipped one)."""
    from racing.world_model import load_bundle

    return load_bundle(models or None)


def _prep(track: Any, st: CircuitsBenchSettings) -> dict[str, float]:
    """Seconds to build what a circuit needs at load: the racing line (cold) and the world
    model's track context."""
    from racing.planning.raceline import racing_line
    from racing.vehicle import car_envelope
    from racing.world_model.interaction import track_context

    settings = _bundle(st.models).interaction.settings
    t0 = time.perf_counter()
    racing_line(track, car_envelope(), cache=False)
    t1 = time.perf_counter()
    track_context(track, settings)
    t2 = time.perf_counter()
    return {"prep_raceline_s": t1 - t0, "prep_context_s": t2 - t1, "track_length_m": track.L}


def _lap(name: str, st: CircuitsBenchSettings) -> dict[str, float]:
    from benchmarks.lap import run_laps
    from benchmarks.lap import summarize as lap_summary

    rec, laps, sim, _ = run_laps(st.controller, 1, track=name)
    m = lap_summary(rec, laps, sim)
    return {
        "lap_time_s": m["lap_time_s"],
        "v_max_mps": m["v_max_mps"],
        "e_y_mean_m": m["e_y_mean_m"],
        "boundary_violations": m["boundary_violations"],
        "lap_completed": m["laps_completed"],
    }


def _scenarios(name: str, label: str, st: CircuitsBenchSettings) -> dict[str, float]:
    from benchmarks.scenarios import run_trials, summarize
    from services.harness.engine import engine_of
    from services.harness.trial import TrialSettings

    trial = TrialSettings(planner=st.planner, track=name, models=st.models)
    seeds = list(range(st.seed, st.seed + st.trials))
    path = Path(st.out) / f"{st.planner}_{label}_ground_truth.csv"
    rows = run_trials(trial, seeds, path, engine=engine_of(st), label=f"{label} scenarios")
    s = summarize(rows)
    return {
        "success_rate": s["success_rate"],
        "success_rate_ci_lo": s["success_rate_ci_lo"],
        "success_rate_ci_hi": s["success_rate_ci_hi"],
        "collision_rate": s["collision_rate"],
        "overtakes_per_km": s["overtakes_per_km"],
        "v_avg_mps": s["v_avg_mps"],
        "scenario_v_max_mps": float(max(float(r["v_max_mps"]) for r in rows)),
        "wm_errors": s["wm_errors"],
        "trials": s["trials"],
    }


def _interaction(name: str, label: str, st: CircuitsBenchSettings) -> dict[str, float]:
    from racing.world_model import load_episodes
    from racing.world_model.interaction import evaluate
    from services.train.record import TEST_SEEDS, ensure_recorded

    if label == DEFAULT_TRACK:
        folder = YAS_NORTH_TEST
        ensure_recorded(folder, TEST_SEEDS)
    else:
        folder = str(Path(st.data) / label)
        ensure_recorded(folder, (TEST_SEEDS[0], st.episodes), track=name)
    m = evaluate(_bundle(st.models).interaction, load_episodes(folder))
    return {
        "ade_mean_m": m.ade_mean_m,
        "fde_mean_m": m.fde_mean_m,
        "ade_cv_mean_m": m.ade_cv_mean_m,
        "fde_cv_mean_m": m.fde_cv_mean_m,
        "interaction_samples": m.n_samples,
    }


def _cached(path: Path, key: dict[str, Any], compute: Any) -> dict[str, float]:
    """``compute()``, or what an earlier run with the same ``key`` stored in ``path``."""
    if path.is_file():
        data = json.loads(path.read_text())
        if data.get("key") == key:
            return dict(data["result"])
    result = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"key": key, "result": result}, indent=1) + "\n")
    return dict(result)


def run_circuit(name: str, track: Any, st: CircuitsBenchSettings) -> dict[str, float]:
    """Every part of ``st.parts`` on one circuit, ``name`` as given and ``track`` as
    loaded (from the record where one exists)."""
    label = track.name
    out = Path(st.out)
    result: dict[str, float] = {}
    if "prep" in st.parts:  # timings: always measured afresh
        result.update(_prep(track, st))
    if "lap" in st.parts:
        key = {"controller": st.controller, "length": track.L}
        result.update(_cached(out / f"{label}_lap.json", key, lambda: _lap(name, st)))
    if "scenarios" in st.parts:
        result.update(_scenarios(name, label, st))
    if "interaction" in st.parts:
        from services.train.policy import files_hash

        bundle = _bundle(st.models)
        # the weights' own hash: a retrain on the same day and data keeps the version name
        key = {
            "models": st.models,
            "episodes": st.episodes,
            "length": track.L,
            "version": bundle.version,
            "weights": files_hash([Path(bundle.path) / "interaction.pt"]),
        }
        result.update(
            _cached(out / f"{label}_interaction.json", key, lambda: _interaction(name, label, st))
        )
    return result


# ---------------------------------------------------------------------------------- report


def check(results: dict[str, dict[str, float]]) -> list[str]:
    """What misses a bar of :data:`BARS`, in words (empty: every circuit passes)."""
    misses: list[str] = []
    ref = results.get(DEFAULT_TRACK, {})
    for c, r in results.items():
        found: list[str] = []
        if "success_rate" in r:
            if r["success_rate"] < BARS["success_rate"]:
                found.append(f"success {r['success_rate']:.2f} < {BARS['success_rate']}")
            if r["v_avg_mps"] < BARS["v_avg_mps"]:
                found.append(f"scenario v_avg {r['v_avg_mps']:.1f} < {BARS['v_avg_mps']} m/s")
            if r["wm_errors"] != BARS["wm_errors"]:
                found.append(f"{int(r['wm_errors'])} world-model queries unanswered")
        if "v_max_mps" in r:
            if r["v_max_mps"] < BARS["v_max_mps"]:
                found.append(f"lap v_max {r['v_max_mps']:.1f} < {BARS['v_max_mps']} m/s")
            if r["boundary_violations"] != BARS["boundary_violations"]:
                found.append("boundary violation on the flying lap")
        if c != DEFAULT_TRACK and "ade_mean_m" in r and "ade_mean_m" in ref:
            for k in ("ade_mean_m", "fde_mean_m"):
                if r[k] > BARS["interaction_ratio"] * ref[k]:
                    found.append(
                        f"{k} {r[k]:.2f} > {BARS['interaction_ratio']} × Yas North's {ref[k]:.2f}"
                    )
        misses += [f"{c}: {m}" for m in found]
    return misses


_COLUMNS = (
    ("length [km]", "track_length_m", 1e-3),
    ("prep line [s]", "prep_raceline_s", 1.0),
    ("lap [s]", "lap_time_s", 1.0),
    ("lap v_max [m/s]", "v_max_mps", 1.0),
    ("mean abs e_y [m]", "e_y_mean_m", 1.0),
    ("lap boundary", "boundary_violations", 1.0),
    ("success", "success_rate", 1.0),
    ("collision", "collision_rate", 1.0),
    ("overtakes/km", "overtakes_per_km", 1.0),
    ("v_avg [m/s]", "v_avg_mps", 1.0),
    ("scen. v_max [m/s]", "scenario_v_max_mps", 1.0),
    ("wm errors", "wm_errors", 1.0),
    ("ADE [m]", "ade_mean_m", 1.0),
    ("FDE [m]", "fde_mean_m", 1.0),
)


def _table(results: dict[str, dict[str, float]]) -> str:
    cols = [c for c in _COLUMNS if any(c[1] in r for r in results.values())]
    rows = [
        [c, *(r[k] * f if k in r else math.nan for _, k, f in cols)] for c, r in results.items()
    ]
    return format_table(["circuit", *(h for h, _, _ in cols)], rows)


def _plot(path: Path, results: dict[str, dict[str, float]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    x = np.arange(len(names))

    def col(k: str) -> np.ndarray:
        return np.array([results[n].get(k, math.nan) for n in names], dtype=float)

    fig, axes = plt.subplots(3, 1, figsize=(max(8.0, 0.8 * len(names)), 9), sharex=True)
    sr = col("success_rate")
    err = [sr - col("success_rate_ci_lo"), col("success_rate_ci_hi") - sr]
    axes[0].bar(x, sr, 0.6, yerr=err, capsize=3, color="tab:green")
    axes[0].axhline(BARS["success_rate"], color="k", ls="--", lw=0.8)
    axes[0].set_ylabel("success (95 % CI)")
    axes[0].set_ylim(0, 1.05)
    axes[0].set_title("zero-shot on circuits not trained on (trained on yas_north)")
    axes[1].bar(x - 0.2, col("v_max_mps"), 0.4, label="flying lap v_max")
    axes[1].bar(x + 0.2, col("v_avg_mps"), 0.4, label="scenario v_avg")
    axes[1].axhline(BARS["v_max_mps"], color="k", ls="--", lw=0.8)
    axes[1].set_ylabel("speed [m/s]")
    axes[1].legend(fontsize=8)
    axes[2].bar(x - 0.2, col("ade_mean_m"), 0.4, label="ADE (3 s)")
    axes[2].bar(x + 0.2, col("fde_mean_m"), 0.4, label="FDE (3 s)")
    axes[2].set_ylabel("interaction error [m]")
    axes[2].legend(fontsize=8)
    axes[2].set_xticks(x, names, rotation=30, ha="right")
    for a in axes:
        a.grid(alpha=0.3, axis="y")
    save_figure(fig, path)


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(CircuitsBenchSettings, args)
    from racing.track import load_track

    t0 = time.perf_counter()
    results: dict[str, dict[str, float]] = {}
    for i, name in enumerate(st.circuits, start=1):
        track = load_track(name)
        print(f"[{i}/{len(st.circuits)}] {track.name} ({time.perf_counter() - t0:.0f} s)")
        results[track.name] = run_circuit(name, track, st)
    table = _table(results)
    misses = check(results)
    verdict = "every bar met" if not misses else "misses:\n" + "\n".join(f"- {m}" for m in misses)
    text = (
        f"{len(results)} circuits, planner `{st.planner}`, controller `{st.controller}`, "
        f"{st.trials} scenarios (seeds {st.seed}–{st.seed + st.trials - 1}) each; command: "
        f"`limitrace bench circuits --trials {st.trials} --episodes {st.episodes}`.\n\n"
        f"{table}\n\n{verdict}"
    )
    flat = {f"{c}_{k}": v for c, r in results.items() for k, v in r.items()}
    flat["circuits_bars_missed"] = len(misses)
    publish(st, "circuits", text, flat, figures={"circuits.png": lambda p: _plot(p, results)})
    print(f"settings: {json.dumps(asdict(st), default=str)}")
    return 0 if not misses else 1


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
