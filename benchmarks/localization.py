"""``limitrace bench localization``: the localizer on laps at the limit (S2.1–S2.4).

On LocalBus: the sim_bridge in free practice with the simulator's realistic sensor noise and
latencies, the controller driving the racing line, and the localizer. The estimate is
compared with the simulator's ground truth at every IMU sample: lateral and longitudinal
position error (in the true car's frame), velocity, yaw. Then, each run on its own:

* **delay sensitivity** (like Fig. S3): GNSS, GNSS heading and LiDAR pose delivered an extra
  0–200 ms late; the error distribution must not change;
* **robustness**: GNSS multipath jumps of 5, 10 and 20 m, a 2 s GNSS outage, a LiDAR-pose
  dropout: the error stays bounded and the filter does not diverge.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from benchmarks.report import (
    PlotReportSettings,
    format_table,
    progress_bar,
    update_doc_section,
    write_json,
)
from racing.control.registry import CONTROLLER_NAMES, check_controller
from racing.geometry import wrap_angle
from racing.track import DEFAULT_TRACK
from schemas import (
    EgoState,
    GroundTruth,
    Residuals,
    SensorFault,
    SimCommand,
)
from services.runtime.settings import add_settings_args, settings_from_args

if TYPE_CHECKING:
    from racing.estimation import LocalizerSettings
    from services.harness.stack import Tape

__all__ = [
    "LocalizationBenchSettings",
    "Run",
    "add_arguments",
    "errors",
    "main",
    "run",
    "summarize",
]

DELAYS_MS = (0, 50, 100, 150, 200)
DELAYED = ("gnss", "gnss_heading", "lidar_pose")


@dataclass
class Run:
    """What one run keeps: estimate and truth as arrays (rows per sample)."""

    name: str
    ego: list[tuple[float, ...]] = field(default_factory=list)  # t, x, y, psi, vx, vy, valid
    truth: list[tuple[float, ...]] = field(default_factory=list)  # t, x, y, psi, vx, vy, s
    residuals: list[tuple[str, float, float, float, bool]] = field(default_factory=list)
    update_ms: list[float] = field(default_factory=list)
    lap_times: list[float] = field(default_factory=list)
    sensors: list[tuple[str, Any]] = field(default_factory=list)  # the localizer's inputs
    t0: float = 0.0  # [s] episode start (sim time)
    status: str = ""
    discarded_late: int = 0


SENSOR_TOPICS = (
    "sensors/imu",
    "sensors/gnss",
    "sensors/gnss_heading",
    "sensors/lidar_pose",
    "sensors/wheels",
    "sensors/optical_speed",
)


def _probe(out: Run, *, record: bool) -> Tape:
    """A tape that fills ``out``: estimates, truth, residuals (and the sensors if ``record``)."""
    from services.harness.stack import Tape

    def on_ego(m: EgoState) -> None:
        out.ego.append((m.header.stamp, m.x, m.y, m.psi, m.vx, m.vy, float(m.valid)))

    def on_truth(m: GroundTruth) -> None:
        e = m.ego
        out.truth.append((m.header.stamp, e.x, e.y, e.psi, e.vx, e.vy, e.s))

    def on_residuals(m: Residuals) -> None:
        for c in m.channels:
            mag = float(np.max(np.abs(c.innovation))) if len(c.innovation) else 0.0
            w = float(np.min(c.huber_weight)) if len(c.huber_weight) else 1.0
            out.residuals.append((c.name, c.t_meas, mag, w, c.accepted))
        out.discarded_late = m.discarded_late

    on: dict[str, Any] = {
        "state/ego": on_ego,
        "sim/ground_truth": on_truth,
        "state/residuals": on_residuals,
    }
    if record:
        for name in SENSOR_TOPICS:
            on[name] = lambda m, name=name: out.sensors.append((name, m))
    return Tape(on=on)


def run(
    name: str,
    *,
    track: str = DEFAULT_TRACK,
    duration_s: float | None = None,
    laps: int = 1,
    faults: tuple[SensorFault, ...] = (),
    state_source: str = "estimate",
    controller: str = "cilqr",
    settings: LocalizerSettings | None = None,
    record: bool = False,
) -> Run:
    """One run on LocalBus: an out-lap plus ``laps`` laps, or ``duration_s`` seconds.
    ``record`` keeps the localizer's input messages (for :func:`replay_timing`)."""
    from racing.control import ControlLoopSettings
    from racing.estimation import LocalizerSettings
    from services.harness.stack import Stack
    from services.nodes.controller import ControllerNode, ControllerSettings
    from services.nodes.localizer import LocalizerNode, LocalizerServiceSettings
    from services.nodes.sim_bridge import SimBridgeSettings

    out = Run(name)
    stack = Stack(
        SimBridgeSettings(track=track, mode="idle", point_clouds=False, truth_hz=200.0),
        LocalizerNode(LocalizerServiceSettings(), settings or LocalizerSettings()),
        ControllerNode(
            ControllerSettings(reference="raceline", state_source=state_source),  # type: ignore[arg-type]
            ControlLoopSettings(controller=controller),
        ),
        tape=_probe(out, record=record),
    )
    sim, loc = stack.sim, stack.node(LocalizerNode)
    stack.control(SimCommand.practice, track=track)
    for f in faults:
        stack.control(SimCommand.inject_fault, fault=f)
    out.t0 = sim.sim.t0
    limit = duration_s if duration_s is not None else 400.0
    stack.run(
        until=lambda: sim.sim.done or (duration_s is None and len(sim.sim.laps) >= laps + 1),
        max_s=out.t0 + limit,
        step_s=1.0,
    )
    out.lap_times = list(sim.sim.laps)
    out.status = sim.sim.status.value
    out.update_ms = list(loc.update_ms)
    return out


