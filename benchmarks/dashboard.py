"""Dashboard: scene redraw cost and achieved rate (≥ 10 Hz), store handler times (the node
never waits for the scene or the HTTP readers), REST latency, with chromium on the page.

Writes its table into docs/dashboard.md. Same as `limitrace bench dashboard`.

    python benchmarks/dashboard.py [--lidar] [--json out.json]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.bench_dashboard import add_arguments, main  # noqa: E402

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    parser.set_defaults(doc=str(ROOT / "docs" / "dashboard.md"))
    sys.exit(main(parser.parse_args()))
