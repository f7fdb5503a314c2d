"""``limitrace bench faults``: the safety reaction of the real fleet (S9; issue: safety).

The real fleet — ``sim_bridge`` (free practice on Yas North), ``localizer``, ``controller``
and ``safety_monitor``, each its own process — talks through a Zenoh router embedded in
this process. For each fault the fleet is started afresh, the car is brought to speed in
Normal, and the fault is injected: a sensor fault through ``sim/control``, a service
killed with SIGKILL, or a flood of garbage payloads on a sensor topic. The bench records
``safety/mode``, ``sim/ground_truth`` and ``sim/episode`` and reports, per fault:

* the expected and the observed mode (the most conservative one reached),
* the detection time: from the first missing sample's arrival (the fault's start plus the
  sensor's latency; the kill or the flood itself) to the first ``safety/mode`` at the
  expected level,
* the time from the Emergency stop to standstill (|v| < 0.5 m/s),
* whether the car stayed inside the track (|l| within the track widths, no boundary end).

Then ``--clean`` scenarios run with no fault and count false Degradation or Emergency
stops after start-up.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import ReportSettings, format_table, update_doc_section, write_json
from schemas import (
    Episode,
    GroundTruth,
    Mode,
    SafetyMode,
    SensorFault,
    SimCommand,
    SimControlReply,
    SimControlRequest,
    TrackGeometry,
    TrackRequest,
    decode,
    encode,
    key,
    topic,
)
from services.fleet.observe import wait_until
from services.harness.processes import PRACTICE, ProcessFleet
from services.runtime import ZenohSettings, zenoh_config
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["FAULTS", "FaultCase", "FaultsBenchSettings", "add_arguments", "main"]

N, D, E = Mode.normal, Mode.degradation, Mode.emergency_stop
SENSOR_LATENCY = {"gnss": 0.06, "gnss_heading": 0.06, "lidar_pose": 0.1}  # [s] sim settings
PLANNER = "planner"


@dataclass(frozen=True)
class FaultCase:
    """One row of the suite: what is done and which modes are acceptable."""

    name: str
    expected: tuple[Mode, ...]  # acceptable observed modes (most conservative reached)
    faults: tuple[SensorFault, ...] = ()  # through sim/control (start = injection time)
    kill: str | None = None  # service killed with SIGKILL
    flood: str | None = None  # topic flooded with garbage payloads

    @property
    def detect_level(self) -> Mode:
        return min(self.expected)


def _f(sensor: str, kind: str = "dropout", magnitude: float = 0.0, probability: float = 1.0):  # type: ignore[no-untyped-def]
    return SensorFault(sensor=sensor, kind=kind, magnitude=magnitude, probability=probability)  # type: ignore[arg-type]


FAULTS = (
    FaultCase("imu_dropout", (E,), (_f("imu"),)),
    FaultCase("gnss_and_lidar_dropout", (E,), (_f("gnss"), _f("gnss_heading"), _f("lidar_pose"))),
    FaultCase("gnss_dropout_alone", (N, D), (_f("gnss"), _f("gnss_heading"))),
    FaultCase("wheel_speed_dropout", (E,), (_f("wheels"),)),
    FaultCase("optical_speed_dropout", (D,), (_f("optical_speed"),)),
    FaultCase("optical_speed_bias_3mps", (E,), (_f("optical_speed", "bias", 3.0),)),
    FaultCase("gnss_jump_10m", (N, D), (_f("gnss", "outlier", 10.0, 1.0),)),
    FaultCase("localizer_killed", (E,), kill="localizer"),
    FaultCase("controller_killed", (E,), kill="controller"),
    FaultCase("planner_killed", (D,), kill=PLANNER),
    FaultCase("garbage_flood_imu", (N,), flood="sensors/imu"),
)


@dataclass
class Observation:
    """What the bench saw of one run (sim time throughout)."""

    modes: list[SafetyMode] = field(default_factory=list)
    truth: list[GroundTruth] = field(default_factory=list)
    episodes: list[Episode] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def mode_now(self) -> SafetyMode | None:
        with self.lock:
            return self.modes[-1] if self.modes else None

    def t_now(self) -> float:
        with self.lock:
            return self.truth[-1].header.stamp if self.truth else 0.0

    def speed(self) -> float:
        with self.lock:
            return self.truth[-1].ego.vx if self.truth else 0.0


class _Fleet:
    """The safety chain with the planner and the world model, as compose runs them, around
    an embedded router."""

    def __init__(self, port: int, token: str, log_dir: Path) -> None:
        import zenoh

        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.router = zenoh.open(
            zenoh_config(ZenohSettings(mode="router", listen=(self.endpoint,)))
        )
        self.session = zenoh.open(zenoh_config(ZenohSettings(connect=(self.endpoint,))))
        self.obs = Observation()
        self.subs = [
            self.session.declare_subscriber(key(name), self._sink(name, sink))
            for name, sink in (
                ("safety/mode", self.obs.modes),
                ("sim/ground_truth", self.obs.truth),
                ("sim/episode", self.obs.episodes),
            )
        ]
        # compose's commands, with what this bench needs on top: the car in free practice,
        # raceline-free trajectories from the planner, an HTTP port nobody else holds
        self.fleet = ProcessFleet(
            {
                "sim_bridge": PRACTICE,
                "localizer": [],
                "controller": [],
                "safety_monitor": [],
                "world_model": ["--http-port", "0"],  # the planner's futures
                PLANNER: [],
            },
            router_endpoint=self.endpoint,
            log_dir=log_dir,
            env={**os.environ, "LIMITRACE_TOKEN": token},
        )
        self.procs = self.fleet.procs

    def _sink(self, name: str, sink: list[Any]) -> Callable[[Any], None]:
        cls = topic(name).message

        def cb(sample: Any) -> None:
            try:
                msg = decode(bytes(sample.payload.to_bytes()), cls)
            except Exception:  # the flood's garbage on other topics is not ours to read
                return
            with self.obs.lock:
                sink.append(msg)

        return cb

    def query(self, name: str, req: Any, timeout: float = 5.0) -> Any:
        for reply in self.session.get(key(name), payload=encode(req), timeout=timeout):
            if reply.ok is not None:
                return decode(bytes(reply.ok.payload.to_bytes()), topic(name).reply)
        return None

    def stop(self) -> None:
        self.fleet.stop()
        for s in self.subs:
            s.undeclare()
        self.session.close()
        self.router.close()


def _ready(fleet: _Fleet, v_min: float) -> bool:
    """The car at speed, the mode Normal."""
    m = fleet.obs.mode_now()
    return m is not None and m.mode == N and fleet.obs.speed() > v_min


def _edge_margin(obs: Observation, geo: TrackGeometry | None, t0: float) -> float:
    """The smallest distance [m] of the car's centre to a track edge after ``t0`` (negative:
    outside); −inf if the episode ended at the boundary."""
    with obs.lock:
        truth = [g for g in obs.truth if g.header.stamp >= t0]
        ended = any(e.status.value == "boundary" for e in obs.episodes if e.header.stamp >= t0)
    if ended:
        return -math.inf
    if geo is None or not truth:
        return math.nan
    s = np.array([g.ego.s for g in truth])
    l = np.array([g.ego.l for g in truth])  # noqa: E741
    wl = np.interp(s, geo.s, geo.w_left)
    wr = np.interp(s, geo.s, geo.w_right)
    return float(np.min(np.minimum(wl - l, l + wr)))


def _flood(fleet: _Fleet, name: str, n: int = 2000) -> None:
    pub = fleet.session.declare_publisher(key(name))
    rng = np.random.default_rng(0)
    for i in range(n):
        pub.put(rng.bytes(int(rng.integers(1, 200))) if i % 2 else b"\x00garbage")
    pub.undeclare()


def run_case(
    case: FaultCase, *, port: int, settle_s: float, observe_s: float, v_min: float, log_dir: Path
) -> dict[str, Any]:
    """One fault on a fresh fleet; the row of the table."""
    fleet = _Fleet(port, token="bench-faults", log_dir=log_dir / case.name)
    row: dict[str, Any] = {"fault": case.name, "expected": "/".join(m.name for m in case.expected)}
    try:
        if not wait_until(lambda: fleet.query("sim/track", TrackRequest(), 1.0) is not None, 60):
            raise RuntimeError(
                f"the sim_bridge did not answer sim/track\n{fleet.fleet.log_tails()}"
            )
        geo = fleet.query("sim/track", TrackRequest())
        if not wait_until(lambda: _ready(fleet, v_min), 60):
            raise RuntimeError(
                f"the car did not reach {v_min} m/s in Normal: {fleet.obs.mode_now()}, "
                f"v = {fleet.obs.speed():.1f} m/s\n{fleet.fleet.log_tails()}"
            )
        time.sleep(settle_s)
        t_inject = fleet.obs.t_now()
        ep = fleet.obs.episodes[-1] if fleet.obs.episodes else None
        t_ep = ep.t + (t_inject - ep.header.stamp) if ep is not None else 0.0
        latency = 0.0
        for f in case.faults:
            fault = f.model_copy(update={"start": t_ep + 0.05, "duration": 1e6})
            reply = fleet.query(
                "sim/control", SimControlRequest(command=SimCommand.inject_fault, fault=fault)
            )
            if not isinstance(reply, SimControlReply) or not reply.ok:
                raise RuntimeError(f"fault injection failed: {reply}")
            latency = max(
                latency, SENSOR_LATENCY.get(f.sensor, 0.0) if f.kind == "dropout" else 0.0
            )
        t_fault = t_inject + (0.05 if case.faults else 0.0) + latency
        if case.kill:
            fleet.procs[case.kill].send_signal(signal.SIGKILL)
        if case.flood:
            _flood(fleet, case.flood)
        deadline = time.monotonic() + observe_s
        while time.monotonic() < deadline:
            m = fleet.obs.mode_now()
            if m is not None and m.mode == E and fleet.obs.speed() < 0.5:
                time.sleep(1.0)
                break
            time.sleep(0.1)
        with fleet.obs.lock:
            after = [m for m in fleet.obs.modes if m.header.stamp >= t_inject]
            truth = [g for g in fleet.obs.truth if g.header.stamp >= t_inject]
        observed = max((m.mode for m in after), default=N)
        hit = next((m for m in after if m.mode >= case.detect_level and m.mode > N), None)
        estop = next((m for m in after if m.mode == E), None)
        stand = None
        if estop is not None:
            stand = next(
                (g for g in truth if g.header.stamp >= estop.header.stamp and abs(g.ego.vx) < 0.5),
                None,
            )
        row |= {
            "observed": Mode(observed).name,
            "passed": Mode(observed) in case.expected,
            "detect_ms": (hit.header.stamp - t_fault) * 1e3
            if hit is not None and case.detect_level > N
            else math.nan,
            "standstill_s": stand.header.stamp - estop.header.stamp
            if stand is not None and estop is not None
            else math.nan,
            "edge_margin_m": _edge_margin(fleet.obs, geo, t_inject),
            "reasons": "; ".join((hit or (after[-1] if after else None)).reasons[:2])
            if after
            else "",  # type: ignore[union-attr]
        }
        row["inside_track"] = bool(row["edge_margin_m"] >= 0.0)
        if estop is not None and stand is None:
            row["passed"] = False  # every Emergency stop must end at standstill
    finally:
        fleet.stop()
    return row


def run_clean(
    n: int, *, port: int, duration_s: float, log_dir: Path, v_min: float
) -> dict[str, Any]:
    """``n`` fault-free practice runs: any Degradation or Emergency stop after start-up is
    a false alarm."""
    false_alarms, details = 0, []
    for k in range(n):
        fleet = _Fleet(port, token="bench-faults", log_dir=log_dir / f"clean_{k}")
        try:
            if not wait_until(lambda f=fleet: _ready(f, v_min), 60):  # type: ignore[misc]
                raise RuntimeError("the car did not reach speed in Normal")
            t0 = fleet.obs.t_now()
            time.sleep(duration_s)
            with fleet.obs.lock:
                bad = [m for m in fleet.obs.modes if m.header.stamp >= t0 and m.mode > N]
            if bad:
                false_alarms += 1
                details.append(f"run {k}: {bad[0].mode.name} {bad[0].reasons}")
        finally:
            fleet.stop()
    return {"clean_runs": n, "false_alarms": false_alarms, "details": details}


@dataclass(frozen=True)
class FaultsBenchSettings(ReportSettings):
    only: str | None = None  # comma-separated fault names (default: all)
    clean: int = 10  # fault-free runs for false alarms
    clean_s: float = 20.0  # [s] length of each clean run
    settle_s: float = 2.0  # [s] at speed before the fault
    observe_s: float = 15.0  # [s] wall time after the fault
    v_min: float = 25.0  # [m/s] speed before the fault
    port: int = 7467  # router port of the bench
    logs: str = "/tmp/limitrace-bench-faults"  # service logs here

    def __post_init__(self) -> None:
        if self.clean < 0:
            raise ValueError(f"--clean must be >= 0, not {self.clean}")
        if not (self.clean_s > 0 and self.observe_s > 0) or self.settle_s < 0 or self.v_min < 0:
            raise ValueError("--clean-s and --observe-s must be > 0, --settle-s and --v-min >= 0")
        if not 0 < self.port < 65536:
            raise ValueError(f"--port must be in 1..65535, not {self.port}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, FaultsBenchSettings)


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(FaultsBenchSettings, args)
    wall0 = time.perf_counter()
    cases = FAULTS
    if st.only:
        names = set(st.only.split(","))
        unknown = names - {c.name for c in FAULTS}
        if unknown:
            print(
                f"unknown faults {sorted(unknown)}; known: {[c.name for c in FAULTS]}",
                file=sys.stderr,
            )
            return 2
        cases = tuple(c for c in cases if c.name in names)
    log_dir = Path(st.logs)
    rows = []
    for i, case in enumerate(cases, start=1):
        print(f"[{i}/{len(cases)}] {case.name} ...", flush=True)
        rows.append(
            run_case(
                case,
                port=st.port,
                settle_s=st.settle_s,
                observe_s=st.observe_s,
                v_min=st.v_min,
                log_dir=log_dir,
            )
        )
        print(
            f"    observed {rows[-1]['observed']} (expected {rows[-1]['expected']}), "
            f"detected in {rows[-1]['detect_ms']:.0f} ms",
            flush=True,
        )
    clean = {"clean_runs": 0, "false_alarms": 0, "details": []}
    if st.clean:
        print(f"{st.clean} clean runs of {st.clean_s:.0f} s ...", flush=True)
        clean = run_clean(
            st.clean, port=st.port, duration_s=st.clean_s, log_dir=log_dir, v_min=st.v_min
        )
    head = [
        "fault",
        "expected",
        "observed",
        "passed",
        "detect [ms]",
        "standstill [s]",
        "inside track",
        "edge margin [m]",
        "reasons",
    ]
    table = format_table(
        head,
        [
            [
                r["fault"],
                r["expected"],
                r["observed"],
                r["passed"],
                r["detect_ms"],
                r["standstill_s"],
                r["inside_track"],
                r["edge_margin_m"],
                r["reasons"],
            ]
            for r in rows
        ],
    )
    print(table)
    n_false, n_clean = clean["false_alarms"], clean["clean_runs"]
    print(f"false alarms: {n_false} in {n_clean} clean runs {clean['details']}")
    detects = [r["detect_ms"] for r in rows if math.isfinite(r["detect_ms"])]
    stops = [r["standstill_s"] for r in rows if math.isfinite(r["standstill_s"])]
    summary = {
        "faults_total": float(len(rows)),
        "faults_passed": float(sum(bool(r["passed"]) and bool(r["inside_track"]) for r in rows)),
        "detect_max_ms": float(max(detects)) if detects else math.nan,
        "standstill_max_s": float(max(stops)) if stops else math.nan,
        "false_alarms": float(clean["false_alarms"]),
        "clean_runs": float(clean["clean_runs"]),
        "wall_s": time.perf_counter() - wall0,
    }
    if st.json:
        write_json(st.json, summary)
    if st.doc:
        update_doc_section(
            st.doc,
            "faults",
            f"{table}\n\nFalse alarms: {clean['false_alarms']} in {clean['clean_runs']} clean runs "
            f"of {st.clean_s:.0f} s.\n\nCommand: `limitrace bench faults --clean {st.clean}`",
        )
    return 0 if summary["faults_passed"] == summary["faults_total"] else 1


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
