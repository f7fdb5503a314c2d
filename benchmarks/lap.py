"""``limitrace bench lap``: flying laps of a circuit with the controller in the loop.

On LocalBus: the sim_bridge in free practice and the controller node tracking the racing
line from ground-truth state, exactly the nodes of the fleet. The first lap (from a rolling
start) is the out-lap; the next ``--laps`` are measured.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from benchmarks.report import format_table, update_doc_section, write_json
from racing.track import DEFAULT_TRACK
from schemas import ControlDiagnostics, Episode, SimCommand

if TYPE_CHECKING:  # the stack is imported when a benchmark runs, not to build the CLI
    from services.harness.stack import Tape
    from services.nodes.controller import ControllerNode
    from services.nodes.sim_bridge import SimBridge

__all__ = ["LapRecord", "add_arguments", "main", "run_laps"]

REPO = Path(__file__).resolve().parents[1]


@dataclass
class LapRecord:
    """Everything the benchmark keeps from a run, one row per controller cycle."""

    t: list[float] = field(default_factory=list)
    s: list[float] = field(default_factory=list)
    vx: list[float] = field(default_factory=list)
    a_x: list[float] = field(default_factory=list)
    a_y: list[float] = field(default_factory=list)
    e_y: list[float] = field(default_factory=list)
    e_v: list[float] = field(default_factory=list)
    r_err: list[float] = field(default_factory=list)
    eta_env: list[float] = field(default_factory=list)
    solve_ms: list[float] = field(default_factory=list)
    episodes: list[Episode] = field(default_factory=list)


def _recorder(rec: LapRecord) -> Tape:
    """A tape that joins each diagnostics message with the newest truth before it."""
    from services.harness.stack import Tape

    def on_diag(d: ControlDiagnostics) -> None:
        tr = tape.last("sim/ground_truth")
        if tr is None:
            return
        rec.t.append(d.header.stamp)
        rec.s.append(tr.ego.s)
        rec.vx.append(tr.ego.vx)
        rec.a_x.append(tr.ego.a_x)
        rec.a_y.append(tr.ego.a_y)
        rec.e_y.append(d.e_y)
        rec.e_v.append(d.e_v)
        rec.r_err.append(d.yaw_rate_err)
        rec.eta_env.append(d.eta_env)
        rec.solve_ms.append(d.solve_ms)

    tape = Tape(
        latest=("sim/ground_truth",),
        on={"control/diagnostics": on_diag, "sim/episode": rec.episodes.append},
    )
    return tape


def run_laps(
    controller: str,
    laps: int,
    *,
    track: str = DEFAULT_TRACK,
    rate_hz: float = 50.0,
    max_s: float = 600.0,
    **overrides: Any,
) -> tuple[LapRecord, list[float], SimBridge, ControllerNode]:
    """Run out-lap + ``laps`` on LocalBus; returns the record, lap times, and the nodes.
    ``overrides`` are ControllerSettings fields (e.g. the racing line's ρ_e)."""
    from racing.control import ControlLoopSettings
    from services.harness.stack import Stack
    from services.nodes.controller import ControllerNode, ControllerSettings
    from services.nodes.sim_bridge import SimBridgeSettings

    rec = LapRecord()
    stack = Stack(
        SimBridgeSettings(track=track, mode="idle", point_clouds=False, truth_hz=100.0),
        ControllerNode(
            ControllerSettings(
                rate_hz=rate_hz, reference="raceline", state_source="ground_truth", **overrides
            ),
            ControlLoopSettings(controller=controller),  # type: ignore[arg-type]
        ),
        tape=_recorder(rec),
    )
    stack.control(SimCommand.practice, track=track)
    sim = stack.sim
    stack.run(until=lambda: sim.sim.done or len(sim.sim.laps) >= laps + 1, max_s=max_s, step_s=1.0)
    return rec, list(sim.sim.laps), sim, stack.node(ControllerNode)


def summarize(rec: LapRecord, lap_times: list[float], sim: SimBridge) -> dict[str, float]:
    """The flat metrics of the measured laps (after the out-lap)."""
    t = np.asarray(rec.t)
    t_start = sim.sim.t0 + (lap_times[0] if lap_times else 0.0)
    keep = t >= t_start

    def arr(name: str) -> np.ndarray:
        return np.asarray(getattr(rec, name))[keep]

    flying = lap_times[1:]
    e_y, e_v = np.abs(arr("e_y")), np.abs(arr("e_v"))
    solve = np.asarray(rec.solve_ms)
    boundary = float(sim.sim.status.value == "boundary")
    return {
        "laps_completed": float(len(flying)),
        "lap_time_s": float(np.mean(flying)) if flying else math.nan,
        "best_lap_s": float(np.min(flying)) if flying else math.nan,
        "v_max_mps": float(arr("vx").max()) if keep.any() else math.nan,
        "v_avg_mps": float(arr("vx").mean()) if keep.any() else math.nan,
        "ay_max_mps2": float(np.abs(arr("a_y")).max()) if keep.any() else math.nan,
        "e_y_mean_m": float(e_y.mean()) if e_y.size else math.nan,
        "e_y_max_m": float(e_y.max()) if e_y.size else math.nan,
        "e_v_mean_mps": float(e_v.mean()) if e_v.size else math.nan,
        "e_v_max_mps": float(e_v.max()) if e_v.size else math.nan,
        "yaw_rate_err_mean_radps": float(np.abs(arr("r_err")).mean()) if keep.any() else math.nan,
        "eta_env_over_1_frac": float(np.mean(arr("eta_env") > 1.0)) if keep.any() else math.nan,
        "boundary_violations": boundary,
        "solve_p50_ms": float(np.percentile(solve, 50)) if solve.size else math.nan,
        "solve_p95_ms": float(np.percentile(solve, 95)) if solve.size else math.nan,
        "solve_max_ms": float(solve.max()) if solve.size else math.nan,
    }


def plot(
    rec: LapRecord, sim: SimBridge, ctrl: ControllerNode, controller: str, out_dir: Path
) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    loop = ctrl.loop
    assert loop is not None
    vx, ax, ay = (np.asarray(getattr(rec, k)) for k in ("vx", "a_x", "a_y"))
    fig = plt.figure(figsize=(12, 5.5))
    a3 = fig.add_subplot(1, 2, 1, projection="3d")
    a3.scatter(ay, ax, vx, c=vx, s=2, cmap="viridis")
    th = np.linspace(0, 2 * np.pi, 120)
    for v in (20, 35, 50, 65):
        lim = loop.envelope.limits(v)
        c = float(lim.c)
        ex = np.sign(np.sin(th)) * np.abs(np.sin(th)) ** (2 / c)
        ey = np.sign(np.cos(th)) * np.abs(np.cos(th)) ** (2 / c)
        a_x = np.where(ex >= 0, ex * float(lim.a_x_acc), ex * float(lim.a_x_dec))
        a3.plot(ey * float(lim.a_y), a_x, np.full_like(th, v), color="crimson", lw=1)
    a3.set_xlabel("a_y [m/s²]")
    a3.set_ylabel("a_x [m/s²]")
    a3.set_zlabel("v_x [m/s]")
    a3.set_title(f"{controller}: states in a_x–a_y–v_x with E0")
    a2 = fig.add_subplot(1, 2, 2)
    a2.scatter(ay, ax, c=vx, s=2, cmap="viridis")
    a2.set_xlabel("a_y [m/s²]")
    a2.set_ylabel("a_x [m/s²]")
    a2.set_aspect("equal")
    a2.grid(alpha=0.3)
    a2.set_title("projection on a_x–a_y")
    p1 = out_dir / f"lap_ggv_{controller}.png"
    fig.tight_layout()
    fig.savefig(p1, dpi=110)
    plt.close(fig)
    s = np.asarray(rec.s)
    fig, axs = plt.subplots(3, 1, figsize=(11, 7), sharex=True)
    axs[0].plot(s, rec.e_y, ".", ms=1.5)
    axs[0].set_ylabel("e_y [m]")
    axs[1].plot(s, rec.e_v, ".", ms=1.5)
    axs[1].set_ylabel("e_v [m/s]")
    axs[2].plot(s, rec.vx, ".", ms=1.5)
    axs[2].set_ylabel("v_x [m/s]")
    axs[2].set_xlabel("s [m]")
    for a in axs:
        a.grid(alpha=0.3)
    axs[0].set_title(f"{controller}: tracking errors along the lap ({sim.track.name})")
    p2 = out_dir / f"lap_errors_{controller}.png"
    fig.tight_layout()
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [p1, p2]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", choices=["cilqr", "osqp_mpc"], default="cilqr")
    p.add_argument("--laps", type=int, default=3, help="measured flying laps (after an out-lap)")
    p.add_argument("--track", default=DEFAULT_TRACK)
    p.add_argument("--rate-hz", type=float, default=50.0, help="[Hz] control rate")
    p.add_argument("--json", default=None, help="write the summary here (flat JSON)")
    p.add_argument("--plots", default=None, help="folder for the plots (e.g. docs/img)")
    p.add_argument("--doc", default=None, help="update this Markdown file's lap section")


def main(args: argparse.Namespace) -> int:
    wall0 = time.perf_counter()
    rec, lap_times, sim, ctrl = run_laps(
        args.controller, args.laps, track=args.track, rate_hz=args.rate_hz
    )
    m = summarize(rec, lap_times, sim)
    m["wall_s"] = time.perf_counter() - wall0
    rows = [[k, v] for k, v in m.items()]
    table = format_table(["metric", args.controller], rows)
    print(table)
    if sim.sim.done:
        print(f"episode ended early: {sim.sim.status.value} ({sim.sim.reason})")
    if args.json:
        write_json(args.json, m)
    if args.plots:
        for p in plot(rec, sim, ctrl, args.controller, Path(args.plots)):
            print(f"wrote {p}")
    if args.doc:
        update_doc_section(
            args.doc,
            f"lap_{args.controller}",
            f"### {args.controller} on "
            f"{args.track}\n\n{table}\n\nCommand: `limitrace bench lap "
            f"--controller {args.controller} --laps {args.laps}`",
        )
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
