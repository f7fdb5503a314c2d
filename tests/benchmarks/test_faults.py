"""The fault-injection benchmark on the real fleet (benchmarks/faults.py)."""

from __future__ import annotations

import math
from typing import Any

import pytest


@pytest.mark.fleet
def test_killing_the_localizer_stops_the_real_fleet(tmp_path: Any) -> None:
    """sim_bridge, localizer, controller and safety_monitor as processes over Zenoh: a
    SIGKILL of the localizer gives an Emergency stop that ends at standstill on track."""
    from benchmarks.faults import FAULTS, run_case
    from tests.conftest import free_port

    case = next(c for c in FAULTS if c.name == "localizer_killed")
    row = run_case(
        case, port=free_port(), settle_s=0.5, observe_s=15.0, v_min=15.0, log_dir=tmp_path
    )
    assert row["observed"] == "emergency_stop" and row["passed"], row
    # how fast is the benchmark's detect_ms; here: it was detected and the car stayed on track
    assert math.isfinite(row["detect_ms"]) and row["inside_track"], row
