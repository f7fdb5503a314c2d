"""``limitrace bench hot-swap``: swap the controller and the planner while the car races.

The fleet of ``deploy/compose.yaml`` runs through ``limitrace up`` (real processes, real
Zenoh, the simulator's scenario loop with opponents); this process is an observer on the
router and the swap client. It swaps the controller (cilqr ↔ osqp_mpc) and the planner
(world_model_rule ↔ no_world_model) ``--swaps`` times each, alternately, ``--settle-s`` apart, and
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
import time
from dataclasses import dataclass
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
from services.fleet.observe import free_port, stop_process, wait_listening
from services.fleet.swap import ask_launcher, signed_request
from services.harness.swap_watch import AFTER_SWITCH_S, TOPICS, Observer, StreamStats, analyse
from services.runtime.settings import add_settings_args, settings_from_args

__all__ = ["HotSwapBenchSettings", "Observer", "StreamStats", "add_arguments", "analyse", "main"]

VARIANTS = {"controller": ("osqp_mpc", "cilqr"), "planner": ("no_world_model", "world_model_rule")}
FLEET = "sim_bridge,localizer,perception,world_model,planner,controller,safety_monitor"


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
            f"(world_model_rule ↔ no_world_model), alternately, {bench.settle_s:g} s apart, after "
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
