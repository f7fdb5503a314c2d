"""``limitrace record``: collect world-model training data on LocalBus (S7.1, S8.2).

Each episode is one seeded scenario of the simulator (2–4 opponents with every behaviour,
μ and tire temperature drawn by the scenario generator) with the ego driven by the
controller along a racing line planned under a random speed factor ρ ∈ ``--rho`` × E0 and
a random edge margin (so the lines, speeds and offsets vary). Written per episode, in
``--out``:

* ``episode_{seed:05d}.npz`` (numpy's documented zip-of-``.npy`` format):

  - ``ego`` (T, 14) at ``--ego-hz``: t, x, y, ψ, vx, vy, r, a_x, a_y, δ, s, l, a_x_cmd, δ_cmd
    (true state, SI units, docs/conventions.md; the commands are the latest received);
  - ``world`` (T10, 1 + 4, 5) at 10 Hz (S8.2): per agent (ego first, then up to four
    opponents by id) s, l, v_s (speed along the track), v_l (across it), present (0/1);
  - ``action`` (T10, 2): the ego command a_t = [a_x, δ] at the world samples;
  - ``meta``: JSON text — seed, ρ, margin, μ, tire temperature, opponents' behaviours,
    how the episode ended;

* ``manifest.json``: the command's settings, per-episode seed, sample counts, outcome and
  sha256, and one hash over all files (the data hash the models cite).

The world rows are D_real's transitions of S7.1: (w_{t−h:t}, a_t, w_{t+1:t+H}) are
windows of consecutive rows.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import progress_bar
from racing.track import DEFAULT_TRACK
from racing.world_model import EGO_COLUMNS, MAX_OPPONENTS, WORLD_COLUMNS, WORLD_HZ
from schemas import ControlCommand, Episode, GroundTruth, SimCommand
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = [
    "EGO_COLUMNS",
    "RecordRunSettings",
    "RecordSettings",
    "add_arguments",
    "episode_arrays",
    "episode_controller",
    "main",
    "record_episode",
]


@dataclass(frozen=True)
class RecordSettings:
    track: str = DEFAULT_TRACK  # circuit name or track file
    duration_s: float = 20.0  # [s] at most per episode (a scenario lasts 20 s)
    ego_hz: float = 50.0  # [Hz] ego samples for the dynamics model (50–100)
    rho: tuple[float, float] = (0.75, 0.95)  # [-] speed factor range of the ego's line
    margin: tuple[float, float] = (0.3, 2.5)  # [m] edge margin range of the ego's line

    def __post_init__(self) -> None:
        if not (0.1 <= self.rho[0] <= self.rho[1] <= 1.0):
            raise ValueError(f"rho must be an interval inside [0.1, 1], got {self.rho}")
        if not (0.0 <= self.margin[0] <= self.margin[1]):
            raise ValueError(f"margin must be an interval ≥ 0, got {self.margin}")
        if not (1.0 <= self.ego_hz <= 200.0) or self.duration_s <= 0:
            raise ValueError("ego_hz must be in [1, 200] and duration_s > 0")


def _frenet_velocity(track: Any, s: float, vx: float, vy: float, psi: float) -> tuple[float, float]:
    psi_t = track.sample_point(s).psi
    d = psi - psi_t
    return vx * math.cos(d) - vy * math.sin(d), vx * math.sin(d) + vy * math.cos(d)


def _line(seed: int, settings: RecordSettings) -> tuple[float, float]:
    """The ego line's speed factor ρ and edge margin [m] of scenario ``seed``."""
    rng = np.random.default_rng([seed, 7041])
    return float(rng.uniform(*settings.rho)), float(rng.uniform(*settings.margin))


def episode_controller(seed: int, settings: RecordSettings) -> Any:
    """The :class:`~services.nodes.controller.ControllerSettings` that drive scenario ``seed``:
    the racing line under ρ × E0 and the edge margin of :func:`_line`, tracked from the
    simulator's truth. The LocalBus recorder and the fleet run of ``limitrace bench
    recording`` both drive with it."""
    from services.nodes.controller import ControllerSettings

    rho, margin = _line(seed, settings)
    return ControllerSettings(
        reference="raceline",
        state_source="ground_truth",
        line_rho_dec=rho,
        line_rho_acc=rho,
        line_rho_y=rho,
        line_margin=margin,
    )


def _settings_json(settings: RecordSettings) -> dict[str, Any]:
    return {**asdict(settings), "rho": list(settings.rho), "margin": list(settings.margin)}


def _row(path: Path, meta: dict[str, Any], ego_samples: int, world_samples: int) -> dict[str, Any]:
    return {
        "file": path.name,
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "ego_samples": ego_samples,
        "world_samples": world_samples,
        **{k: meta[k] for k in ("seed", "rho", "margin_m", "mu", "status", "reason")},
    }


