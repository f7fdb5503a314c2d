"""``limitrace bench spin``: the spin case of S10.3 (Fig. 4c), limit degradation against none.

The failure the paper reproduces from a race: the safety car leaves, and a hard
acceleration command comes at the apex of a high-curvature corner, under high lateral load
and on cold tires; without adaptation the rear lets go and the car spins. Here, on
LocalBus with the fleet's own nodes (sim_bridge, the truth relay, the world model
publishing E_t, the controller tracking a trajectory):

* the circuit's tightest corner (the racing line's largest |κ|); the ego starts ``--lead``
  metres before its apex on the racing line at safety-car pace, ``--pace`` × the line's
  apex speed, on tires at ``--tire-temp`` (the blankets' 80 °C is the fleet's default);
* :class:`RestartReference` publishes the trajectory the controller tracks: the racing line
  ahead at safety-car pace until the car reaches the apex, then the racing line's own
  speeds, made under E0 for warm tires: the hard acceleration command of the restart;
* the world model runs each ``--mechanisms`` entry (``WorldModelServiceSettings.
  degradation``): ``none`` (ρ_a from μ only), ``thermal`` (Thermal-Adapt: ψ(T̄)), ``wm``
  (WM-Enhanced: exp(−λ_wm ε_ego^wm)) and ``synergistic`` (both, eq. supp_adaptive_factor).

Per mechanism: the outcome (the simulator's referee: ``instability`` is a spin, S3.1), the
peak body slip angle β = atan(v_y / v_x), the peak yaw rate, the smallest ρ_a, and the
corner exit: speed and time ``--exit`` metres past the apex. The bars are the issue's: the
car spins without adaptation and does not with the synergistic mechanism (exit 1 if not).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from benchmarks.report import PlotReportSettings, format_table, publish, save_figure
from racing.track import DEFAULT_TRACK
from racing.world_model.online import DEGRADATIONS
from schemas import EpisodeStatus, GroundTruth, Trajectory
from services.runtime import Node
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["RestartReference", "SpinSettings", "add_arguments", "main", "run_case", "tightest"]

FloatArray = npt.NDArray[np.float64]
LABELS = {
    "none": "none",
    "thermal": "Thermal-Adapt",
    "wm": "WM-Enhanced",
    "synergistic": "synergistic",
}


@dataclass(frozen=True)
class SpinSettings(PlotReportSettings):
    track: str = DEFAULT_TRACK  # circuit name or track file
    mechanisms: tuple[str, ...] = field(
        default=DEGRADATIONS, metadata={"choices": DEGRADATIONS}
    )  # limit degradations to run
    pace: float = 0.8  # [-] safety-car pace, a fraction of the racing line's apex speed
    tire_temp_c: float = 30.0  # [°C] cold tires (the plant's grip factor 0.86 at 30 °C)
    lead_m: float = 180.0  # [m] start this far before the apex
    exit_m: float = 200.0  # [m] corner exit: speed and time this far past the apex
    duration_s: float = 14.0  # [s] simulated time per case
    models: str = ""  # world-model bundle (default: the shipped one)

    def __post_init__(self) -> None:
        unknown = [m for m in self.mechanisms if m not in DEGRADATIONS]
        if unknown:
            raise ValueError(f"unknown mechanism {unknown}; known: {', '.join(DEGRADATIONS)}")
        if not 0.2 <= self.pace <= 1.0:
            raise ValueError(f"--pace must be in [0.2, 1], not {self.pace}")
        if not (self.lead_m > 20.0 and self.exit_m > 0.0 and self.duration_s > 1.0):
            raise ValueError("--lead must be > 20 m, --exit > 0 m and --duration > 1 s")


@dataclass(frozen=True)
class Apex:
    """Where the restart happens: the racing line's tightest point."""

    s: float  # [m] track progress of the apex
    radius_m: float  # [m] 1 / |κ| of the racing line there
    v_line: float  # [m/s] the racing line's speed there


def _line(track: Any) -> FloatArray:
    """(N, 9) rows t, x, y, psi, v, a_x, kappa, s, l of the racing line under E0."""
    from racing.control.reference import line_points
    from racing.planning import racing_line
    from racing.vehicle import car_envelope

    return line_points(racing_line(track, car_envelope()))


def tightest(track: Any, line: FloatArray) -> Apex:
    """The apex of the circuit's tightest corner on the racing line ``line`` (N, 9)."""
    i = int(np.argmax(np.abs(line[:, 6])))
    return Apex(
        s=float(line[i, 7]), radius_m=1.0 / abs(float(line[i, 6])), v_line=float(line[i, 4])
    )


def _ahead(s: float, s_ref: float, L: float) -> float:
    """Signed distance [m] from s_ref to s along a closed track of length L, in [−L/2, L/2)."""
    return (s - s_ref + 0.5 * L) % L - 0.5 * L