def replay_timing(r: Run, settings: LocalizerSettings | None = None) -> np.ndarray:
    """The filter's time per IMU sample [ms], replaying the recorded inputs of ``r`` into
    a fresh localizer in this process alone (no simulator or controller beside it)."""
    from racing.estimation import Localizer

    loc = Localizer(settings)
    handlers = {
        "sensors/gnss": loc.on_gnss,
        "sensors/gnss_heading": loc.on_gnss_heading,
        "sensors/lidar_pose": loc.on_lidar_pose,
        "sensors/wheels": loc.on_wheels,
        "sensors/optical_speed": loc.on_optical,
    }
    out = []
    for name, msg in r.sensors:
        if name == "sensors/imu":
            t0 = time.perf_counter()
            loc.on_imu(msg)
            out.append((time.perf_counter() - t0) * 1e3)
        else:
            handlers[name](msg)
    return np.asarray(out)


def errors(r: Run) -> dict[str, np.ndarray]:
    """Estimate minus truth at common stamps: e_lat, e_lon [m] in the true car frame,
    e_v [m/s] (norm of the body-velocity error), e_vx, e_vy, e_yaw [rad]; plus t, s."""
    ego = np.asarray(r.ego, dtype=float).reshape(-1, 7)
    tru = np.asarray(r.truth, dtype=float).reshape(-1, 7)
    ego = ego[ego[:, 6] > 0.5]
    idx = np.searchsorted(tru[:, 0], ego[:, 0])
    idx = np.clip(idx, 0, len(tru) - 1)
    ok = np.abs(tru[idx, 0] - ego[:, 0]) < 1e-6
    e, g = ego[ok], tru[idx[ok]]
    dx, dy = e[:, 1] - g[:, 1], e[:, 2] - g[:, 2]
    c, s = np.cos(g[:, 3]), np.sin(g[:, 3])
    e_yaw = wrap_angle(e[:, 3] - g[:, 3])
    e_vx, e_vy = e[:, 4] - g[:, 4], e[:, 5] - g[:, 5]
    return {
        "t": g[:, 0] - r.t0,
        "s": g[:, 6],
        "v": g[:, 4],
        "e_lon": c * dx + s * dy,
        "e_lat": -s * dx + c * dy,
        "e_vx": e_vx,
        "e_vy": e_vy,
        "e_v": np.hypot(e_vx, e_vy),
        "e_yaw": e_yaw,
    }


def _window(r: Run, err: dict[str, np.ndarray], flying: bool) -> np.ndarray:
    if flying and r.lap_times:
        return err["t"] >= r.lap_times[0]
    return err["t"] >= 1.0  # allow the filter its first second to converge


