"""The whole compose fleet racing on this machine: safety-mode shares, CPU per service,
every loop's timings, missed cycles, speed and the real-time factor (DESIGN §8).

Writes its section and a CPU plot into docs/performance.md and docs/img. Same as
`limitrace bench fleet`.

    python benchmarks/fleet.py [--seconds 120] [--browser] [--json out.json]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.bench_fleet import add_arguments, main  # noqa: E402

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    parser.set_defaults(doc=str(ROOT / "docs" / "performance.md"), plots=str(ROOT / "docs" / "img"))
    sys.exit(main(parser.parse_args()))
