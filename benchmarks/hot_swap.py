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
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import format_table, progress_bar, update_doc_section, write_json
from services.fleet.observe import free_port, stop_process, wait_listening
from services.fleet.swap import ask_launcher, signed_request
from services.harness.swap_watch import AFTER_SWITCH_S, TOPICS, Observer, StreamStats, analyse

__all__ = ["Observer", "StreamStats", "add_arguments", "analyse", "main"]

VARIANTS = {"controller": ("osqp_mpc", "cilqr"), "planner": ("no_world_model", "world_model")}
FLEET = "sim_bridge,localizer,perception,world_model,planner,controller,safety_monitor"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--swaps", type=int, default=10, help="swaps per service")
    p.add_argument("--settle-s", type=float, default=4.0, help="[s] between swaps")
    p.add_argument("--warmup-s", type=float, default=30.0, help="[s] racing before the first")
    p.add_argument(
        "--baseline-s", type=float, default=15.0, help="[s] before the first swap: the baseline"
    )
    p.add_argument("--only", default=FLEET, help="services of the fleet to run")
    p.add_argument("--timeout", type=float, default=40.0, help="[s] per swap to be healthy")
    p.add_argument(
        "--sim-rate",
        type=float,
        default=1.0,
        help="simulated time per wall second (LIMITRACE_SIM_RATE): below 1 the loaded machine "
        "has time to spare, so what the swap itself costs shows",
    )
    p.add_argument("--log", default=None, help="write the fleet's output here")
    p.add_argument("--json", default=None, help="write the summary here (flat JSON)")
    p.add_argument("--misses", default=None, help="write every missed cycle here (CSV, UTC times)")
    p.add_argument("--doc", default=None, help="update this Markdown file's hot-swap section")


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


def _fleet(args: argparse.Namespace, port: int, token: str, log: Any) -> subprocess.Popen[bytes]:
    env = {**os.environ, "LIMITRACE_TOKEN": token, "LIMITRACE_SIM_RATE": f"{args.sim_rate:g}"}
    cmd = [sys.executable, "-m", "services", "up", "--only", args.only, "--router-port", str(port)]
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)


def main(args: argparse.Namespace) -> int:
    if args.swaps < 1:
        print("limitrace bench hot-swap: --swaps must be ≥ 1", file=sys.stderr)
        return 2
    port, token = free_port(), secrets.token_urlsafe(12)
    endpoint = f"tcp/127.0.0.1:{port}"
    log_path = Path(args.log) if args.log else Path(tempfile.mkdtemp()) / "fleet.log"
    log = open(log_path, "wb")  # noqa: SIM115 - closed below
    proc = _fleet(args, port, token, log)
    print(f"fleet: {args.only} (log {log_path}); warming up {args.warmup_s:.0f} s")
    obs: Observer | None = None
    t_measure = math.inf
    replies: list[Any] = []
    try:
        wait_listening(port, proc)  # the router
        obs = Observer(endpoint)
        time.sleep(max(args.warmup_s - args.baseline_s, 0.0))
        t_measure = time.monotonic()
        time.sleep(min(args.baseline_s, args.warmup_s))
        plan = list(
            itertools.islice(
                itertools.chain.from_iterable(
                    ((svc, VARIANTS[svc][k % 2]) for svc in ("controller", "planner"))
                    for k in itertools.count()
                ),
                2 * args.swaps,
            )
        )
        for i, (service, to) in enumerate(plan):
            req = signed_request(service, to, token, operator="bench", timeout_s=args.timeout)
            r = ask_launcher(obs.session, req, "ego")
            replies.append(r)
            verdict = "ok" if r.ok else f"FAILED: {r.reason}"
            progress_bar(i + 1, len(plan), f"{service} → {to}: {verdict}".ljust(60))
            time.sleep(args.settle_s)
        print()
    finally:
        if obs is not None:
            obs.close()
        stop_process(proc)
        log.close()
    stats = analyse(obs.record.events if obs is not None else [], t_measure)
    return _report(args, stats, replies)


def _report(args: argparse.Namespace, stats: dict[str, StreamStats], replies: list[Any]) -> int:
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
                f"{len(per[service])}/{args.swaps}",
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
    if args.json:
        write_json(args.json, metrics)
    if args.misses:
        _write_misses(Path(args.misses), stats)
    if args.doc:
        update_doc_section(
            args.doc,
            "hot-swap",
            "## Hot swap\n\n`limitrace bench hot-swap` (also `python -m benchmarks.hot_swap`): the "
            f"fleet `{args.only}` through `limitrace up`, racing the scenario loop; "
            f"{args.swaps} swaps of the controller (cilqr ↔ osqp_mpc) and of the planner "
            f"(world_model ↔ no_world_model), alternately, {args.settle_s:g} s apart, after "
            f"{args.warmup_s:g} s of racing, the last {args.baseline_s:g} s of which are the "
            f"baseline; simulated time runs at {args.sim_rate:g}× wall time. A cycle is "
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
