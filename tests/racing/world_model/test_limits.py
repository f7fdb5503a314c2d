"""S3.2 physical-limit indicators against hand-computed values and the plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racing.sim import Vehicle
from racing.vehicle import Envelope, EnvelopeGrid, VehicleParams, single_track_fit
from racing.world_model import (
    LimitSettings,
    eta_control,
    eta_env,
    eta_lim,
    eta_stability,
    eta_tire,
    limit_utilization,
    r_des,
    stability_factor,
)


def test_eta_tire_hand_value() -> None:
    s_x = [0.05, -0.20, 0.0, 0.10]
    s_y = [0.02, 0.01, -0.15, 0.0]
    # per tire max(|s_x| / 0.1, |s_y| / 0.1) = 0.5, 2.0, 1.5, 1.0 -> mean 1.25
    assert float(eta_tire(s_x, s_y)) == pytest.approx(1.25)
    st = LimitSettings(s_x_th=0.2, s_y_th=0.05)
    # max(0.25, 0.4), max(1.0, 0.2), max(0, 3.0), max(0.5, 0) -> mean 1.225
    assert float(eta_tire(s_x, s_y, st)) == pytest.approx(1.225)


def test_eta_tire_clips_at_two_and_broadcasts() -> None:
    s_x = np.array([[0.0] * 4, [0.5] * 4, [0.05] * 4])  # (3, 4)
    out = eta_tire(s_x, 0.0)
    assert out.shape == (3,)
    assert np.allclose(out, [0.0, 2.0, 0.5])
    with pytest.raises(ValueError, match="4 tires"):
        eta_tire([0.1, 0.1], [0.0, 0.0])


def test_eta_control_hand_value_and_clip() -> None:
    assert float(eta_control(0.25, -3.0)) == pytest.approx(1.5)  # max(0.5, 1.5)
    assert float(eta_control(-0.4, 1.0)) == pytest.approx(0.8)  # max(0.8, 0.5)
    assert np.allclose(eta_control([0.0, 5.0], [0.0, 0.0]), [0.0, 2.0])


def test_r_des_hand_value() -> None:
    v, d = 20.0, 0.05
    expected = v / 3.0 * math.tan(d) / (1.0 + 3.73e-5 * v * v)
    assert float(r_des(v, d)) == pytest.approx(expected)
    assert float(r_des(0.0, 0.1)) == 0.0
    assert float(r_des(30.0, -0.02)) == pytest.approx(-float(r_des(30.0, 0.02)))
    neutral = LimitSettings(K=0.0, L=2.5)
    assert float(r_des(10.0, 0.1, neutral)) == pytest.approx(4.0 * math.tan(0.1))


def test_eta_stability_hand_value_and_clip() -> None:
    v, d = 20.0, 0.05
    rd = float(r_des(v, d))
    assert float(eta_stability(rd + 0.05, v, d)) == pytest.approx(0.5)
    assert float(eta_stability(rd - 0.03, v, d)) == pytest.approx(0.3)
    assert float(eta_stability(rd + 1.0, v, d)) == 2.0
    out = eta_stability(np.zeros(5), np.linspace(10, 50, 5), 0.0)
    assert out.shape == (5,) and np.all(out == 0.0)


def test_eta_lim_is_the_max_of_three() -> None:
    out = eta_lim([0.2, 1.5, 0.1], [0.9, 0.3, 0.1], [0.4, 0.2, 2.0])
    assert np.allclose(out, [0.9, 1.5, 2.0])


def test_limit_utilization_collects_every_part() -> None:
    grid = EnvelopeGrid(
        speeds=np.array([0.0, 70.0]),
        a_x_max_acc=np.array([10.0, 10.0]),
        a_x_max_dec=np.array([20.0, 20.0]),
        a_y_max=np.array([20.0, 20.0]),
        c=np.array([2.0, 2.0]),
    )
    env = Envelope(grid)
    s_x = np.array([[0.05, 0.05, 0.08, 0.08], [0.0, 0.0, 0.0, 0.0]])
    s_y = np.array([[0.02, 0.02, 0.03, 0.03], [0.12, 0.12, 0.12, 0.12]])
    u = limit_utilization(
        s_x=s_x,
        s_y=s_y,
        e_y=[0.1, 0.6],
        e_v=[0.5, 0.0],
        r=[0.3, 0.0],
        v_x=[30.0, 30.0],
        delta_fb=[0.03, 0.0],
        envelope=env,
        a_x=[-12.0, 0.0],
        a_y=[16.0, 10.0],
    )
    assert np.allclose(u.eta_tire, [0.65, 1.2])
    assert np.allclose(u.eta_control, [0.25, 1.2])
    rd = float(r_des(30.0, 0.03))
    assert np.allclose(u.r_des, [rd, 0.0])
    assert np.allclose(u.eta_stability, [abs(0.3 - rd) / 0.1, 0.0])
    assert np.allclose(u.eta_lim, np.maximum.reduce([u.eta_tire, u.eta_control, u.eta_stability]))
    assert u.eta_env is not None
    assert np.allclose(u.eta_env, [0.6**2 + 0.8**2, 0.25])
    assert np.allclose(u.eta_env, eta_env(env, [-12.0, 0.0], [16.0, 10.0], 30.0))
    with pytest.raises(ValueError, match="together"):
        limit_utilization(s_x=s_x, s_y=s_y, e_y=0, e_v=0, r=0, v_x=1, delta_fb=0, a_x=0.0)
    no_env = limit_utilization(s_x=s_x, s_y=s_y, e_y=0, e_v=0, r=0, v_x=1, delta_fb=0)
    assert no_env.eta_env is None


def test_default_K_is_the_plant_stability_factor() -> None:
    f = single_track_fit(vx=40.0)
    K = stability_factor(f.m, f.l_f, f.l_r, f.C_f, f.C_r)
    assert K > 0.0  # the plant understeers
    st = LimitSettings()
    assert math.isclose(st.K, K, rel_tol=0.01)
    assert VehicleParams().L == st.L


def test_steady_cornering_of_the_plant_is_stable() -> None:
    """In a gentle steady turn the plant's yaw rate is r^des: η_stability ≈ 0."""
    car = Vehicle(VehicleParams())
    v, delta = 30.0, 0.01
    car.reset(vx=v, delta=delta, T_tire_c=90.0)
    for _ in range(round(4.0 / car.dt)):
        res = car.step(2.0 * (v - car.state[3]), delta)
    assert abs(res.r - float(r_des(res.vx, res.delta))) < 0.05 * abs(res.r)
    assert float(eta_stability(res.r, res.vx, res.delta)) < 0.2
    tire = eta_tire(res.s_x, res.alpha)
    assert 0.0 < float(tire) < 0.5  # far from the tire peaks


def test_settings_fail_loudly() -> None:
    with pytest.raises(ValueError, match="r_th"):
        LimitSettings(r_th=0.0)
    with pytest.raises(ValueError, match="K"):
        LimitSettings(K=math.nan)