def summarize(r: Run, *, flying: bool = True) -> dict[str, float]:
    """The flat metrics of a run (the flying laps, or all but the first second)."""
    err = errors(r)
    k = _window(r, err, flying)
    if not k.any():
        raise RuntimeError(f"{r.name}: no estimate to compare (status {r.status})")
    a = {n: np.abs(v[k]) for n, v in err.items()}
    live = np.asarray(r.update_ms)
    upd = replay_timing(r) if r.sensors else live
    rej = [x for x in r.residuals if not x[4]]
    return {
        "e_lat_max_m": float(a["e_lat"].max()),
        "e_lat_p95_m": float(np.percentile(a["e_lat"], 95)),
        "e_lat_rms_m": float(np.sqrt(np.mean(a["e_lat"] ** 2))),
        "e_lon_max_m": float(a["e_lon"].max()),
        "e_lon_p95_m": float(np.percentile(a["e_lon"], 95)),
        "e_v_max_mps": float(a["e_v"].max()),
        "e_v_median_mps": float(np.median(a["e_v"])),
        "e_yaw_max_rad": float(a["e_yaw"].max()),
        "e_yaw_p95_rad": float(np.percentile(a["e_yaw"], 95)),
        "v_max_mps": float(err["v"][k].max()),
        "update_p50_ms": float(np.percentile(upd, 50)) if upd.size else math.nan,
        "update_p95_ms": float(np.percentile(upd, 95)) if upd.size else math.nan,
        "update_max_ms": float(upd.max()) if upd.size else math.nan,
        "live_update_p95_ms": float(np.percentile(live, 95)) if live.size else math.nan,
        "rejected": float(len(rej)),
        "discarded_late": float(r.discarded_late),
        "samples": float(k.sum()),
        "out_lap_s": float(r.lap_times[0]) if r.lap_times else math.nan,
        "lap_time_s": float(np.mean(r.lap_times[1:])) if len(r.lap_times) > 1 else math.nan,
        "crashed": float(r.status not in ("running", "")),
    }


# ---- scenarios -----------------------------------------------------------------------------
def _robustness() -> dict[str, tuple[SensorFault, ...]]:
    jumps = tuple(
        SensorFault(
            sensor="gnss", kind="outlier", start=t0, duration=5.0, magnitude=m, probability=0.3
        )
        for t0, m in ((10.0, 5.0), (20.0, 10.0), (30.0, 20.0))
    )
    outage = tuple(
        SensorFault(sensor=s, kind="dropout", start=15.0, duration=2.0)
        for s in ("gnss", "gnss_heading")
    )
    lidar = (SensorFault(sensor="lidar_pose", kind="dropout", start=10.0, duration=25.0),)
    return {"gnss_multipath_5_20m": jumps, "gnss_outage_2s": outage, "lidar_pose_dropout": lidar}


def _delay(ms: int) -> tuple[SensorFault, ...]:
    if ms == 0:
        return ()
    return tuple(SensorFault(sensor=s, kind="delay", magnitude=ms / 1e3) for s in DELAYED)


def _job(kw: dict[str, Any]) -> Run:
    return run(**kw)


