"""``limitrace bench fleet``: the compose fleet racing on this machine, measured.

The fleet of ``deploy/compose.yaml`` runs through ``limitrace up`` at the rate compose sets
(``LIMITRACE_SIM_RATE``, ``auto`` by default), exactly as ``make up`` runs it. After
``--warmup-s`` of racing, this process watches for ``--seconds`` from the bus and from
``/proc``; ``--browser`` keeps a headless chromium on the dashboard page the whole time.

From the bus (an observer on the router):

* the share of wall time in each safety mode, and the time per reason (``safety/mode``);
  a silence of the monitor longer than ``SILENT_S`` of simulated time counts as "no mode"
  (its heartbeat runs on the simulated clock, so a clock slowed to 0.1 spaces it 1 s apart
  in wall time), and so does any silence longer than ``SILENT_S / min_rate`` of wall time;
* entries into Emergency stop whose reasons name a sensor dropout, once the monitor is armed
  (its start-up E-stop at each new episode, "waiting for sensors", is not one);
* control and plan cycles missed: consecutive ``control/command`` (``plan/trajectory``)
  stamps more than 1.5 periods apart in simulated time, within one episode;
* the loop timings every node reports in its health (``Health.loops``, every duration since
  the previous report, so the percentiles are exact);
* mean true speed (``sim/ground_truth``), episode outcomes (``sim/episode``) and the real-time
  factor, simulated seconds per wall second (``sim/clock``).

From ``/proc``: CPU time per process of the launcher's tree (and the browser's), as % of one
core over the measured wall time, summed per service.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import secrets
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import (
    PlotReportSettings,
    format_table,
    progress_bar,
    save_figure,
    update_doc_section,
    write_json,
)
from schemas import (
    Clock,
    ControlCommand,
    DecodeError,
    Episode,
    EpisodeStatus,
    GroundTruth,
    Health,
    Mode,
    SafetyMode,
    Trajectory,
    decode,
    key,
)
from services.fleet.observe import free_port, stop_process, wait_listening
from services.runtime import RateGovernorSettings, ZenohSettings, zenoh_config
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = [
    "FleetBenchSettings",
    "FleetRecord",
    "FleetRun",
    "ProcessCpu",
    "add_arguments",
    "analyse",
    "main",
    "measure_fleet",
]

PERIODS = {"control/command": 0.02, "plan/trajectory": 0.1}  # [s] simulated
SILENT_S = 0.5  # [s] simulated: no safety/mode for this long counts as "no mode"
#: [s] wall: no safety/mode for this long is "no mode" whatever the clock did (a hung fleet)
SILENT_WALL_S = SILENT_S / RateGovernorSettings().min_rate
ARMING = "waiting for sensors"  # the reason of the monitor's start-up E-stop (S9.4)
#: (service, loop in Health.loops) → the row of the report, with the budget p95 [ms]
LOOPS = {
    ("controller", "solve"): ("controller solve (CiLQR)", 5.0),
    ("planner", "cycle"): ("planner cycle, world model included", 20.0),
    ("world_model", "rollout"): ("world-model rollout (36 × 30)", 8.0),
    ("world_model", "query"): ("wm/rollout query handler", math.nan),
    ("localizer", "imu_update"): ("localizer, per IMU sample", 0.3),
    ("perception", "frame"): ("perception, one LiDAR frame", 25.0),
    ("safety_monitor", "cycle"): ("safety monitor cycle", math.nan),
}
MODE_NAMES = {Mode.normal: "normal", Mode.degradation: "degradation", Mode.emergency_stop: "estop"}
ENDED = {
    EpisodeStatus.success,
    EpisodeStatus.collision,
    EpisodeStatus.boundary,
    EpisodeStatus.instability,
}


@dataclass(frozen=True)
class FleetBenchSettings(PlotReportSettings):
    seconds: float = 120.0  # [s] measured, after warm-up
    warmup_s: float = 30.0  # [s] racing before measuring
    browser: bool = False  # a headless chromium on the page
    only: str = ""  # services of the fleet to run (default: all)
    log: str | None = None  # write the fleet's output here
    record: bool = False  # run the recorder too (LIMITRACE_RECORD=1) and check its files
    auth_flood: bool = False  # while measuring, open sessions with wrong credentials nonstop

    def __post_init__(self) -> None:
        if not self.seconds > 0 or self.warmup_s < 0:
            raise ValueError(
                f"--seconds must be > 0 and --warmup-s >= 0, not {self.seconds}, {self.warmup_s}"
            )


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, FleetBenchSettings)


# ---- what the observer records -------------------------------------------------------------
@dataclass
class FleetRecord:
    """Everything seen on the bus, with the wall time (monotonic) of arrival."""

    modes: list[tuple[float, Mode, tuple[str, ...]]] = field(default_factory=list)
    stamps: dict[str, list[tuple[float, float]]] = field(
        default_factory=lambda: {t: [] for t in PERIODS}
    )
    speeds: list[tuple[float, float]] = field(default_factory=list)  # (wall, |v| [m/s])
    clock: list[tuple[float, float]] = field(default_factory=list)  # (wall, sim stamp)
    episodes: dict[int, tuple[float, EpisodeStatus, str]] = field(default_factory=dict)
    health: list[tuple[float, Health]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)


class Observer:
    """Subscribes to what the report needs; decodes on zenoh's threads, stores tuples."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        from services.fleet.security import OBSERVER, admitted

        # the observer identity: it reads everything and may put nothing (docs/security.md)
        settings = admitted(ZenohSettings(connect=(endpoint,)), OBSERVER)
        self.session = zenoh.open(zenoh_config(settings))
        self.record = FleetRecord()
        handlers: dict[str, tuple[type, Any]] = {
            "safety/mode": (SafetyMode, self._mode),
            "control/command": (ControlCommand, self._stamp("control/command")),
            "plan/trajectory": (Trajectory, self._stamp("plan/trajectory")),
            "sim/ground_truth": (GroundTruth, self._truth),
            "sim/clock": (Clock, self._clock),
            "sim/episode": (Episode, self._episode),
            "fleet/health/*": (Health, self._health),
        }
        self.subs = [
            self.session.declare_subscriber(key(name), self._cb(cls, fn))
            for name, (cls, fn) in handlers.items()
        ]

    def _cb(self, cls: type, fn: Any) -> Any:
        rec = self.record

        def cb(sample: Any) -> None:
            try:
                msg = decode(bytes(sample.payload.to_bytes()), cls)
            except DecodeError:
                return
            with rec.lock:
                fn(time.monotonic(), msg)

        return cb

    def _mode(self, wall: float, m: SafetyMode) -> None:
        self.record.modes.append((wall, Mode(m.mode), tuple(m.reasons)))

    def _stamp(self, name: str) -> Any:
        return lambda wall, m: self.record.stamps[name].append((wall, m.header.stamp))

    def _truth(self, wall: float, g: GroundTruth) -> None:
        self.record.speeds.append((wall, math.hypot(g.ego.vx, g.ego.vy)))

    def _clock(self, wall: float, c: Clock) -> None:
        self.record.clock.append((wall, c.header.stamp))

    def _episode(self, wall: float, e: Episode) -> None:
        prev = self.record.episodes.get(e.episode_id)
        if prev is None or prev[1] not in ENDED:
            self.record.episodes[e.episode_id] = (wall, e.status, e.reason)

    def _health(self, wall: float, h: Health) -> None:
        self.record.health.append((wall, h))

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


