"""One seeded scenario with the stack in the loop (services/harness/trial.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from racing.planning.planner import PLANNERS
from services.harness.trial import FIELDS, TrialSettings, run_trial


@pytest.mark.parametrize("planner", sorted(PLANNERS))
def test_a_short_trial_with_the_stack_in_the_loop(planner: str, tiny_bundle: Path) -> None:
    row = run_trial(3, TrialSettings(planner=planner, models=str(tiny_bundle), max_sim_s=4.0))
    assert set(row) == set(FIELDS)
    assert row["planner"] == planner and row["t_s"] > 2.0
    assert row["distance_m"] > 40.0  # the controller drove the planner's trajectories
    assert row["cycle_p95_ms"] > 0.0
