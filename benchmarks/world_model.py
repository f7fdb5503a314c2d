"""World-model accuracy on held-out episodes and rollout times: in-process, through the
``wm/rollout`` Zenoh queryable and through HTTP ``POST /v1/rollout`` (DESIGN §8; issue
budgets: 15 / 25 / 50 ms p95 for 36 candidates × 30 steps with 4 opponents).

Writes its tables into docs/world_model.md. Same as `limitrace bench world-model`.

    python benchmarks/world_model.py [--json out.json] [--plots docs/img]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.bench_world_model import add_arguments, main  # noqa: E402

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    parser.set_defaults(doc=str(ROOT / "docs" / "world_model.md"))
    sys.exit(main(parser.parse_args()))
