"""Zenoh bus latency and throughput between two processes (DESIGN §8: one hop ≤ 1 ms).

Writes its table into docs/performance.md. Same as `limitrace bench bus`.

    python benchmarks/bus_latency.py [--json out.json]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.bench_bus import add_arguments, main  # noqa: E402

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    parser.set_defaults(doc=str(ROOT / "docs" / "performance.md"))
    sys.exit(main(parser.parse_args()))
