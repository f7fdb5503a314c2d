"""``limitrace bench circuits``: the bars it checks, and a small run of two of its parts."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from benchmarks.circuits import BARS, CIRCUITS, CircuitsBenchSettings, check
from racing.track import known_tracks


def _passing() -> dict[str, float]:
    return {
        "success_rate": 0.93,
        "v_avg_mps": 38.0,
        "wm_errors": 0,
        "v_max_mps": 68.0,
        "boundary_violations": 0,
        "ade_mean_m": 1.5,
        "fde_mean_m": 2.5,
    }


def test_the_circuits_are_every_shipped_one_but_the_training_circuit() -> None:
    assert set(CIRCUITS) == set(known_tracks()) - {"yas_north"} and len(CIRCUITS) == 11
    assert CircuitsBenchSettings().circuits[0] == "yas_north"  # the reference, first


def test_check_names_each_missed_bar() -> None:
    ref = _passing()
    assert check({"yas_north": ref, "monza": _passing()}) == []
    bad = {
        **_passing(),
        "success_rate": 0.8,
        "v_avg_mps": 30.0,
        "wm_errors": 3,
        "v_max_mps": 60.0,
        "boundary_violations": 1,
        "fde_mean_m": 2.5 * BARS["interaction_ratio"] + 0.01,
    }
    misses = check({"yas_north": ref, "spa": bad})
    assert len(misses) == 6 and all(m.startswith("spa: ") for m in misses)
    text = " ".join(misses)
    for word in ("success 0.80", "v_avg 30.0", "3 world-model", "v_max 60.0", "boundary", "fde"):
        assert word in text
    # the reference's own interaction error is not compared with itself; parts not run
    # are not checked
    assert check({"yas_north": {"ade_mean_m": 9.0, "fde_mean_m": 9.0}, "spa": {}}) == []


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="--trials"):
        CircuitsBenchSettings(trials=0)
    with pytest.raises(ValueError, match="unknown planner"):
        CircuitsBenchSettings(planner="fast")
    with pytest.raises(ValueError, match="at least one circuit"):
        CircuitsBenchSettings(circuits=())


def test_prep_and_interaction_on_a_circuit_not_trained_on(tmp_path: Path) -> None:
    """Records two held-out episodes on Yas GP (none are there), evaluates the shipped
    model on them zero-shot, and keeps the result for the next run."""
    from services.cli import main

    out = tmp_path / "json"
    argv = ["bench", "circuits", "--circuits", "yas_gp", "--parts", "prep", "interaction"]
    argv += ["--episodes", "2", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "o")]
    rc = main([*argv, "--json", str(out)])
    assert rc == 0  # no bar of these parts is missed
    m = json.loads(out.read_text())
    assert (tmp_path / "data" / "yas_gp" / "manifest.json").is_file()
    assert 0.0 < m["yas_gp_ade_mean_m"] < m["yas_gp_ade_cv_mean_m"]
    assert 0.0 < m["yas_gp_fde_mean_m"] < m["yas_gp_fde_cv_mean_m"]
    assert m["yas_gp_prep_raceline_s"] > 0.0 and math.isfinite(m["yas_gp_prep_context_s"])
    assert (tmp_path / "o" / "yas_gp_interaction.json").is_file()
    assert main([*argv, "--json", str(out)]) == 0  # again, from the record
    assert json.loads(out.read_text())["yas_gp_ade_mean_m"] == m["yas_gp_ade_mean_m"]
