"""The spin case of S10.3 (benchmarks/spin.py) on LocalBus with the shipped world model."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.spin import SpinSettings, run_case, tightest
from racing.track import load_track


def test_the_restart_spins_without_adaptation_and_not_with_the_synergistic_mechanism() -> None:
    st = SpinSettings(duration_s=13.5)
    none, both = run_case("none", st), run_case("synergistic", st)
    assert none["restarted"] and both["restarted"]
    assert none["spin"] and none["rho_a_min"] == pytest.approx(1.0)
    assert abs(none["peak_beta_deg"]) > 20.0
    assert not both["spin"] and both["status"] == "running"
    assert abs(both["peak_beta_deg"]) < 10.0 and both["rho_a_min"] < 0.9
    assert np.isfinite(both["exit_v_mps"])  # it left the corner


def test_without_the_restart_command_the_cold_car_holds_the_corner() -> None:
    """The same corner at safety-car pace and no restart (the apex is never reached within
    the case): no spin, so the acceleration command is what spins the car."""
    st = SpinSettings(duration_s=5.0, lead_m=180.0)
    row = run_case("none", st)
    assert not row["restarted"] and not row["spin"]
    assert abs(row["peak_beta_deg"]) < 2.0


def test_the_corner_is_the_racing_lines_tightest_point() -> None:
    from benchmarks.spin import _line

    track = load_track("yas_north")
    line = _line(track)
    c = tightest(track, line)
    assert c.radius_m == pytest.approx(1.0 / np.max(np.abs(line[:, 6])))
    assert 0.0 <= c.s < track.L and c.v_line > 10.0


def test_clear_errors_for_bad_settings() -> None:
    with pytest.raises(ValueError, match="unknown mechanism"):
        SpinSettings(mechanisms=("aggressive",))
    with pytest.raises(ValueError, match="pace"):
        SpinSettings(pace=1.5)