# ---- CPU from /proc ------------------------------------------------------------------------
_TCK = os.sysconf("SC_CLK_TCK")


def _stat(path: str) -> tuple[str, int, int] | None:
    """(comm, ppid, utime + stime [ticks]) from a ``/proc/…/stat`` file; None if it is gone."""
    try:
        raw = Path(path).read_text()
    except OSError:
        return None
    fields = raw[raw.rindex(")") + 2 :].split()
    return (
        raw[raw.index("(") + 1 : raw.rindex(")")],
        int(fields[1]),
        int(fields[11]) + int(fields[12]),
    )


def _proc_ticks(pid: int) -> tuple[int, int] | None:
    """(ppid, utime + stime [ticks]) of a process, or None if it is gone."""
    got = _stat(f"/proc/{pid}/stat")
    return None if got is None else (got[1], got[2])


#: threads of Zenoh's runtimes ("rx-0", "tx-1", …): in the launcher they are the embedded
#: router, which compose runs as a service of its own
_ZENOH_THREAD = re.compile(r"^(app|acc|tx|rx|net)-\d+$")


def _router_ticks(pid: int) -> int:
    """utime + stime [ticks] of the Zenoh runtime threads of process ``pid``."""
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return 0
    stats = (_stat(f"/proc/{pid}/task/{tid}/stat") for tid in tids)
    return sum(t for comm, _pp, t in filter(None, stats) if _ZENOH_THREAD.match(comm))


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def service_of(cmdline: str) -> str | None:
    """The service a process is, from its command line (None: not ours)."""
    m = re.search(r"\b(?:services|limitrace) run (\w+)", cmdline)
    if m:
        return m.group(1)
    if re.search(r"\b(?:services|limitrace) up\b", cmdline):
        return "launcher"
    if "chromium" in cmdline or "playwright" in cmdline:
        return "browser"
    return None


