"""The S8.3 interaction benchmark: seeded 20 s scenarios on LocalBus with the planner, the
world model and the controller in the loop, for each planner variant; success / collision /
boundary / instability rates with 95 % intervals, safe mileage, speed, overtakes, planner
cycle time.

Writes its table into docs/planner.md. Same as `limitrace bench scenarios`.

    python benchmarks/scenarios.py [--trials 100] [--json out.json] [--plots docs/img]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.bench_scenarios import add_arguments, main  # noqa: E402

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    parser.set_defaults(
        doc=str(ROOT / "docs" / "planner.md"),
        planner=["world_model", "no_world_model", "rule"],
        trials=100,
    )
    sys.exit(main(parser.parse_args()))
