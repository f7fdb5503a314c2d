"""VehicleParams and the static wheel loads (racing/vehicle/params.py)."""

from __future__ import annotations

import pytest

from racing.vehicle import VehicleParams, wheel_loads

G = 9.81


def test_params_validate() -> None:
    p = VehicleParams()
    assert abs(p.L - 3.0) < 1e-12
    with pytest.raises(ValueError, match="m must"):
        VehicleParams(m=-1.0)
    with pytest.raises(ValueError, match="200"):
        VehicleParams(dt=0.01)
    with pytest.raises(ValueError, match="brake_balance_f"):
        VehicleParams(brake_balance_f=1.5)
    with pytest.raises(ValueError, match="shape factor"):
        VehicleParams(C_y=2.5)


def test_wheel_loads_balance_and_transfer_direction() -> None:
    p = VehicleParams()
    for vx, a_x, a_y in [(0.0, 0.0, 0.0), (50.0, -20.0, 10.0), (30.0, 8.0, -15.0)]:
        Fz = wheel_loads(p, vx, a_x, a_y)
        F_down = 0.5 * p.rho_air * p.C_lA * vx * vx
        assert sum(Fz) == pytest.approx(p.m * G + F_down)
    fl, fr, rl, rr = wheel_loads(p, 40.0, 0.0, 15.0)  # left turn loads the right side
    assert fr > fl and rr > rl
    brake = wheel_loads(p, 40.0, -25.0, 0.0)
    accel = wheel_loads(p, 40.0, 8.0, 0.0)
    assert brake[0] > accel[0] and brake[2] < accel[2]