def plot(nominal: Run, delays: dict[int, Run], robust: dict[str, Run], out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    err = errors(nominal)
    k = _window(nominal, err, True)
    if nominal.lap_times[1:]:
        k &= err["t"] < nominal.lap_times[0] + nominal.lap_times[1]
    fig, axs = plt.subplots(4, 1, figsize=(11, 8.5), sharex=True)
    rows = [
        ("e_lat", "lateral [m]"),
        ("e_lon", "longitudinal [m]"),
        ("e_v", "|velocity| [m/s]"),
        ("e_yaw", "yaw [rad]"),
    ]
    for ax, (key, label) in zip(axs, rows, strict=True):
        ax.plot(err["s"][k], err[key][k], lw=0.8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("s [m]")
    axs[0].set_title("Estimation error along a flying lap at the limit (cf. Fig. S4)")
    p1 = out_dir / "localization_residuals.png"
    fig.tight_layout()
    fig.savefig(p1, dpi=110)
    plt.close(fig)

    fig, axs = plt.subplots(1, 2, figsize=(11, 4))
    ape, lat = [], []
    for r in delays.values():
        e = errors(r)
        kk = _window(r, e, False)
        ape.append(np.hypot(e["e_lat"][kk], e["e_lon"][kk]))
        lat.append(np.abs(e["e_lat"][kk]))
    labels = [str(ms) for ms in delays]
    axs[0].boxplot(ape, tick_labels=labels, showfliers=False)
    axs[0].set_title("absolute position error")
    axs[1].boxplot(lat, tick_labels=labels, showfliers=False)
    axs[1].set_title("lateral error")
    for ax in axs:
        ax.set_xlabel("extra GNSS / LiDAR delay [ms]")
        ax.set_ylabel("[m]")
        ax.grid(alpha=0.3)
    fig.suptitle("Delay sensitivity (cf. Fig. S3)")
    p2 = out_dir / "localization_delays.png"
    fig.tight_layout()
    fig.savefig(p2, dpi=110)
    plt.close(fig)

    fig, axs = plt.subplots(len(robust), 1, figsize=(11, 2.6 * len(robust)), sharex=True)
    for ax, (name, r) in zip(np.atleast_1d(axs), robust.items(), strict=True):
        e = errors(r)
        ax.plot(e["t"], np.hypot(e["e_lat"], e["e_lon"]), lw=0.8, label="position")
        ax.plot(e["t"], e["e_v"], lw=0.8, label="velocity [m/s]")
        for f in _robustness()[name]:
            ax.axvspan(f.start, f.start + f.duration, color="orange", alpha=0.15)
        ax.set_title(name)
        ax.set_ylabel("error [m]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right")
    np.atleast_1d(axs)[-1].set_xlabel("t [s]")
    p3 = out_dir / "localization_robustness.png"
    fig.tight_layout()
    fig.savefig(p3, dpi=110)
    plt.close(fig)
    return [p1, p2, p3]


#: what the controller drives on; with ``estimate`` the localizer closes the loop
StateSource = Literal["estimate", "ground_truth"]


@dataclass(frozen=True)
class LocalizationBenchSettings(PlotReportSettings):
    track: str = DEFAULT_TRACK  # circuit name or track file
    laps: int = 1  # measured flying laps (after an out-lap)
    state_source: StateSource = "estimate"  # what the controller drives on (estimate: localizer)
    controller: str = field(
        default="cilqr", metadata={"choices": CONTROLLER_NAMES}
    )  # tracking controller by name
    duration_s: float = 40.0  # [s] each delay/fault run
    quick: bool = False  # the nominal laps only
    workers: int = 2  # processes for the delay/fault runs

    def __post_init__(self) -> None:
        check_controller(self.controller)
        if self.laps < 1 or not self.duration_s > 0:
            raise ValueError(
                f"--laps must be >= 1 and --duration-s > 0, not {self.laps}, {self.duration_s}"
            )


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, LocalizationBenchSettings)


def _progress(done: int, total: int, name: str) -> None:
    progress_bar(done, total, f"{done}/{total} {name:<24}")
    if done == total:
        print()


def main(args: argparse.Namespace, progress: Callable[[int, int, str], None] = _progress) -> int:
    st = settings_from_args(LocalizationBenchSettings, args)
    wall0 = time.perf_counter()
    common: dict[str, Any] = {
        "track": st.track,
        "state_source": st.state_source,
        "controller": st.controller,
    }
    jobs: dict[str, dict[str, Any]] = {}
    if not st.quick:
        for ms in DELAYS_MS:
            jobs[f"delay_{ms}ms"] = {"faults": _delay(ms)}
        for name, faults in _robustness().items():
            jobs[name] = {"faults": faults}
    total = len(jobs) + 1
    progress(0, total, "nominal laps")
    # the nominal run alone, so that its update times are not shared with another run
    nominal = run("nominal", laps=st.laps, record=True, **common)
    progress(1, total, "nominal laps")
    runs: dict[str, Run] = {}
    if jobs:
        with ProcessPoolExecutor(max_workers=max(1, st.workers)) as pool:
            futs = {
                name: pool.submit(_job, {"name": name, "duration_s": st.duration_s, **common, **kw})
                for name, kw in jobs.items()
            }
            for i, (name, fut) in enumerate(futs.items(), start=2):
                runs[name] = fut.result()
                progress(i, total, name)
    nominal_m = summarize(nominal)
    m = dict(nominal_m)
    nominal_table = format_table(["metric", "nominal"], [[k, v] for k, v in nominal_m.items()])
    print(nominal_table)
    extra_rows = []
    for name, r in runs.items():
        s = summarize(r, flying=False)
        extra_rows.append(
            [
                name,
                s["e_lat_max_m"],
                s["e_lon_max_m"],
                s["e_v_max_mps"],
                s["e_yaw_max_rad"],
                s["rejected"],
                s["crashed"],
            ]
        )
        for key in ("e_lat_max_m", "e_lon_max_m", "e_v_max_mps", "e_yaw_max_rad"):
            m[f"{name}_{key}"] = s[key]
    head = [
        "run",
        "e_lat_max [m]",
        "e_lon_max [m]",
        "e_v_max [m/s]",
        "e_yaw_max [rad]",
        "rejected",
        "crashed",
    ]
    extra = format_table(head, extra_rows) if extra_rows else ""
    if extra:
        print(extra)
    m["wall_s"] = time.perf_counter() - wall0
    if st.json:
        write_json(st.json, m)
    if st.plots and runs:
        delays = {ms: runs[f"delay_{ms}ms"] for ms in DELAYS_MS}
        robust = {n: runs[n] for n in _robustness()}
        for p in plot(nominal, delays, robust, st.plots):
            print(f"wrote {p}")
    if st.doc:
        update_doc_section(
            st.doc,
            "localization",
            f"{nominal_table}\n\n{extra}\n\nCommand: `limitrace bench localization --laps "
            f"{st.laps} --state-source {st.state_source}`",
        )
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