class ProcessCpu:
    """CPU time of the launcher's process tree and of the browser, sampled from ``/proc``.

    The launcher's own CPU is split in two: its Zenoh runtime threads are the embedded router
    (a service of its own in compose), the rest is the launcher (supervision, log relay)."""

    def __init__(self, root: int) -> None:
        self.root = root
        self.first: dict[int, int] = {}  # pid → ticks when first seen while measuring
        self.last: dict[int, int] = {}
        self.name: dict[int, str] = {}
        self.foreign: set[int] = set()  # processes seen not to be ours (read their name once)
        self.started = False

    def _ours(self) -> dict[int, int]:
        parents: dict[int, int] = {}
        ticks: dict[int, int] = {}
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                got = _proc_ticks(int(entry))
                if got is not None:
                    parents[int(entry)], ticks[int(entry)] = got
        keep: dict[int, int] = {}
        for pid, t in ticks.items():
            if pid in self.foreign:
                continue
            p, depth = pid, 0
            while p not in (0, 1, self.root) and depth < 32:
                p, depth = parents.get(p, 0), depth + 1
            in_tree = p == self.root
            if pid not in self.name:
                name = service_of(_cmdline(pid))
                if name is None or (not in_tree and name != "browser"):
                    self.foreign.add(pid)
                    continue
                self.name[pid] = name
            keep[pid] = t
        return keep

    def sample(self) -> None:
        for pid, t in self._ours().items():
            if self.name[pid] == "launcher":  # split off the embedded router's threads
                r = _router_ticks(pid)
                self.name.setdefault(-pid, "router")
                self._record(-pid, r)
                t -= r
            self._record(pid, t)

    def _record(self, pid: int, t: int) -> None:
        if self.started:
            self.first.setdefault(pid, self.last.get(pid, 0))
        self.last[pid] = t

    def start(self) -> None:
        self.sample()
        self.first = dict(self.last)
        self.started = True

    def percent(self, wall_s: float) -> dict[str, float]:
        """[% of one core] per service over ``wall_s``."""
        out: dict[str, float] = defaultdict(float)
        for pid, t0 in self.first.items():
            out[self.name[pid]] += 100.0 * (self.last[pid] - t0) / _TCK / wall_s
        return dict(out)


