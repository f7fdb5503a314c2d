"""``limitrace bench hot-swap``: swap the controller and the planner while the car races.

The fleet of ``deploy/compose.yaml`` runs through ``limitrace up`` (real processes, real
Zenoh, the simulator's scenario loop with opponents); this process is an observer on the
router and the swap client. It swaps the controller (cilqr ↔ osqp_mpc) and the planner
(world_model ↔ no_world_model) ``--swaps`` times each, alternately, ``--settle-s`` apart, and
records every ``control/command`` and ``plan/trajectory`` with the instance that sent it and
every ``fleet/active`` announcement.

The consumer's view is replayed from that record with the runtime's own rule (a message
counts only if it comes from the active instance of its service, newest epoch), and from it:

* missed cycles: consecutive accepted messages whose stamps (simulated time) are more than
  1.5 periods apart (control 20 ms, plan 100 ms), over the whole run and in the 3 s after
  each switch;
* the largest gap on each topic, in the same two ranges;
* interleaving: after a switch, an accepted message from the replaced instance.

The period before the first swap is the baseline: what the loaded machine does with no swap.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import os
import secrets
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import (
    ReportSettings,
    format_table,
    progress_bar,
    update_doc_section,
    write_json,
)
from schemas import ActiveInstance, ControlCommand, DecodeError, Trajectory, decode, key
from services.fleet.observe import free_port, stop_process, wait_listening
from services.fleet.swap import ask_launcher, signed_request, variant_of
from services.runtime import ZenohSettings, zenoh_config
from services.runtime.node import NOMINATION_SOURCE
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["HotSwapBenchSettings", "Observer", "StreamStats", "add_arguments", "analyse", "main"]

TOPICS = {"control/command": ("controller", 0.02), "plan/trajectory": ("planner", 0.1)}
VARIANTS = {"controller": ("osqp_mpc", "cilqr"), "planner": ("no_world_model", "world_model")}
FLEET = "sim_bridge,localizer,perception,world_model,planner,controller,safety_monitor"
AFTER_SWITCH_S = 3.0  # [s] wall time after a switch that counts as "during the swap"
RESET_S = 5.0  # [s] simulated: a stamp this much older than the last is a clock reset


@dataclass(frozen=True)
class HotSwapBenchSettings(ReportSettings):
    swaps: int = 10  # swaps per service
    settle_s: float = 4.0  # [s] between swaps
    warmup_s: float = 30.0  # [s] racing before the first
    baseline_s: float = 15.0  # [s] before the first swap: the baseline
    only: str = FLEET  # services of the fleet to run
    timeout: float = 40.0  # [s] per swap to be healthy
    # below 1 the loaded machine has time to spare, so what the swap itself costs shows
    sim_rate: float = 1.0  # simulated time per wall second (LIMITRACE_SIM_RATE)
    log: str | None = None  # write the fleet's output here
    misses: Path | None = None  # write every missed cycle here (CSV, UTC times)

    def __post_init__(self) -> None:
        if self.swaps < 1:
            raise ValueError(f"--swaps must be >= 1, not {self.swaps}")
        if not (self.timeout > 0 and self.sim_rate > 0):
            raise ValueError("--timeout and --sim-rate must be > 0")
        if min(self.settle_s, self.warmup_s, self.baseline_s) < 0:
            raise ValueError("--settle-s, --warmup-s and --baseline-s must be >= 0")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_settings_args(p, HotSwapBenchSettings)


@dataclass(frozen=True)
class Sample:
    wall: float  # [s] arrival, monotonic
    stamp: float  # [s] header stamp (simulated time)
    service: str
    instance: str


@dataclass
class Record:
    """Everything the observer saw, in arrival order."""

    events: list[tuple[str, Any]] = field(default_factory=list)  # (topic, Sample | Active)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, topic_name: str, item: Any) -> None:
        with self.lock:
            self.events.append((topic_name, item))


@dataclass
class StreamStats:
    accepted: int = 0
    missed: int = 0  # gaps > 1.5 periods
    max_gap_s: float = 0.0
    missed_swap: int = 0  # in the AFTER_SWITCH_S after a switch
    #: of those, by the switch they followed: "service→variant" (e.g. "controller→cilqr")
    missed_after: Counter[str] = field(default_factory=Counter)
    #: every miss: (the observer's monotonic wall time of the message after the gap, the
    #: gap [s, simulated], the last switch before it or "before the swaps")
    misses: list[tuple[float, float, str]] = field(default_factory=list)
    max_gap_swap_s: float = 0.0
    interleaved: int = 0  # taken from a replaced instance after its replacement
    stale: int = 0  # from the active instance but older than one already taken: ignored
    skipped_old: int = 0  # from a replaced instance after the switch, skipped
    baseline_missed: int = 0  # before the first switch
    baseline_max_gap_s: float = 0.0


def analyse(events: list[tuple[str, Any]], t0: float = -math.inf) -> dict[str, StreamStats]:
    """Replay ``events`` as a consumer would (:meth:`services.runtime.Node.from_active`);
    gaps count from wall time ``t0`` on (the start-up before it is not the baseline)."""
    active: dict[str, ActiveInstance] = {}
    retired: dict[str, set[str]] = {s: set() for s, _ in TOPICS.values()}
    switches: list[tuple[float, str]] = []  # (the observer's wall time, "service→variant")
    last: dict[str, Sample] = {}
    out = {t: StreamStats() for t in TOPICS}
    for name, item in events:
        if isinstance(item, ActiveInstance):
            if item.header.source == NOMINATION_SOURCE:
                continue  # consumers switch on the nominee's own announcement
            prev = active.get(item.service)
            if prev is not None and item.epoch < prev.epoch:
                continue
            if prev is not None and prev.instance != item.instance:
                retired.setdefault(item.service, set()).add(prev.instance)
                switches.append((item.header.stamp, f"{item.service}→{variant_of(item.version)}"))
            active[item.service] = item
            continue
        service, period = TOPICS[name]
        a = active.get(service)
        st = out[name]
        if a is not None and a.instance != item.instance:
            if item.instance in retired.get(service, ()):
                st.skipped_old += 1  # would interleave without the active-instance rule
            continue  # a standby's or a replaced instance's message: the consumer skips it
        prev_s = last.get(name)
        if prev_s is not None and prev_s.stamp - RESET_S < item.stamp < prev_s.stamp:
            st.stale += 1  # older than one taken: the simulator ignores it (a late backlog)
            continue
        st.accepted += 1
        if item.instance in retired.get(service, ()):
            st.interleaved += 1
        last[name] = item
        if prev_s is None or item.wall < t0:
            continue
        gap = item.stamp - prev_s.stamp
        if gap <= 0:  # a new episode restarted the clock
            continue
        missed = gap > 1.5 * period
        st.missed += missed
        if missed:
            st.misses.append((item.wall, gap, switches[-1][1] if switches else "before the swaps"))
        st.max_gap_s = max(st.max_gap_s, gap)
        if not switches:
            st.baseline_missed += missed
            st.baseline_max_gap_s = max(st.baseline_max_gap_s, gap)
        elif item.wall - switches[-1][0] <= AFTER_SWITCH_S:
            st.missed_swap += missed
            st.missed_after[switches[-1][1]] += missed
            st.max_gap_swap_s = max(st.max_gap_swap_s, gap)
    return out


def _write_misses(path: Path, stats: dict[str, StreamStats]) -> None:
    """Every missed cycle as a CSV row, its time in UTC to line up with the fleet's log."""
    to_utc = time.time() - time.monotonic()
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["utc", "topic", "gap_ms", "after"])
        for name, st in stats.items():
            for wall, gap, after in st.misses:
                utc = datetime.fromtimestamp(wall + to_utc, tz=UTC)
                w.writerow([utc.strftime("%H:%M:%S.%f")[:-3], name, round(1e3 * gap, 1), after])


