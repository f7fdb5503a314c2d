"""The tire functions (racing/vehicle/tire.py): Magic Formula peak, combined slip, grip over
temperature."""

from __future__ import annotations

import numpy as np
import pytest

from racing.vehicle import VehicleParams
from racing.vehicle.tire import (
    combined_slip_forces,
    grip_temperature_factor,
    magic_formula,
    mf_B_from_peak,
)


@pytest.mark.parametrize(("C", "E", "peak"), [(1.5, 0.0, 0.1), (1.35, -0.5, 0.1), (1.9, 0.5, 0.2)])
def test_magic_formula_peak_where_asked(C: float, E: float, peak: float) -> None:
    B = mf_B_from_peak(C, E, peak)
    xs = np.linspace(0.0, 5 * peak, 20001)
    ys = np.array([magic_formula(float(x), B, C, E) for x in xs])
    assert xs[int(np.argmax(ys))] == pytest.approx(peak, rel=1e-3)
    assert ys.max() == pytest.approx(1.0, abs=1e-9)


def test_combined_slip_reduces_to_pure_and_stays_in_ellipse() -> None:
    p = VehicleParams()
    B_x = mf_B_from_peak(p.C_x, p.E_x, p.s_x_peak)
    B_y = mf_B_from_peak(p.C_y, p.E_y, p.alpha_peak)
    D_x, D_y = 5000.0, 4500.0
    args = (D_x, D_y, B_x, p.C_x, p.E_x, B_y, p.C_y, p.E_y, p.s_x_peak, p.alpha_peak)
    for s in (-0.5, -0.05, 0.02, 0.1, 1.0):
        F_x, F_y, _ = combined_slip_forces(s, 0.0, *args)
        assert F_x == pytest.approx(D_x * magic_formula(s, B_x, p.C_x, p.E_x))
        assert F_y == 0.0
    for a in (-0.3, -0.01, 0.05, 0.1):
        F_x, F_y, _ = combined_slip_forces(0.0, a, *args)
        assert F_y == pytest.approx(D_y * magic_formula(a, B_y, p.C_y, p.E_y))
        assert F_x == 0.0
    rng = np.random.default_rng(0)
    worst = 0.0
    for s, a in zip(rng.uniform(-1, 1, 2000), rng.uniform(-0.5, 0.5, 2000), strict=True):
        F_x, F_y, k = combined_slip_forces(float(s), float(a), *args)
        worst = max(worst, (F_x / D_x) ** 2 + (F_y / D_y) ** 2)
        assert k >= 0.0
        assert np.sign(F_x) == np.sign(s) and np.sign(F_y) == np.sign(a)
    assert worst <= 1.0 + 1e-12
    assert combined_slip_forces(0.0, 0.0, *args) == (0.0, 0.0, B_x * p.C_x * D_x)
    # peak of the ellipse is reached with both slips at the same fraction of their peak
    F_x, F_y, _ = combined_slip_forces(0.6 * p.s_x_peak, 0.8 * p.alpha_peak, *args)
    assert (F_x / D_x) ** 2 + (F_y / D_y) ** 2 == pytest.approx(1.0)


def test_grip_temperature_factor_peaks_at_optimum() -> None:
    p = VehicleParams()
    f = [grip_temperature_factor(T, p.T_opt_c, p.k_T, p.f_T_min) for T in range(0, 200, 5)]
    assert max(f) == 1.0 == grip_temperature_factor(90.0, p.T_opt_c, p.k_T, p.f_T_min)
    assert grip_temperature_factor(40.0, p.T_opt_c, p.k_T, p.f_T_min) == pytest.approx(0.9)
    assert min(f) >= p.f_T_min