# ---- the analysis --------------------------------------------------------------------------
def _reason_kind(reason: str) -> str:
    """A reason without its numbers: "dropout: imu (silent 0.07 s)" → "dropout: imu",
    "velocity: e_ke 3.1 m/s > 2" → "velocity: e_ke"."""
    head = re.split(r"[(,]|\s[-+]?\d", reason, maxsplit=1)[0].strip()
    return re.sub(r"\s(for|>|<)$", "", head)


def _window(xs: list[tuple[float, Any]], t0: float, t1: float) -> list[tuple[float, Any]]:
    return [x for x in xs if t0 <= x[0] <= t1]


def _sim_elapsed(clock: list[tuple[float, float]]) -> Callable[[float], float]:
    """Simulated seconds run since the record began, at a wall time, from ``sim/clock``
    arrivals: the sum of its forward steps (an episode's reset sends the clock back), linear
    between arrivals. With no clock recorded, simulated time is wall time."""
    if len(clock) < 2:
        return lambda wall: wall
    walls, sims = np.asarray(clock, dtype=float).T
    run = np.concatenate([[0.0], np.cumsum(np.clip(np.diff(sims), 0.0, None))])
    return lambda wall: float(np.interp(wall, walls, run))


def _held(w: float, w_next: float, sim_elapsed: Callable[[float], float]) -> float:
    """[s] wall: how long a mode that arrived at ``w`` holds before the next at ``w_next``.
    All of the gap while the monitor is silent for less than ``SILENT_S`` simulated and
    ``SILENT_WALL_S`` wall; otherwise the wall time it took the clock to run ``SILENT_S``."""
    gap = w_next - w
    dsim = sim_elapsed(w_next) - sim_elapsed(w)
    held = gap if dsim <= SILENT_S else gap * SILENT_S / dsim
    return min(held, SILENT_WALL_S)


def analyse(rec: FleetRecord, t0: float, t1: float) -> dict[str, Any]:
    """The report's figures over wall times [t0, t1] (monotonic)."""
    wall = t1 - t0
    # modes: a step function of the arrivals; the mode before t0 holds until the first one
    time_in: Counter[str] = Counter()
    reasons: Counter[str] = Counter()
    before = [m for m in rec.modes if m[0] < t0]
    events = ([(t0, *before[-1][1:])] if before else []) + _window(rec.modes, t0, t1)
    marks = [e[0] for e in events] + [t1]
    if not events:
        time_in["none"] += wall
    elif events[0][0] > t0:
        time_in["none"] += events[0][0] - t0
    estops_dropout = 0
    arming = 0.0  # [s] wall, held in the monitor's start-up E-stop
    prev_mode: Mode | None = before[-1][1] if before else None
    sim_elapsed = _sim_elapsed(rec.clock)
    for (w, mode, why), w_next in zip(events, marks[1:], strict=True):
        held = _held(w, w_next, sim_elapsed)
        time_in[MODE_NAMES[mode]] += held
        time_in["none"] += (w_next - w) - held
        if mode != Mode.normal:
            for r in {_reason_kind(r) for r in why}:
                reasons[f"{MODE_NAMES[mode]}: {r}"] += held
        if ARMING in why:
            arming += held  # the monitor re-arming after a (re)start: the car being placed
        if (
            mode == Mode.emergency_stop
            and prev_mode != Mode.emergency_stop
            and w >= t0
            and any(r.startswith("dropout") for r in why)
            and ARMING not in why  # the start-up E-stop of a (re)started monitor
        ):
            estops_dropout += 1
        prev_mode = mode
    out: dict[str, Any] = {
        f"{name}_frac": time_in[name] / wall for name in ("normal", "degradation", "estop")
    }
    out["nomode_frac"] = time_in["none"] / wall
    # the share of the time the monitor was armed: a new episode places the car anew and the
    # monitor starts again, a reset no race has, longer in wall time the slower the clock
    out["arming_frac"] = arming / wall
    racing = wall - arming
    out["normal_frac_armed"] = time_in["normal"] / racing if racing > 0 else math.nan
    out["estops_dropout"] = estops_dropout
    out["reasons_s"] = dict(reasons.most_common())
    # missed cycles: gaps in simulated time within an episode (a reset sends the clock back)
    for name, period in PERIODS.items():
        stamps = [s for _w, s in _window(rec.stamps[name], t0, t1)]
        gaps = np.diff(stamps) if len(stamps) > 1 else np.zeros(0)
        gaps = gaps[gaps > 0]
        out[f"{name.split('/')[0]}_missed"] = int(np.sum(gaps > 1.5 * period))
        out[f"{name.split('/')[0]}_max_gap_ms"] = float(gaps.max() * 1e3) if gaps.size else 0.0
        out[f"{name.split('/')[0]}_messages"] = len(stamps)
    speeds = [v for _w, v in _window(rec.speeds, t0, t1)]
    out["mean_speed_mps"] = float(np.mean(speeds)) if speeds else math.nan
    out["max_speed_mps"] = float(np.max(speeds)) if speeds else math.nan
    clock = [s for _w, s in _window(rec.clock, t0, t1)]
    dsim = np.diff(clock) if len(clock) > 1 else np.zeros(0)
    out["rtf"] = float(np.sum(dsim[dsim > 0]) / wall)
    ended = [st for w, st, _r in rec.episodes.values() if t0 <= w <= t1 and st in ENDED]
    out["episodes"] = len(ended)
    out["outcomes"] = dict(Counter(st.value for st in ended))
    out["success_rate"] = (
        sum(st == EpisodeStatus.success for st in ended) / len(ended) if ended else math.nan
    )
    loops: dict[tuple[str, str], list[np.ndarray]] = defaultdict(list)
    for _w, h in _window(rec.health, t0, t1):
        if h.role == "active":
            for name, arr in h.loops.items():
                loops[(h.service, name)].append(np.asarray(arr, dtype=np.float64))
    out["loops"] = {k: np.concatenate(v) for k, v in loops.items() if sum(a.size for a in v) > 0}
    return out