class Observer:
    """An observer on the router: what the consumers of the swapped services see (arrival
    order, sender instance) and every switch of their active instance."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        self.session = zenoh.open(zenoh_config(ZenohSettings(connect=(endpoint,))))
        self.record = Record()
        subs = [
            self.session.declare_subscriber(key(name), self._sample(name, cls))
            for name, cls in (("control/command", ControlCommand), ("plan/trajectory", Trajectory))
        ]
        subs.append(self.session.declare_subscriber(key("fleet/active/*"), self._active))
        self.subs = subs

    def _sample(self, name: str, cls: type) -> Any:
        def cb(sample: Any) -> None:
            try:
                m = decode(bytes(sample.payload.to_bytes()), cls)
            except DecodeError:
                return
            h = m.header
            svc = h.source.partition("@")[0]
            self.record.add(name, Sample(time.monotonic(), h.stamp, svc, h.instance))

        return cb

    def _active(self, sample: Any) -> None:
        try:
            a = decode(bytes(sample.payload.to_bytes()), ActiveInstance)
        except DecodeError:
            return
        if a.service in VARIANTS:
            a.header.stamp = time.monotonic()  # when the observer took the switch
            self.record.add("fleet/active", a)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def _fleet(st: HotSwapBenchSettings, port: int, token: str, log: Any) -> subprocess.Popen[bytes]:
    env = {**os.environ, "LIMITRACE_TOKEN": token, "LIMITRACE_SIM_RATE": f"{st.sim_rate:g}"}
    cmd = [sys.executable, "-m", "services", "up", "--only", st.only, "--router-port", str(port)]
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)


def main(args: argparse.Namespace) -> int:
    st = settings_from_args(HotSwapBenchSettings, args)
    port, token = free_port(), secrets.token_urlsafe(12)
    endpoint = f"tcp/127.0.0.1:{port}"
    log_path = Path(st.log) if st.log else Path(tempfile.mkdtemp()) / "fleet.log"
    log = open(log_path, "wb")  # noqa: SIM115 - closed below
    proc = _fleet(st, port, token, log)
    print(f"fleet: {st.only} (log {log_path}); warming up {st.warmup_s:.0f} s")
    obs: Observer | None = None
    t_measure = math.inf
    replies: list[Any] = []
    try:
        wait_listening(port, proc)  # the router
        obs = Observer(endpoint)
        time.sleep(max(st.warmup_s - st.baseline_s, 0.0))
        t_measure = time.monotonic()
        time.sleep(min(st.baseline_s, st.warmup_s))
        plan = list(
            itertools.islice(
                itertools.chain.from_iterable(
                    ((svc, VARIANTS[svc][k % 2]) for svc in ("controller", "planner"))
                    for k in itertools.count()
                ),
                2 * st.swaps,
            )
        )
        for i, (service, to) in enumerate(plan):
            req = signed_request(service, to, token, operator="bench", timeout_s=st.timeout)
            r = ask_launcher(obs.session, req, "ego")
            replies.append(r)
            verdict = "ok" if r.ok else f"FAILED: {r.reason}"
            progress_bar(i + 1, len(plan), f"{service} → {to}: {verdict}".ljust(60))
            time.sleep(st.settle_s)
        print()
    finally:
        if obs is not None:
            obs.close()
        stop_process(proc)
        log.close()
    stats = analyse(obs.record.events if obs is not None else [], t_measure)
    return _report(st, stats, replies)


def _report(bench: HotSwapBenchSettings, stats: dict[str, StreamStats], replies: list[Any]) -> int:
    ok = [r for r in replies if r.ok]
    per = {s: [r for r in ok if r.service == s] for s in VARIANTS}
    rows = []
    metrics: dict[str, float] = {"swaps_ok": len(ok), "swaps_failed": len(replies) - len(ok)}
    for name, st in stats.items():
        service = TOPICS[name][0]
        healthy = [r.healthy_s for r in per[service]]
        total = [r.total_s for r in per[service]]
        rows.append(
            [
                f"`{name}`",
                f"{len(per[service])}/{bench.swaps}",
                st.accepted,
                st.baseline_missed,
                1e3 * st.baseline_max_gap_s,
                st.missed_swap,
                1e3 * st.max_gap_swap_s,
                st.missed,
                1e3 * st.max_gap_s,
                st.interleaved,
                st.skipped_old,
                float(np.median(healthy)) if healthy else math.nan,
                float(np.median(total)) if total else math.nan,
            ]
        )
        short = service
        metrics.update(
            {
                f"{short}_swaps_ok": len(per[service]),
                f"{short}_accepted": st.accepted,
                f"{short}_missed_cycles": st.missed,
                f"{short}_missed_cycles_during_swaps": st.missed_swap,
                **{
                    f"{short}_missed_cycles_after_{to.replace('→', '_to_')}": n
                    for to, n in sorted(st.missed_after.items())
                },
                f"{short}_missed_cycles_baseline": st.baseline_missed,
                f"{short}_max_gap_ms": 1e3 * st.max_gap_s,
                f"{short}_max_gap_during_swaps_ms": 1e3 * st.max_gap_swap_s,
                f"{short}_interleaved": st.interleaved,
                f"{short}_stale": st.stale,
                f"{short}_skipped_from_replaced": st.skipped_old,
            }
        )
    headers = [
        "topic",
        "swaps ok",
        "messages taken",
        "missed, before swaps",
        "max gap before [ms]",
        f"missed, ≤ {AFTER_SWITCH_S:g} s after a switch",
        "max gap after a switch [ms]",
        "missed, whole run",
        "max gap, whole run [ms]",
        "interleaved",
        "replaced instance's, skipped",
        "healthy after [s] (median)",
        "swap done [s] (median)",
    ]
    table = format_table(headers, rows)
    print(table)
    failed = [r for r in replies if not r.ok]
    for r in failed:
        print(f"failed swap of {r.service}: {r.reason}")
    if bench.json:
        write_json(bench.json, metrics)
    if bench.misses:
        _write_misses(bench.misses, stats)
    if bench.doc:
        update_doc_section(
            bench.doc,
            "hot-swap",
            "## Hot swap\n\n`limitrace bench hot-swap` (also `python -m benchmarks.hot_swap`): the "
            f"fleet `{bench.only}` through `limitrace up`, racing the scenario loop; "
            f"{bench.swaps} swaps of the controller (cilqr ↔ osqp_mpc) and of the planner "
            f"(world_model ↔ no_world_model), alternately, {bench.settle_s:g} s apart, after "
            f"{bench.warmup_s:g} s of racing, the last {bench.baseline_s:g} s of which are the "
            f"baseline; simulated time runs at {bench.sim_rate:g}× wall time. A cycle is "
            "missed when two messages the consumer takes are more than 1.5 periods apart "
            "in simulated time (control 20 ms, plan "
            "100 ms); interleaved counts messages taken from a replaced instance after the "
            "switch, and the next column the ones the active-instance rule skipped — the old "
            "instance keeps publishing for its 0.5 s retirement.\n\n"
            f"{table}\n",
        )
    return 0 if not failed else 1


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