class RestartReference(Node):
    """The trajectory of the restart (``plan/trajectory`` at ``rate_hz``): the racing line
    ``horizon_m`` ahead of the car, at ``v_pace`` until the car first reaches the apex at
    ``s_apex``, then at the line's own speeds (the hard acceleration command)."""

    name = "restart_reference"

    def __init__(
        self,
        line: FloatArray,
        track_length: float,
        s_apex: float,
        v_pace: float,
        *,
        horizon_m: float = 250.0,
        rate_hz: float = 20.0,
    ) -> None:
        super().__init__()
        self.line, self.L, self.s_apex, self.v_pace = line, track_length, s_apex, v_pace
        step = float(np.median(np.hypot(np.diff(line[:, 1]), np.diff(line[:, 2]))))
        self.n = max(10, int(horizon_m / max(step, 0.1)))
        self.restart_t: float | None = None  # [s] bus time of the restart
        self._truth: GroundTruth | None = None
        self.out = self.publisher("plan/trajectory")
        self.subscribe("sim/ground_truth", self.on_truth)
        self.timer(rate_hz, self.tick)

    def on_truth(self, g: GroundTruth) -> None:
        self._truth = g
        if self.restart_t is None and -1.0 <= _ahead(g.ego.s, self.s_apex, self.L) <= 20.0:
            self.restart_t = g.header.stamp

    def tick(self) -> None:
        g, P = self._truth, self.line
        if g is None:
            return
        j = int(np.argmin(np.hypot(P[:, 1] - g.ego.x, P[:, 2] - g.ego.y)))
        pts = P[(j + np.arange(self.n)) % len(P)].copy()
        v = pts[:, 4] if self.restart_t is not None else np.minimum(pts[:, 4], self.v_pace)
        seg = np.maximum(np.hypot(np.diff(pts[:, 1]), np.diff(pts[:, 2])), 1e-3)
        vm = np.maximum(v, 0.5)
        pts[:, 0] = np.concatenate(([0.0], np.cumsum(seg / (0.5 * (vm[1:] + vm[:-1])))))
        pts[:, 4] = v
        pts[:, 5] = np.concatenate((np.diff(v * v) / (2.0 * seg), [0.0]))
        self.out.put(Trajectory(points=pts, planner="restart"), stamp=self.now())


def run_case(mechanism: str, st: SpinSettings) -> dict[str, Any]:
    """One restart with the world model's ``mechanism``: the summary row and its series
    (``t`` since the restart [s], ``beta_deg``, ``r``, ``vx``, ``rho_a`` at each truth / E_t)."""
    from racing.control import ControlLoopSettings
    from racing.sim import Scenario
    from racing.track import load_track
    from services.harness.stack import Stack, Tape, TruthRelay
    from services.nodes.controller import ControllerNode, ControllerSettings
    from services.nodes.sim_bridge import SimBridge, SimBridgeSettings
    from services.nodes.world_model.node import WorldModelNode, WorldModelServiceSettings

    track = load_track(st.track)
    line = _line(track)
    corner = tightest(track, line)
    v_pace = st.pace * corner.v_line
    sim = SimBridge(
        SimBridgeSettings(track=st.track, mode="idle", point_clouds=False, truth_hz=100.0)
    )
    ref = RestartReference(line, track.L, corner.s, v_pace)
    tape = Tape(["sim/ground_truth", "wm/envelope"])
    nodes = [
        TruthRelay(),
        WorldModelNode(
            WorldModelServiceSettings(models=st.models, http_port=0, degradation=mechanism),  # type: ignore[arg-type]
            track=track,
        ),
        ref,
        ControllerNode(
            ControllerSettings(reference="trajectory", state_source="ground_truth"),
            ControlLoopSettings(),
        ),
        tape,
    ]
    run = Stack(sim, *nodes, seed=0)
    run.run(until=lambda: False, max_s=0.5, step_s=0.1)  # every node started
    i0 = int(np.argmin(np.abs([_ahead(s, corner.s - st.lead_m, track.L) for s in line[:, 7]])))
    sim.start(
        Scenario(
            seed=0,
            track=track.name,
            kind="practice",
            s0=float(line[i0, 7]),
            l0=float(line[i0, 8]),
            v0=v_pace,
            mu=1.0,
            tire_temp_c=st.tire_temp_c,
            horizon_s=math.inf,
        )
    )
    t_start = sim.sim.t
    run.run(
        until=lambda: sim.sim.done or sim.sim.episode_t >= st.duration_s, max_s=st.duration_s + 1
    )
    truth = [g for g in tape.of("sim/ground_truth") if g.header.stamp > t_start]
    env = [e for e in tape.of("wm/envelope") if e.header.stamp > t_start]
    t_go = ref.restart_t if ref.restart_t is not None else math.nan
    t = np.array([g.header.stamp for g in truth]) - t_go
    beta = np.degrees([math.atan2(g.ego.vy, max(g.ego.vx, 1.0)) for g in truth])
    r = np.array([g.ego.r for g in truth])
    vx = np.array([g.ego.vx for g in truth])
    past = np.array([_ahead(g.ego.s, corner.s, track.L) for g in truth])
    after = t >= 0.0
    k_beta = int(np.argmax(np.abs(beta))) if beta.size else 0
    out = np.flatnonzero(after & (past >= st.exit_m))
    status = sim.sim.status
    return {
        "mechanism": mechanism,
        "status": status.value,
        "spin": status == EpisodeStatus.instability,
        "reason": sim.sim.reason,
        "peak_beta_deg": float(beta[k_beta]) if beta.size else math.nan,
        "peak_yaw_rate": float(np.max(np.abs(r))) if r.size else math.nan,
        # E_t as the restart came, and its least after (the first second of an episode,
        # while the world model's history fills, is no part of the case)
        "rho_a_restart": next((e.rho_a for e in reversed(env) if e.header.stamp <= t_go), math.nan),
        "rho_a_min": min((e.rho_a for e in env if e.header.stamp >= t_go), default=math.nan),
        "exit_v_mps": float(vx[out[0]]) if out.size else math.nan,
        "exit_t_s": float(t[out[0]]) if out.size else math.nan,
        "restarted": ref.restart_t is not None,
        "corner": corner,
        "v_pace": v_pace,
        "series": {
            "t": t,
            "beta_deg": beta,
            "r": r,
            "vx": vx,
            "env_t": np.array([e.header.stamp for e in env]) - t_go,
            "rho_a": np.array([e.rho_a for e in env]),
        },
    }