def episode_arrays(
    truth: Sequence[GroundTruth],
    cmds: Sequence[tuple[float, float, float]],
    track: Any,
    ego_hz: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One episode's arrays (module docstring) from its ``sim/ground_truth`` messages at
    ``ego_hz`` and its commands ``(stamp [s], a_x [m/s²], δ [rad])`` in time order: the ego
    rows (T, 14) with the latest command at each sample, the world rows (T10, 5, 5) at
    WORLD_HZ (every ``ego_hz / WORLD_HZ``-th sample) and the actions (T10, 2). The same for
    ``limitrace record`` (LocalBus) and for MCAP recordings of the fleet."""
    cmd_t = np.array([c[0] for c in cmds]) if cmds else np.zeros(0)
    ego_rows, world_rows, actions = [], [], []
    step = max(1, round(ego_hz / WORLD_HZ))
    for k, g in enumerate(truth):
        e, t = g.ego, g.header.stamp
        i = int(np.searchsorted(cmd_t, t, side="right")) - 1
        a_cmd, d_cmd = (cmds[i][1], cmds[i][2]) if i >= 0 else (0.0, 0.0)
        ego_rows.append(
            (t, e.x, e.y, e.psi, e.vx, e.vy, e.r, e.a_x, e.a_y, e.delta, e.s, e.l, a_cmd, d_cmd)
        )
        if k % step:
            continue
        agents = np.zeros((1 + MAX_OPPONENTS, len(WORLD_COLUMNS)))
        for j, v in enumerate([e, *sorted(g.opponents, key=lambda o: o.id)[:MAX_OPPONENTS]]):
            v_s, v_l = _frenet_velocity(track, v.s, v.vx, v.vy, v.psi)
            agents[j] = (v.s, v.l, v_s, v_l, 1.0)
        world_rows.append(agents)
        actions.append((a_cmd, d_cmd))
    return (
        np.asarray(ego_rows, dtype=np.float64).reshape(-1, len(EGO_COLUMNS)),
        np.asarray(world_rows, dtype=np.float64).reshape(-1, 1 + MAX_OPPONENTS, len(WORLD_COLUMNS)),
        np.asarray(actions, dtype=np.float64).reshape(-1, 2),
    )


def recorded_row(seed: int, settings: RecordSettings, out: Path) -> dict[str, Any] | None:
    """The manifest row of ``episode_{seed:05d}.npz`` in ``out`` if that file holds scenario
    ``seed`` recorded under ``settings`` (its stored settings, or for a file without them
    the track and the seed's line), else None: a rerun records only what is missing."""
    path = out / f"episode_{seed:05d}.npz"
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as d:
            meta = json.loads(str(d["meta"]))
            n_ego, n_world = int(d["ego"].shape[0]), int(d["world"].shape[0])
    except (OSError, ValueError, KeyError):
        return None  # a truncated or foreign file: recorded again
    rho, margin = _line(seed, settings)
    same = meta.get("seed") == seed and (
        meta["settings"] == _settings_json(settings)
        if "settings" in meta
        else meta.get("track") == settings.track
        and math.isclose(meta.get("rho", math.nan), rho)
        and math.isclose(meta.get("margin_m", math.nan), margin)
        and meta.get("ego_columns") == list(EGO_COLUMNS)
        and math.isclose(n_ego / max(n_world, 1), settings.ego_hz / WORLD_HZ, rel_tol=0.05)
    )
    return _row(path, meta, n_ego, n_world) if same else None


def record_episode(
    seed: int, settings: RecordSettings, out: Path, *, extra: Sequence[Any] = ()
) -> dict[str, Any]:
    """Run scenario ``seed`` and write ``episode_{seed:05d}.npz``; returns its manifest row.
    ``extra``: further nodes on the episode's bus (a recorder, in the tests)."""
    from racing.control import ControlLoopSettings
    from racing.track import load_track
    from services.harness.stack import Stack, Tape
    from services.nodes.controller import ControllerNode
    from services.nodes.sim_bridge import SimBridgeSettings

    rho, margin = _line(seed, settings)
    cmds: list[tuple[float, float, float]] = []

    def on_cmd(c: ControlCommand) -> None:
        cmds.append((c.header.stamp, c.a_x, c.delta))

    stack = Stack(
        SimBridgeSettings(
            track=settings.track, mode="idle", point_clouds=False, truth_hz=settings.ego_hz
        ),
        ControllerNode(episode_controller(seed, settings), ControlLoopSettings()),
        *extra,
        tape=Tape(("sim/ground_truth", "sim/episode"), on={"control/command": on_cmd}),
        seed=seed,
    )
    stack.control(SimCommand.reset, seed=seed)
    sim = stack.sim
    stack.run(until=lambda: sim.sim.done, max_s=sim.sim.t0 + settings.duration_s, step_s=0.5)
    truth: list[GroundTruth] = stack.tape.of("sim/ground_truth")
    episodes: list[Episode] = stack.tape.of("sim/episode")
    ego, world, actions = episode_arrays(truth, cmds, load_track(settings.track), settings.ego_hz)
    ep = episodes[-1] if episodes else None
    meta = {
        "seed": seed,
        "track": settings.track,
        "rho": rho,
        "margin_m": margin,
        "mu": ep.mu if ep else math.nan,
        "tire_temp_c": float(np.mean(truth[0].tire_temp_c))
        if truth and truth[0].tire_temp_c is not None
        else math.nan,
        "behaviours": [o.behaviour for o in truth[0].opponents] if truth else [],
        "status": sim.sim.status.value,
        "reason": sim.sim.reason,
        "ego_columns": list(EGO_COLUMNS),
        "world_columns": list(WORLD_COLUMNS),
        "settings": _settings_json(settings),
    }
    path = out / f"episode_{seed:05d}.npz"
    np.savez_compressed(path, ego=ego, world=world, action=actions, meta=np.array(json.dumps(meta)))
    return _row(path, meta, len(ego), len(world))


def _job(args: tuple[int, RecordSettings, Path]) -> dict[str, Any]:
    return record_episode(*args)


@dataclass(frozen=True)
class RecordRunSettings:
    """How many episodes ``limitrace record`` writes, where, and on how many processes."""

    episodes: int = 20  # number of scenarios
    seed: int = 0  # first scenario seed
    out: str = "data/world_model"  # dataset folder
    workers: int = 2  # episodes recorded in parallel

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, not {self.episodes}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, RecordRunSettings, title="recording")
    add_settings_args(p, RecordSettings, title="episode")


def main(args: argparse.Namespace) -> int:
    run = settings_from_args(RecordRunSettings, args)
    st = settings_from_args(RecordSettings, args)
    out = Path(run.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(run.seed, run.seed + run.episodes))
    t0 = time.perf_counter()
    kept = {s: row for s in seeds if (row := recorded_row(s, st, out)) is not None}
    todo = [s for s in seeds if s not in kept]
    if kept:
        print(f"{out}: {len(kept)} of the {len(seeds)} episodes on record, {len(todo)} to record")
    new: dict[int, dict[str, Any]] = {}
    with ProcessPoolExecutor(max_workers=max(1, run.workers)) as pool:
        for i, row in enumerate(pool.map(_job, [(s, st, out) for s in todo]), start=1):
            new[int(row["seed"])] = row
            progress_bar(
                i, len(todo), f"{i}/{len(todo)} episodes ({time.perf_counter() - t0:.0f} s)"
            )
    if todo:
        print()
    rows = [kept[s] if s in kept else new[s] for s in seeds]
    total = hashlib.sha256("".join(r["sha256"] for r in rows).encode()).hexdigest()
    manifest = {
        "format": "npz",
        "settings": _settings_json(st),
        "command": (
            f"limitrace record --episodes {run.episodes} --seed {run.seed} --out {run.out}"
            + (f" --track {st.track}" if st.track != DEFAULT_TRACK else "")
        ),
        "episodes": rows,
        "ego_samples": sum(r["ego_samples"] for r in rows),
        "world_samples": sum(r["world_samples"] for r in rows),
        "data_hash": total,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    ended = {r["status"] for r in rows}
    print(
        f"wrote {len(rows)} episodes ({manifest['ego_samples']} ego, "
        f"{manifest['world_samples']} world samples) to {out}; outcomes {sorted(ended)}; "
        f"data hash {total[:12]}"
    )
    return 0


TRAIN_SEEDS = (0, 800)  # first seed, episodes of the default training set
TEST_SEEDS = (100000, 30)  # ... and of the held-out set


def ensure_recorded(
    folder: str | Path, seeds: tuple[int, int], *, track: str = DEFAULT_TRACK
) -> dict[str, Any]:
    """The manifest of the dataset in ``folder``; recorded first (``seeds`` = first seed,
    episodes, on ``track``) when the folder has none, so a fresh clone needs no manual
    step."""
    from racing.world_model import load_manifest

    path = Path(folder)
    if not (path / "manifest.json").is_file():
        print(
            f"{folder}: no recorded data; recording {seeds[1]} episodes on {track} "
            f"from seed {seeds[0]}"
        )
        parser = argparse.ArgumentParser()
        add_arguments(parser)
        argv = ["--episodes", str(seeds[1]), "--seed", str(seeds[0]), "--out", str(folder)]
        argv += ["--track", track]
        if main(parser.parse_args(argv)) != 0:
            raise RuntimeError(f"recording {folder} failed")
    return load_manifest(path)