# ---- the run --------------------------------------------------------------------------------
@dataclass(frozen=True)
class FleetRun:
    """What one measured run of the fleet gave: the analysis and CPU per process."""

    result: dict[str, Any]
    cpu: dict[str, float]  # [% of one core] per process kind
    log: Path


def measure_fleet(
    *,
    seconds: float,
    warmup_s: float,
    browser: bool = False,
    only: str = "",
    env: dict[str, str] | None = None,
    prefix: tuple[str, ...] = (),
    log_path: Path | None = None,
    progress: bool = True,
    auth_flood: bool = False,
) -> FleetRun:
    """Run the compose fleet through ``limitrace up`` (``prefix`` before the command, e.g.
    ``("taskset", "-c", "0")``), race ``warmup_s``, then measure for ``seconds``; with
    ``auth_flood``, while a thread of this process opens Zenoh sessions with wrong
    credentials back to back (:class:`AuthFlood`)."""
    port, dash, token = free_port(), free_port(), secrets.token_urlsafe(12)
    log_path = log_path or Path(tempfile.mkdtemp()) / "fleet.log"
    full_env = {
        **os.environ,
        "LIMITRACE_TOKEN": token,
        "LIMITRACE_DASHBOARD_PORT": str(dash),
        **(env or {}),
    }
    cmd = [*prefix, sys.executable, "-m", "services", "up", "--router-port", str(port)]
    if only:
        cmd += ["--only", only]
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=full_env)
        cpu = ProcessCpu(proc.pid)
        obs: Observer | None = None
        t0 = t1 = time.monotonic()
        try:
            with ExitStack() as stack:
                wait_listening(port, proc)  # the router
                obs = Observer(f"tcp/127.0.0.1:{port}")
                if browser:
                    from services.harness.browser import chromium_page

                    _wait_http(dash, timeout_s=60.0)
                    stack.enter_context(chromium_page(f"http://127.0.0.1:{dash}/"))
                _wait_racing(obs, proc, START_TIMEOUT_S)
                _wait(warmup_s, "warming up", proc, None, progress)
                if auth_flood:
                    flood = stack.enter_context(AuthFlood(f"tcp/127.0.0.1:{port}"))
                cpu.start()
                t0 = time.monotonic()
                _wait(seconds, "measuring", proc, cpu, progress)
                cpu.sample()
                t1 = time.monotonic()
        finally:
            if obs is not None:
                obs.close()
            stop_process(proc)
    assert obs is not None
    with obs.record.lock:
        res = analyse(obs.record, t0, t1)
    if auth_flood:
        res["auth_flood"] = flood.summary(t1 - t0)
    return FleetRun(res, cpu.percent(t1 - t0), log_path)


