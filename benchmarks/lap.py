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

from benchmarks.report import PlotReportSettings, format_table, update_doc_section, write_json
from racing.control.registry import CONTROLLER_NAMES, check_controller
from racing.track import DEFAULT_TRACK
from services.harness.laps import LapRecord, run_laps
from services.runtime.settings import add_settings_args, settings_from_args

if TYPE_CHECKING:  # the stack is imported when a benchmark runs, not to build the CLI
    from services.nodes.controller import ControllerNode
    from services.nodes.sim_bridge import SimBridge

__all__ = ["LapBenchSettings", "LapRecord", "add_arguments", "main", "run_laps"]

REPO = Path(__file__).resolve().parents[1]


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


@dataclass(frozen=True)
class CornerSlips:
    """Tire-level limit use in one corner over the measured laps (Fig. 4b): the largest
    |slip ratio| and |slip angle| of each axle's two wheels, and their share of the plant
    tire's pure-slip peaks (s_x,peak, α_peak)."""

    name: str  # T1, T2, ... in driving order from s = 0
    radius_m: float  # [m] the centerline's smallest radius in the corner
    s_x: tuple[float, float]  # [-] front, rear
    alpha_deg: tuple[float, float]  # [deg] front, rear
    s_x_use: tuple[float, float]  # [-] of s_x,peak
    alpha_use: tuple[float, float]  # [-] of α_peak


def corner_slips(rec: LapRecord, track: Any, t_from: float) -> list[CornerSlips]:
    """Per corner of ``track`` (racing.track.find_corners), the slips of the samples from
    ``t_from`` [s] on (the measured laps)."""
    from racing.track import find_corners
    from racing.vehicle import VehicleParams

    p = VehicleParams()
    t, s = np.asarray(rec.t), np.asarray(rec.s)
    sx, al = np.abs(np.asarray(rec.slip_ratio)), np.abs(np.asarray(rec.slip_angle))
    keep = t >= t_from
    out = []
    for i, c in enumerate(find_corners(track), start=1):
        inside = (s >= c.s_start) & (s <= c.s_end) if c.s_end >= c.s_start else (
            (s >= c.s_start) | (s <= c.s_end))  # fmt: skip
        m = keep & inside
        if not m.any():
            continue
        f_sx, r_sx = float(sx[m][:, :2].max()), float(sx[m][:, 2:].max())
        f_al, r_al = float(al[m][:, :2].max()), float(al[m][:, 2:].max())
        out.append(
            CornerSlips(
                name=f"T{i}",
                radius_m=c.radius_min,
                s_x=(f_sx, r_sx),
                alpha_deg=(math.degrees(f_al), math.degrees(r_al)),
                s_x_use=(f_sx / p.s_x_peak, r_sx / p.s_x_peak),
                alpha_use=(f_al / p.alpha_peak, r_al / p.alpha_peak),
            )
        )
    return out


def plot_corner_slips(corners: list[CornerSlips], title: str, path: Path) -> None:
    """Bars per corner: the largest slip ratio and slip angle, front and rear axle, against
    the plant tire's peaks (dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from benchmarks.report import save_figure
    from racing.vehicle import VehicleParams

    p = VehicleParams()
    x = np.arange(len(corners))
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(13, 4.2))
    for ax, key, peak, unit in (
        (a0, "s_x", p.s_x_peak, "largest slip ratio |s_x| [-]"),
        (a1, "alpha_deg", math.degrees(p.alpha_peak), "largest slip angle |α| [deg]"),
    ):
        for k, (axle, dx) in enumerate((("front", -0.2), ("rear", 0.2))):
            ax.bar(x + dx, [getattr(c, key)[k] for c in corners], 0.4, label=f"{axle} axle")
        ax.axhline(peak, color="crimson", ls="--", lw=1, label="tire peak")
        ax.set_xticks(x, [f"{c.name}\nR {c.radius_m:.0f} m" for c in corners], fontsize=8)
        ax.set_ylabel(unit)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


def corner_table(corners: list[CornerSlips]) -> str:
    """The Markdown table of :func:`corner_slips`."""
    return format_table(
        ["corner", "R [m]", "max s_x front", "max s_x rear", "max α front [deg]",
         "max α rear [deg]", "of α_peak (rear)"],
        [[c.name, c.radius_m, c.s_x[0], c.s_x[1], c.alpha_deg[0], c.alpha_deg[1],
          f"{c.alpha_use[1]:.0%}"] for c in corners],
    )  # fmt: skip


def plot(
    rec: LapRecord,
    sim: SimBridge,
    ctrl: ControllerNode,
    controller: str,
    out_dir: Path,
    corners: list[CornerSlips] | None = None,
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
    paths = [p1, p2]
    if corners:
        paths.append(out_dir / f"lap_slips_{controller}.png")
        title = f"{controller} on {sim.track.name}: the largest tire slips per corner"
        plot_corner_slips(corners, title, paths[-1])
    return paths


@dataclass(frozen=True)
class LapBenchSettings(PlotReportSettings):
    controller: str = field(
        default="cilqr", metadata={"choices": CONTROLLER_NAMES}
    )  # tracking controller by name
    laps: int = 3  # measured flying laps (after an out-lap)
    track: str = DEFAULT_TRACK  # circuit name or track file
    rate_hz: float = 50.0  # [Hz] control rate

    def __post_init__(self) -> None:
        check_controller(self.controller)
        if self.laps < 1 or not self.rate_hz > 0:
            raise ValueError(
                f"--laps must be >= 1 and --rate-hz > 0, not {self.laps}, {self.rate_hz}"
            )


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, LapBenchSettings)


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(LapBenchSettings, args)
    wall0 = time.perf_counter()
    rec, lap_times, sim, ctrl = run_laps(st.controller, st.laps, track=st.track, rate_hz=st.rate_hz)
    m = summarize(rec, lap_times, sim)
    m["wall_s"] = time.perf_counter() - wall0
    corners = corner_slips(rec, sim.track, sim.sim.t0 + (lap_times[0] if lap_times else 0.0))
    rows = [[k, v] for k, v in m.items()]  # the corners have their own table
    for c in corners:
        m[f"{c.name}_slip_angle_rear_deg"] = c.alpha_deg[1]
        m[f"{c.name}_slip_ratio_rear"] = c.s_x[1]
    table = format_table(["metric", st.controller], rows)
    print(table)
    slips = corner_table(corners) if corners else ""
    print(slips)
    if sim.sim.done:
        print(f"episode ended early: {sim.sim.status.value} ({sim.sim.reason})")
    if st.json:
        write_json(st.json, m)
    if st.plots:
        for p in plot(rec, sim, ctrl, st.controller, st.plots, corners):
            print(f"wrote {p}")
    if st.doc:
        update_doc_section(
            st.doc,
            f"lap_{st.controller}",
            f"### {st.controller} on "
            f"{st.track}\n\n{table}\n\nThe largest tire slips per corner over the measured "
            f"laps:\n\n{slips}\n\nCommand: `limitrace bench lap "
            f"--controller {st.controller} --laps {st.laps}`",
        )
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