def _outcome(row: dict[str, Any]) -> str:
    """``spin``, ``no spin`` (the case ran its time), or the referee's other verdict."""
    if row["spin"]:
        return "spin"
    return "no spin" if row["status"] == EpisodeStatus.running.value else row["status"]


def _plot(path: Any, rows: list[dict[str, Any]], st: SpinSettings) -> None:
    """β, v_x and ρ_a against the time since the restart, one line per mechanism."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for row in rows:
        s = row["series"]
        label = f"{LABELS[row['mechanism']]} ({_outcome(row)})"
        axes[0].plot(s["t"], s["beta_deg"], label=label)
        axes[1].plot(s["t"], s["vx"], label=label)
        axes[2].step(s["env_t"], s["rho_a"], where="post", label=label)
    axes[0].set_ylabel("body slip angle β [deg]")
    axes[0].set_ylim(-30.0, 10.0)
    axes[1].set_ylabel("v_x [m/s]")
    axes[2].set_ylabel("ρ_a [-]")
    for ax in axes:
        ax.set_xlabel("time since the restart at the apex [s]")
        ax.axvline(0.0, color="k", lw=0.6)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"spin case on {st.track}: restart at the tightest apex, {st.tire_temp_c:.0f} °C tires, "
        f"pace {st.pace:.2f} of the apex speed",
        fontsize=10,
    )
    save_figure(fig, path)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, SpinSettings)


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(SpinSettings, args)
    rows = []
    for m in st.mechanisms:
        rows.append(run_case(m, st))
        print(f"{LABELS[m]}: {rows[-1]['status']}, peak β {rows[-1]['peak_beta_deg']:.2f}°")
    corner = rows[0]["corner"]
    headers = [
        "mechanism", "outcome", "peak β [deg]", "peak yaw rate [rad/s]", "ρ_a at the restart",
        "least ρ_a after", f"v at apex + {st.exit_m:.0f} m [m/s]", "time to it [s]",
    ]  # fmt: skip
    keys = ("peak_beta_deg", "peak_yaw_rate", "rho_a_restart", "rho_a_min", "exit_v_mps")
    table = format_table(
        headers,
        [[LABELS[r["mechanism"]], _outcome(r), *(r[k] for k in keys), r["exit_t_s"]] for r in rows],
    )
    text = (
        f"Restart at the apex of {st.track}'s tightest corner (s = {corner.s:.0f} m, "
        f"R = {corner.radius_m:.0f} m, racing-line speed {corner.v_line:.1f} m/s) from "
        f"safety-car pace {rows[0]['v_pace']:.1f} m/s on {st.tire_temp_c:.0f} °C tires; "
        f"command: `limitrace bench spin --pace {st.pace} --tire-temp-c {st.tire_temp_c}`.\n\n"
        f"{table}"
    )
    metrics = {
        f"{r['mechanism']}_{k}": float(r[k]) for r in rows for k in ("spin", *keys, "exit_t_s")
    }
    publish(st, "spin", text, metrics, figures={"spin.png": lambda p: _plot(p, rows, st)})
    by = {r["mechanism"]: r for r in rows}
    missed = []
    if "none" in by and not by["none"]["spin"]:
        missed.append("without adaptation the car does not spin")
    if "synergistic" in by and by["synergistic"]["spin"]:
        missed.append("with the synergistic mechanism the car spins")
    for r in rows:
        if not r["restarted"]:
            missed.append(f"{r['mechanism']}: the car never reached the apex")
    for m in missed:
        print(f"missed: {m}")
    return 1 if missed else 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