class AuthFlood:
    """A thread that opens Zenoh client sessions on ``endpoint`` with made-up users and
    passwords back to back, until the ``with`` block ends: what an attacker on the network
    does to the router. Counts the attempts and any that were admitted."""

    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self.attempts = self.admitted = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="auth-flood", daemon=True)

    def _run(self) -> None:
        import tempfile

        import zenoh

        with tempfile.TemporaryDirectory() as tmp:
            cred = Path(tmp) / "forged"
            while not self._stop.is_set():
                cred.write_text(f"dashboard:{secrets.token_urlsafe(12)}\n")
                conf = zenoh_config(ZenohSettings(connect=(self.endpoint,), credentials=str(cred)))
                try:
                    zenoh.open(conf).close()
                    self.admitted += 1
                except zenoh.ZError:
                    pass
                self.attempts += 1

    def __enter__(self) -> AuthFlood:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)

    def summary(self, seconds: float) -> dict[str, float]:
        return {
            "attempts": self.attempts,
            "admitted": self.admitted,
            "attempts_per_s": self.attempts / max(seconds, 1e-9),
        }


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(FleetBenchSettings, args)
    what = "with a headless chromium on the page" if st.browser else "no browser"
    log_path = Path(st.log) if st.log else Path(tempfile.mkdtemp()) / "fleet.log"
    rec_dir = Path(tempfile.mkdtemp(prefix="limitrace-rec-")) if st.record else None
    env = {"LIMITRACE_RECORD": "1", "LIMITRACE_RECORD_DIR": str(rec_dir)} if rec_dir else {}
    print(f"fleet through limitrace up, {what} (log {log_path})")
    try:
        run = measure_fleet(
            seconds=st.seconds,
            warmup_s=st.warmup_s,
            browser=st.browser,
            only=st.only,
            env=env,
            log_path=log_path,
            auth_flood=st.auth_flood,
        )
    except RuntimeError as exc:
        print(f"limitrace bench fleet: {exc} (log {log_path})", file=sys.stderr)
        return 1
    res = dict(run.result)
    res["cpu"] = run.cpu
    if rec_dir is not None:
        res["recording"] = _recording_check(rec_dir)
    return _report(st, res)


def _recording_check(folder: Path) -> dict[str, Any]:
    """What the recorder wrote during the whole run, checked against the publishers' own
    counters (:func:`services.recording.check.completeness`)."""
    from services.recording.check import completeness
    from services.recording.files import recording_files

    files = recording_files([folder])
    c = completeness(files)
    size = sum(f.stat().st_size for f in files)
    minutes = max(c.span_s / 60.0, 1e-9)
    return {
        "files": len(files),
        "folder": str(folder),
        "span_s": c.span_s,
        "messages": c.messages,
        "published": c.published,
        "lost": c.lost,
        "lost_by_topic": {k: v.lost for k, v in sorted(c.topics.items()) if v.lost},
        "mb_per_min": size / 1e6 / minutes,
        "payload_mb_per_min": c.bytes / 1e6 / minutes,
        "truncated": c.truncated,
    }


def _wait_http(port: int, timeout_s: float) -> None:
    import httpx

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            httpx.get(f"http://127.0.0.1:{port}/api/state", timeout=1.0)
            return
        except httpx.HTTPError:
            time.sleep(0.5)
    raise RuntimeError(f"the dashboard did not answer on port {port} in {timeout_s:.0f} s")


