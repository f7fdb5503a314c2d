"""Hot swap on the real fleet over Zenoh: the controller and the planner swapped 10 times
each while the car races; missed control cycles, largest gaps on control/command and
plan/trajectory, interleaving (DESIGN §5).

Writes its table into docs/performance.md. Same as `limitrace bench hot-swap`.

    python benchmarks/hot_swap.py [--swaps 10] [--json out.json]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.bench_hot_swap import add_arguments, main  # noqa: E402

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    parser.set_defaults(doc=str(ROOT / "docs" / "performance.md"))
    sys.exit(main(parser.parse_args()))
