"""Simulator speed on one core (issue budget: physics ≥ 50× real time, all sensors ≥ 5×).

Drives Yas North with the pure-pursuit baseline among 3 opponents and times, per simulated
second: physics alone (plant at 400 Hz, opponents and referee at 100 Hz), physics with the
scalar sensors, physics with every sensor including LiDAR (~25k points at 10 Hz) and radar,
and the whole sim_bridge node on LocalBus (every message encoded and delivered to a
subscriber). ``--doc docs/performance.md`` writes its table there.

    limitrace bench sim-speed [--seconds 30] [--json out.json] [--doc docs/performance.md]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from benchmarks.report import format_table, update_doc_section, write_json
from racing.track import DEFAULT_TRACK

if TYPE_CHECKING:
    from racing.sim import SimSettings

CONTROL_EVERY = 4  # physics steps per driver command (100 Hz)


def run_sim(settings: SimSettings, seconds: float, seed: int) -> tuple[float, float]:
    """(simulated seconds, wall seconds inside ``Simulator.step``) of a drive; the driver's
    own time is not counted."""
    from racing.control import PurePursuit
    from racing.sim import Simulator, generate_scenario
    from racing.sim.opponents import OpponentSettings, speed_profile
    from racing.track import load_track

    track = load_track(DEFAULT_TRACK)
    v_ref = speed_profile(track, OpponentSettings(a_lat=15.0, v_max=72.0, a_acc=9.0, a_brake=22.0))
    driver = PurePursuit(track, v_ref)
    sc = generate_scenario(seed, track, n_opponents=3)
    sim = Simulator(track, settings)
    sim.reset(dataclasses.replace(sc, horizon_s=math.inf, kind="practice"))
    n, wall = 0, 0.0
    clock = time.perf_counter
    while sim.episode_t < seconds:
        if n % CONTROL_EVERY == 0 and sim.last is not None:
            r = sim.last
            sim.set_command(*driver.command(r.X, r.Y, r.psi, r.vx, sim.s))
        t0 = clock()
        sim.step()
        wall += clock() - t0
        n += 1
    return sim.episode_t, wall


def run_bridge(seconds: float) -> tuple[float, float]:
    from racing.control import PurePursuit
    from racing.sim.opponents import OpponentSettings, speed_profile
    from services.nodes.echo import Echo
    from services.nodes.sim_bridge import SimBridge, SimBridgeSettings
    from services.runtime import LocalBus

    bus = LocalBus()
    bridge = bus.add(SimBridge(SimBridgeSettings(n_opponents=3)))
    track = bridge.track
    v_ref = speed_profile(track, OpponentSettings(a_lat=15.0, v_max=72.0, a_acc=9.0, a_brake=22.0))
    driver = PurePursuit(track, v_ref)
    sink = Echo([])
    for name in (
        "sensors/imu",
        "sensors/gnss",
        "sensors/lidar",
        "sensors/radar",
        "sensors/wheels",
        "sensors/optical_speed",
        "sim/ground_truth",
        "sim/clock",
    ):
        sink.subscribe(name, lambda _m: None)
    bus.add(sink)

    def drive() -> None:
        r = bridge.sim.last
        if r is not None:
            bridge.sim.set_command(*driver.command(r.X, r.Y, r.psi, r.vx, bridge.sim.s))

    for k in range(int(seconds * 100)):
        bus.call_at(k * 0.01, drive)
    t0 = time.perf_counter()
    bus.run_until(seconds)
    return seconds, time.perf_counter() - t0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=30.0, help="simulated seconds per case")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--repeats", type=int, default=3, help="runs per case; the median is kept")
    p.add_argument("--json", default=None, help="write the summary here (flat JSON)")
    p.add_argument("--doc", default=None, help="update this Markdown file's sim_speed section")


def main(args: argparse.Namespace) -> int:
    from racing.sim import SensorSettings, SimSettings

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    cases = {
        "physics": SimSettings(sensors_enabled=False),
        "physics_scalar_sensors": SimSettings(sensors=SensorSettings(point_clouds=False)),
        "physics_all_sensors": SimSettings(),
    }
    rows, summary = [], {}
    run_sim(SimSettings(), 2.0, args.seed)  # warm-up: imports, caches

    def median_run(fn: Callable[[], tuple[float, float]]) -> tuple[float, float]:
        runs = sorted((fn() for _ in range(args.repeats)), key=lambda r: r[1] / r[0])
        return runs[len(runs) // 2]

    for name, settings in cases.items():
        sim_s, wall = median_run(lambda st=settings: run_sim(st, args.seconds, args.seed))
        rows.append([name, sim_s, wall, sim_s / wall])
        summary[f"{name}_rtf"] = sim_s / wall
        summary[f"{name}_ms_per_sim_s"] = 1e3 * wall / sim_s
    sim_s, wall = median_run(lambda: run_bridge(args.seconds))
    rows.append(["sim_bridge_localbus", sim_s, wall, sim_s / wall])
    summary["sim_bridge_localbus_rtf"] = sim_s / wall
    table = format_table(["case", "simulated s", "wall s", "real-time factor"], rows)
    print(table)
    if args.json:
        write_json(args.json, summary)
    if args.doc:
        update_doc_section(
            args.doc,
            "sim_speed",
            "## Simulator speed, one core\n\nYas North, pure-pursuit driver, 3 opponents; plant at "
            "400 Hz, opponents and referee at 100 Hz; time inside `Simulator.step` (the driver "
            "not counted), median of the runs; the sim_bridge row is the whole LocalBus run with "
            "every message encoded and delivered. Budget: physics ≥ 50×, all sensors ≥ 5× real "
            "time.\n\n" + table + f"\n\nCommand: `limitrace bench sim-speed --seconds "
            f"{args.seconds:g}`",
        )
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