START_TIMEOUT_S = 240.0  # [s] wall: from the launch to the first episode under way


def _wait_racing(obs: Observer, proc: Any, timeout_s: float) -> None:
    """Until the first episode runs: the warm-up is racing time, however long the fleet took
    to start (a one-core machine imports ten processes one after the other)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise RuntimeError(f"the fleet exited with code {proc.returncode}")
        with obs.record.lock:
            states = [st for _w, st, _r in obs.record.episodes.values()]
        if EpisodeStatus.running in states:
            return
        time.sleep(0.2)
    raise TimeoutError(f"no episode started within {timeout_s:.0f} s of the launch")


def _wait(seconds: float, label: str, proc: Any, cpu: ProcessCpu | None, progress: bool) -> None:
    """Sleep ``seconds`` (sampling CPU each second); fails if the fleet exits."""
    t_end = time.monotonic() + seconds
    while (left := t_end - time.monotonic()) > 0:
        if proc.poll() is not None:
            raise RuntimeError(f"the fleet exited with code {proc.returncode}")
        if progress:
            done = seconds - left
            progress_bar(done, seconds, f"{label} {done:5.0f}/{seconds:.0f} s")
        time.sleep(min(1.0, left))
        if cpu is not None:
            cpu.sample()
    if progress:
        progress_bar(seconds, seconds, f"{label} {seconds:5.0f}/{seconds:.0f} s")
        print()


def _report(st: FleetBenchSettings, res: dict[str, Any]) -> int:
    cpu: dict[str, float] = res["cpu"]
    fleet_cpu = {k: v for k, v in cpu.items() if k != "browser"}
    metrics: dict[str, float] = {
        k: v for k, v in res.items() if isinstance(v, int | float) and not isinstance(v, bool)
    }
    metrics["cpu_total_pct"] = sum(fleet_cpu.values())
    if "browser" in cpu:
        metrics["cpu_browser_pct"] = cpu["browser"]
    for name, pct in fleet_cpu.items():
        metrics[f"cpu_{name}_pct"] = pct
    loop_rows = []
    for (service, loop), (label, budget) in LOOPS.items():
        ms = res["loops"].get((service, loop))
        if ms is None:
            continue
        p50, p95 = np.percentile(ms, [50, 95])
        metrics[f"{service}_{loop}_p95_ms"] = float(p95)
        loop_rows.append([label, ms.size, float(p50), float(p95), float(ms.max()), budget])
    summary = format_table(
        ["figure", "value"],
        [
            ["Normal / Degradation / E-stop / no mode [% of wall time]", _pcts(res)],
            ["re-arming after new episodes [% of wall time]", f"{100 * res['arming_frac']:.1f}"],
            ["Normal while armed [%]", f"{100 * res['normal_frac_armed']:.1f}"],
            ["E-stops for a sensor dropout", res["estops_dropout"]],
            ["control cycles missed (> 30 ms)", res["control_missed"]],
            ["plan cycles missed (> 150 ms)", res["plan_missed"]],
            ["largest control gap [ms]", res["control_max_gap_ms"]],
            ["mean / max true speed [m/s]", f"{res['mean_speed_mps']:.1f} / "
             f"{res['max_speed_mps']:.1f}"],
            ["episodes ended (outcomes)", f"{res['episodes']} {res['outcomes']}"],
            ["success rate", res["success_rate"]],
            ["real-time factor", res["rtf"]],
            ["fleet CPU [% of one core]", metrics["cpu_total_pct"]],
        ],
    )  # fmt: skip
    cpu_table = format_table(
        ["process", "CPU [% of one core]"],
        [[k, v] for k, v in sorted(cpu.items(), key=lambda kv: -kv[1])],
    )
    loops = format_table(
        ["loop", "samples", "p50 [ms]", "p95 [ms]", "max [ms]", "budget p95 [ms]"], loop_rows
    )
    reasons = format_table(
        ["mode: reason", "wall s"], [[k, v] for k, v in res["reasons_s"].items()] or [["—", 0.0]]
    )
    parts = [summary, cpu_table, loops, reasons]
    rec = res.get("recording")
    if rec is not None:
        metrics.update(
            recording_lost=rec["lost"],
            recording_published=rec["published"],
            recording_mb_per_min=rec["mb_per_min"],
        )
        rows = [
            ["files, span [s]", f"{rec['files']}, {rec['span_s']:.0f}"],
            ["bus messages in the files", rec["messages"]],
            ["published between the first and last health reports", rec["published"]],
            ["of those missing from the files", rec["lost"]],
            ["missing per topic", rec["lost_by_topic"] or "none"],
            ["file size [MB per minute] (payload)",
             f"{rec['mb_per_min']:.1f} ({rec['payload_mb_per_min']:.1f})"],
            ["recorder CPU [% of one core]", f"{cpu.get('recorder', 0.0):.1f}"],
        ]  # fmt: skip
        parts.append(format_table(["recording", "value"], rows))
    flood = res.get("auth_flood")
    if flood is not None:
        metrics.update({f"auth_flood_{k}": v for k, v in flood.items()})
        rows = [
            ["session attempts with wrong credentials", flood["attempts"]],
            ["attempts per second", f"{flood['attempts_per_s']:.0f}"],
            ["of those admitted", flood["admitted"]],
        ]
        parts.append(format_table(["authentication flood", "value"], rows))
    text = "\n\n".join(parts)
    print(text)
    suffix = ("_browser" if st.browser else "") + ("_record" if st.record else "")
    suffix += "_auth_flood" if st.auth_flood else ""
    if st.plots:
        _plot(st.plots / f"fleet_cpu{suffix}.png", cpu, st.browser)
    if st.json:
        write_json(st.json, metrics)
    if st.doc:
        what = "with a headless chromium on the dashboard" if st.browser else "no browser"
        what += ", recorder on" if st.record else ""
        what += ", a flood of sessions with wrong credentials" if st.auth_flood else ""
        img = f"\n\n![CPU per service](img/fleet_cpu{suffix}.png)" if st.plots else ""
        update_doc_section(
            st.doc,
            f"fleet{suffix}",
            f"## The whole fleet on this machine ({what})\n\n"
            f"`limitrace bench fleet --seconds {st.seconds:g}"
            f"{' --browser' if st.browser else ''}{' --record' if st.record else ''}"
            f"{' --auth-flood' if st.auth_flood else ''}` "
            "(also `python -m benchmarks.fleet`): "
            "the compose "
            f"fleet through `limitrace up` at the rate compose sets, measured for "
            f"{st.seconds:g} s after {st.warmup_s:g} s of racing. Mode shares are of wall "
            "time; loop timings are every duration the nodes reported in their health; CPU "
            f"is from /proc, 100 % = one core.\n\n{text}{img}\n",
        )
    return 0


def _pcts(res: dict[str, Any]) -> str:
    keys = ("normal_frac", "degradation_frac", "estop_frac", "nomode_frac")
    return " / ".join(f"{100 * res[k]:.1f}" for k in keys)


def _plot(path: Path, cpu: dict[str, float], browser: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    items = sorted(cpu.items(), key=lambda kv: kv[1])
    fig, ax = plt.subplots(figsize=(7, 0.35 * len(items) + 1.2))
    ax.barh([k for k, _ in items], [v for _, v in items], color="#3a7bd5")
    total = sum(v for k, v in cpu.items() if k != "browser")
    ax.set_xlabel("CPU [% of one core]")
    ax.set_title(f"fleet CPU per process: {total:.0f} % in all{' (+ browser)' if browser else ''}")
    for i, (_k, v) in enumerate(items):
        ax.text(v + 0.5, i, f"{v:.1f}", va="center", fontsize=8)
    save_figure(fig, path)


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
