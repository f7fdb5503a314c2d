"""``limitrace bench perception``: opponent detection and tracking on seeded scenarios (S2.5).

Runs :func:`racing.perception.evaluation.evaluate`: the simulator's seeded scenarios with
2–4 opponents, the ego on the racing line, every LiDAR sweep and radar frame through the
pipeline with the ego's true pose, scored against ground truth — recall and precision by
range band, position / velocity / heading errors, ID switches, latency, frame times. The
definitions are in ``docs/perception.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from benchmarks.report import format_table, progress_bar, update_doc_section, write_json

__all__ = ["add_arguments", "main"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="scenarios")
    p.add_argument("--duration", type=float, default=20.0, help="[s] per scenario")
    p.add_argument("--track", default="yas_north")
    p.add_argument(
        "--lidar-columns", type=int, default=1024, help="LiDAR azimuth steps (1280: ~30k points)"
    )
    p.add_argument("--json", default=None, help="write the summary here (flat JSON)")
    p.add_argument("--plots", default=None, help="folder for perception_*.png (e.g. docs/img)")
    p.add_argument("--doc", default=None, help="update this Markdown file's results section")


def _bar(done: float, total: float) -> None:
    progress_bar(done, total, f"{done:6.1f} / {total:.0f} s simulated")


def main(args: argparse.Namespace) -> int:
    from racing.perception.evaluation import EvaluationSettings, evaluate, plot

    wall0 = time.perf_counter()
    st = EvaluationSettings(
        seeds=tuple(args.seeds),
        duration_s=args.duration,
        track=args.track,
        lidar_columns=args.lidar_columns,
    )
    res = evaluate(st, progress=_bar)
    print()
    flat = res.to_flat()
    flat["wall_s"] = time.perf_counter() - wall0
    table = format_table(["metric", "value"], [[k, v] for k, v in flat.items()])
    print(table)
    if args.json:
        write_json(args.json, flat)
    if args.plots:
        for path in plot(res, Path(args.plots)):
            print(f"wrote {path}")
    if args.doc:
        seeds = " ".join(str(s) for s in args.seeds)
        update_doc_section(
            args.doc,
            f"perception_{args.lidar_columns}",
            f"{table}\n\nCommand: `limitrace bench perception --seeds {seeds} "
            f"--duration {args.duration:g} --lidar-columns {args.lidar_columns}`",
        )
    return 0


if __name__ == "__main__":
    from benchmarks.report import script

    sys.exit(script(add_arguments, main, __doc__))
