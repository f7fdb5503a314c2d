"""Open-loop manoeuvres of the simulator plant against its documented limits (docs/simulator.md)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from racing.sim import N_X, STATE_NAMES, Vehicle, VehicleStepResult, ggv_envelope
from racing.vehicle import VehicleParams, single_track_fit, wheel_loads
from racing.vehicle.tire import grip_temperature_factor, load_sensitive_mu

G = 9.81


def _run(car: Vehicle, a_x_cmd: float, delta_cmd: float, seconds: float) -> VehicleStepResult:
    res = None
    for _ in range(round(seconds / car.dt)):
        res = car.step(a_x_cmd, delta_cmd)
    assert res is not None
    return res


def _steer_ramp_peak_ay(
    v0: float,
    rate: float,
    delta_end: float,
    *,
    params: VehicleParams | None = None,
    mu: float = 1.0,
    T_tire_c: float = 90.0,
) -> tuple[float, VehicleStepResult]:
    """Slow steer ramp at constant speed (P speed hold); peak |a_y| and the last step."""
    car = Vehicle(params, mu=mu)
    car.reset(vx=v0, T_tire_c=T_tire_c)
    peak = 0.0
    res = None
    for k in range(round(delta_end / rate / car.dt)):
        res = car.step(2.0 * (v0 - car.state[3]), rate * k * car.dt)
        peak = max(peak, abs(res.a_y))
        assert all(math.isfinite(v) for v in car.state)
        if res.vx < 0.6 * v0 or abs(res.vy) > 0.3 * res.vx + 1.0:  # spun or ploughed off
            break
    assert res is not None
    return peak, res


@pytest.fixture(scope="module")
def ramp_peaks() -> dict[float, float]:
    """Peak |a_y| of a steady-state steer ramp at 20, 40 and 60 m/s (dry, 90 °C)."""
    plan = {20.0: (0.01, 0.25), 40.0: (0.005, 0.12), 60.0: (0.003, 0.08)}
    return {v: _steer_ramp_peak_ay(v, rate, end)[0] for v, (rate, end) in plan.items()}


# ---------------------------------------------------------------- state layout and tire use


def test_state_layout() -> None:
    assert len(STATE_NAMES) == N_X == 19


def test_plant_friction_matches_tire_functions() -> None:
    p = VehicleParams()
    car = Vehicle(p, mu=0.8)
    car.reset(vx=45.0, T_tire_c=(30.0, 60.0, 95.0, 150.0))
    res = car.step(-5.0, 0.05)
    for i in range(4):
        f_T = grip_temperature_factor((30.0, 60.0, 95.0, 150.0)[i], p.T_opt_c, p.k_T, p.f_T_min)
        mu_load = load_sensitive_mu(res.F_z[i], p.mu0, p.p_D2, p.F_z0)
        assert res.mu_tire[i] == pytest.approx(0.8 * f_T * mu_load, rel=1e-12)
    assert wheel_loads(p, 45.0, 0.0, 0.0) == pytest.approx(res.F_z)  # lags start at 0


# ---------------------------------------------------------------- standstill and robustness


def test_standstill_zero_command_stays_put_exactly() -> None:
    car = Vehicle()
    car.reset()
    res = _run(car, 0.0, 0.0, 5.0)
    x = car.state
    assert np.all(np.isfinite(x))
    moving = [STATE_NAMES.index(n) for n in ("X", "Y", "psi", "vx", "vy", "r", "omega_rl")]
    assert np.all(x[moving] == 0.0)
    assert res.s_x == (0.0, 0.0, 0.0, 0.0) and res.alpha == (0.0, 0.0, 0.0, 0.0)


def test_standstill_brake_and_steer_stays_put() -> None:
    car = Vehicle()
    car.reset()
    _run(car, -10.0, 0.3, 3.0)
    x = car.state
    assert np.all(x[:6] == 0.0)
    assert x[STATE_NAMES.index("delta")] == pytest.approx(0.3)


def test_start_from_rest_and_stop_to_rest() -> None:
    car = Vehicle()
    car.reset()
    res = _run(car, 5.0, 0.0, 3.0)
    assert 12.0 < res.vx < 15.5
    vmin = math.inf
    for _ in range(round(5.0 / car.dt)):
        res = car.step(-15.0, 0.0)
        vmin = min(vmin, res.vx)
    assert vmin > -0.05  # no rolling backwards out of a stop
    assert res.vx == pytest.approx(0.0, abs=1e-9)
    assert res.omega == (0.0, 0.0, 0.0, 0.0)
    X_stop = res.X
    res = _run(car, -15.0, 0.0, 1.0)
    assert abs(res.X - X_stop) < 1e-9


def test_random_abuse_stays_finite() -> None:
    rng = np.random.default_rng(7)
    for trial in range(6):
        car = Vehicle(mu=float(rng.choice([0.5, 1.0, 1.2])))
        car.reset(vx=float(rng.uniform(0.0, 70.0)), T_tire_c=float(rng.uniform(20.0, 150.0)))
        for _ in range(20):
            _run(car, float(rng.uniform(-35, 20)), float(rng.uniform(-0.4, 0.4)), 0.4)
            assert np.all(np.isfinite(car.state)), trial


def test_non_finite_command_rejected() -> None:
    car = Vehicle()
    with pytest.raises(ValueError, match="non-finite"):
        car.step(float("nan"), 0.0)
    with pytest.raises(ValueError):
        car.mu = 0.0


# ---------------------------------------------------------------- documented limits


def test_full_power_reaches_top_speed_about_70() -> None:
    car = Vehicle()
    car.reset()
    res = _run(car, 12.0, 0.0, 60.0)
    assert res.vx == pytest.approx(70.0, abs=3.0)
    assert abs(res.a_x) < 0.05  # drag/power balance reached
    assert res.T_drive * 0.5 * (res.omega[2] + res.omega[3]) == pytest.approx(
        car.params.eta_drive * car.params.P_max, rel=1e-6
    )


def test_full_braking_from_70_peaks_near_3g_and_stops() -> None:
    car = Vehicle()
    car.reset(vx=70.0, T_tire_c=90.0)
    peak, v_at_peak = 0.0, 0.0
    res = None
    for _ in range(round(8.0 / car.dt)):
        res = car.step(-40.0, 0.0)
        if -res.a_x > peak:
            peak, v_at_peak = -res.a_x, res.vx
    assert res is not None
    assert peak == pytest.approx(3.0 * G, abs=1.5)
    assert v_at_peak > 55.0  # braking capability is highest at high speed (downforce)
    assert res.vx == pytest.approx(0.0, abs=1e-6)


def test_acceleration_about_1g_at_mid_speed() -> None:
    car = Vehicle()
    car.reset(vx=30.0, T_tire_c=90.0)
    peak = max(car.step(12.0, 0.0).a_x for _ in range(round(1.0 / car.dt)))
    assert peak == pytest.approx(G, abs=1.0)
    car.reset(vx=60.0, T_tire_c=90.0)
    peak_60 = max(car.step(12.0, 0.0).a_x for _ in range(round(1.0 / car.dt)))
    assert peak_60 < 0.5 * peak  # power-limited at high speed


def test_steer_ramp_peak_lateral_grows_with_speed(ramp_peaks: dict[float, float]) -> None:
    assert ramp_peaks[60.0] == pytest.approx(26.0, abs=2.0)
    assert ramp_peaks[20.0] < ramp_peaks[40.0] < ramp_peaks[60.0]
    assert ramp_peaks[20.0] < 20.0  # little downforce at low speed


def test_steady_left_turn_signs_follow_conventions() -> None:
    car = Vehicle()
    car.reset(vx=30.0)
    res = _run(car, 0.0, 0.02, 3.0)
    assert res.r > 0.0 and res.a_y > 0.0
    assert all(a > 0.0 for a in res.alpha) and all(f > 0.0 for f in res.F_y)
    assert res.F_z[1] > res.F_z[0] and res.F_z[3] > res.F_z[2]


def test_road_friction_scales_grip(ramp_peaks: dict[float, float]) -> None:
    wet, _ = _steer_ramp_peak_ay(40.0, 0.005, 0.12, mu=0.7)
    assert 0.6 * ramp_peaks[40.0] < wet < 0.8 * ramp_peaks[40.0]
    env_dry = ggv_envelope(speeds=[40.0], n_angles=8)
    env_wet = ggv_envelope(speeds=[40.0], n_angles=8, mu=0.7)
    assert env_wet.a_y_max[0] < 0.75 * env_dry.a_y_max[0]


def test_tire_temperature_changes_grip_as_documented() -> None:
    frozen = dataclasses.replace(VehicleParams(), C_th=1e15)  # hold temperatures fixed
    warm, _ = _steer_ramp_peak_ay(40.0, 0.005, 0.12, params=frozen, T_tire_c=90.0)
    cold, _ = _steer_ramp_peak_ay(40.0, 0.005, 0.12, params=frozen, T_tire_c=40.0)
    f_cold = grip_temperature_factor(40.0, 90.0, frozen.k_T, frozen.f_T_min)
    assert cold / warm == pytest.approx(f_cold, abs=0.03)


def test_tires_heat_in_corners_and_cool_on_straights() -> None:
    car = Vehicle()
    car.reset(vx=40.0, T_tire_c=60.0)
    res = _run(car, 2.0 * (40.0 - car.state[3]), 0.06, 10.0)  # hard left corner
    assert min(res.T_tire_c) > 60.0
    assert res.T_tire_c[1] > res.T_tire_c[0]  # outside (right) front works hardest
    car.reset(vx=60.0, T_tire_c=120.0)
    res = _run(car, 0.0, 0.0, 10.0)
    assert max(res.T_tire_c) < 120.0


# ---------------------------------------------------------------- actuators


def test_steering_delay_lag_and_rate_limit() -> None:
    p = VehicleParams()
    car = Vehicle(p)
    car.reset(vx=20.0)
    deltas = [car.step(0.0, 0.2).delta for _ in range(400)]
    assert all(d == 0.0 for d in deltas[: p.delay_steps])
    assert deltas[p.delay_steps] > 0.0
    steps = np.diff([0.0, *deltas])
    assert np.all(np.abs(steps) <= p.delta_rate_max * p.dt * (1 + 1e-12))
    assert np.max(np.abs(steps)) == pytest.approx(p.delta_rate_max * p.dt)  # rate-limited
    assert deltas[-1] == pytest.approx(0.2, abs=1e-3)
    res = _run(car, 0.0, 1.0, 2.0)
    assert res.delta == pytest.approx(p.delta_max) and res.delta_cmd == p.delta_max


def test_delay_line_holds_commands() -> None:
    p = VehicleParams()
    car = Vehicle(p)
    car.reset(vx=20.0)
    cmds = [0.1 * k for k in range(20)]
    applied = [car.step(a, 0.0).a_x_cmd for a in cmds]
    assert applied[p.delay_steps :] == cmds[: len(cmds) - p.delay_steps]
    assert car.pending_commands.shape == (p.delay_steps, 2)
    assert list(car.pending_commands[:, 0]) == cmds[-p.delay_steps :]
    no_delay = Vehicle(dataclasses.replace(p, delay_steps=0))
    assert no_delay.step(1.5, 0.0).a_x_cmd == 1.5


def test_zero_command_holds_speed() -> None:
    car = Vehicle()
    car.reset(vx=40.0)
    res = _run(car, 0.0, 0.0, 5.0)
    assert res.vx == pytest.approx(40.0, abs=0.5)


# ---------------------------------------------------------------- integration properties


def test_deterministic_bit_identical() -> None:
    rng = np.random.default_rng(3)
    cmds = np.column_stack([rng.uniform(-20, 10, 3000), rng.uniform(-0.2, 0.2, 3000)])

    def trajectory() -> np.ndarray:
        car = Vehicle(mu=0.9)
        car.reset(vx=35.0, T_tire_c=70.0)
        out = []
        for a, d in cmds:
            car.step(float(a), float(d))
            out.append(car.state)
        return np.array(out)

    assert np.array_equal(trajectory(), trajectory())


def test_set_state_round_trip() -> None:
    p = dataclasses.replace(VehicleParams(), delay_steps=0)
    car = Vehicle(p)
    car.reset(vx=25.0, r=0.1)
    _run(car, 3.0, 0.05, 1.0)
    x = car.state
    car.step(1.0, 0.0)
    other = Vehicle(p)
    other.set_state(x)
    other.step(1.0, 0.0)
    assert np.array_equal(other.state, car.state)
    with pytest.raises(ValueError):
        car.set_state(np.zeros(5))


def test_coasting_decelerates_and_loses_energy() -> None:
    p = dataclasses.replace(VehicleParams(), ff_resistances=False)  # a_x_cmd = 0 -> no torque
    car = Vehicle(p)
    car.reset(vx=60.0)

    def energy() -> float:
        x = car.state
        wheels = 0.5 * (p.I_wf * (x[6] ** 2 + x[7] ** 2) + p.I_wr * (x[8] ** 2 + x[9] ** 2))
        return 0.5 * p.m * (x[3] ** 2 + x[4] ** 2) + 0.5 * p.I_z * x[5] ** 2 + wheels

    e_prev, v_prev = energy(), 60.0
    decel_60 = None
    for k in range(round(10.0 / car.dt)):
        res = car.step(0.0, 0.0)
        e = energy()
        assert e <= e_prev and res.vx <= v_prev
        e_prev, v_prev = e, res.vx
        if k == 40:
            decel_60 = -res.a_x
    assert v_prev < 45.0
    F_down = 0.5 * p.rho_air * p.C_lA * 60.0**2
    expected = (0.5 * p.rho_air * p.C_dA * 60.0**2 + p.C_rr * (p.m * G + F_down)) / p.m
    assert decel_60 == pytest.approx(expected, rel=0.1)


# ---------------------------------------------------------------- single-track fit and ggv


def test_single_track_fit_matches_small_steer_response() -> None:
    v = 40.0
    fit = single_track_fit(vx=v)
    assert (fit.m, fit.l_f, fit.l_r) == (760.0, 1.65, 1.35)
    assert fit.C_r > fit.C_f > 0.0
    car = Vehicle()
    car.reset(vx=v, T_tire_c=90.0)
    res = _run(car, 0.0, 0.01, 4.0)
    L = fit.l_f + fit.l_r
    K_us = fit.m / L * (fit.l_r / fit.C_f - fit.l_f / fit.C_r)  # understeer gradient
    r_linear = v / (L + K_us * v * v) * 0.01
    assert res.r == pytest.approx(r_linear, rel=0.05)


def test_ggv_envelope_shape_and_trends(ramp_peaks: dict[float, float]) -> None:
    env = ggv_envelope(speeds=[20.0, 40.0, 60.0], n_angles=24)
    assert env.speeds.shape == (3,) and env.angles.shape == (24,)
    assert env.ax.shape == env.ay.shape == (3, 24)
    assert np.all(np.diff(env.a_y_max) > 0) and np.all(np.diff(env.a_x_dec_max) > 0)
    assert env.a_x_acc_max[2] < env.a_x_acc_max[0]
    assert env.ax[:, 0] == pytest.approx(env.a_x_acc_max)
    assert env.ay[:, 6] == pytest.approx(env.a_y_max)  # angles[6] = pi/2
    # the quasi-steady bound sits just above what the plant reaches in a steer ramp
    for i, v in enumerate(env.speeds):
        assert 1.0 <= env.a_y_max[i] / ramp_peaks[float(v)] < 1.10
    assert np.all((env.c > 1.0) & (env.c < 5.0))
