"""The lap-time surface over tire temperature × μ (benchmarks/conditions.py)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.conditions import ConditionsSettings, lap_surface


def test_the_lap_is_a_function_of_rho_a_and_fastest_at_the_optimum() -> None:
    st = ConditionsSettings(
        temp_min_c=30.0, temp_max_c=90.0, temp_step_c=30.0, mu_min=0.8, mu_max=1.0, mu_step=0.1
    )
    s = lap_surface(st)
    assert s.lap_s.shape == (3, 3) == s.rho_a.shape
    # ρ_a = μ ψ(T̄): 1 at μ = 1 and 90 °C, less elsewhere; a smaller ρ_a is a slower lap
    assert s.rho_a[2, 2] == pytest.approx(1.0)
    order = np.argsort(s.rho_a.ravel())
    assert np.all(np.diff(s.lap_s.ravel()[order]) <= 1e-9)
    assert s.lap_s[2, 2] == pytest.approx(s.lap_s.min())
    # at the optimum the world model's ψ and the plant's f_T agree
    assert s.plant_lap_s[2, 2] == pytest.approx(s.lap_s[2, 2])
    assert s.plant_factor[0, 2] == pytest.approx(0.8)


def test_clear_errors_for_a_bad_grid() -> None:
    with pytest.raises(ValueError, match="temp"):
        ConditionsSettings(temp_min_c=90.0, temp_max_c=30.0)
    with pytest.raises(ValueError, match="mu"):
        ConditionsSettings(mu_step=0.0)
