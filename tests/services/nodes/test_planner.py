"""The planner service in closed loop on LocalBus, and the scenario benchmark's bookkeeping."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from services.nodes.planner import PlannerServiceSettings, parser


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_cli_options() -> None:
    args = parser().parse_args(["--planner", "rule", "--rate-hz", "5"])
    assert args.planner == "rule" and args.rate_hz == 5
    with pytest.raises(ValueError, match="unknown planner"):
        PlannerServiceSettings(planner="fastest")
    args = parser().parse_args(["--candidates", "learned"])
    assert args.candidates == "learned"
    with pytest.raises(ValueError, match="geometric or learned"):
        PlannerServiceSettings(candidates="transformer")
