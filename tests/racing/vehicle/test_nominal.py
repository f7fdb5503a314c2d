"""Algorithm alg_nominal_ggv (E0) against closed forms and the plant; ρ_a and E_t (S4.3)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from racing.sim import ggv_envelope
from racing.sim.ggv import GGVEnvelope
from racing.vehicle import (
    AdaptiveFactor,
    DynamicsParams,
    Envelope,
    EnvelopeGrid,
    NominalEnvelope,
    NominalSettings,
    TireTemperatureWindow,
    VehicleParams,
    adaptive_factor,
    dynamics_params,
    nominal_envelope,
    online_envelope,
    rho_a,
    wheel_loads,
)
from racing.vehicle.nominal import (
    C_RULES,
    brake_limit,
    engine_limit,
    f_drag,
    tire_limit,
    vehicle_dynamics,
)
from racing.vehicle.tire import grip_temperature_factor

G = 9.81
PLANT_SPEEDS = np.arange(10.0, 71.0, 10.0)


def _friction_circle_car(mu0: float = 1.0) -> DynamicsParams:
    """No aero, no load transfer, equal friction circles, no torque/power limit.

    Drive and brake split like the static axle loads (l_r / L front), so every tire is
    used alike and the reachable set is the circle of radius μ g.
    """
    th = dynamics_params()
    return dataclasses.replace(
        th,
        h_cg=0.0,
        C_dA=0.0,
        C_lA=0.0,
        C_rr=0.0,
        I_wf=0.0,
        I_wr=0.0,
        p_D2=0.0,
        mu0=mu0,
        mu_x_ratio=1.0,
        P_max=math.inf,
        T_drive_max=math.inf,
        T_brake_max=math.inf,
        drive_share_f=th.l_r / th.L,
        brake_balance_f=th.l_r / th.L,
    )


@pytest.fixture(scope="module")
def car_E0() -> NominalEnvelope:
    return nominal_envelope()


@pytest.fixture(scope="module")
def plant_ggv() -> GGVEnvelope:
    return ggv_envelope(speeds=PLANT_SPEEDS, n_angles=8)


# ---- closed form ------------------------------------------------------------------------------
@pytest.mark.parametrize("rule", sorted(C_RULES))
@pytest.mark.parametrize("mu_ref", [1.0, 0.7])
def test_friction_circle_gives_mu_g_everywhere_and_c_2(rule: str, mu_ref: float) -> None:
    dR, dc = 0.02, 0.05
    nom = nominal_envelope(
        _friction_circle_car(),
        speeds=[0.0, 20.0, 60.0],
        n_dir=72,
        dR=dR,
        mu_ref=mu_ref,
        settings=NominalSettings(c_rule=rule, dc=dc),
    )
    a = mu_ref * G
    g = nom.E0
    assert g.mu_ref == mu_ref
    for lim in (g.a_x_max_acc, g.a_x_max_dec, g.a_y_max):
        assert np.all(lim <= a) and np.all(lim > a - dR)
    P = nom.points
    assert P.recorded.all() and not P.clipped.any()
    assert np.all(np.abs(np.hypot(P.a_x, P.a_y) - a) < dR)  # every direction reaches μ g
    assert np.all(np.abs(g.c - 2.0) <= dc + 1e-12)
    assert P.P_lim.shape == (3 * 72, 3)


def test_friction_circle_limits_follow_the_step() -> None:
    nom = nominal_envelope(_friction_circle_car(), speeds=[0.0, 10.0], dR=0.5)
    # R = 0, 0.5, ..., 9.5 pass (9.5 < 9.81), 10.0 fails: the last feasible radius is 9.5
    assert np.allclose(nom.E0.a_y_max, 9.5)
    assert np.allclose(nom.points.R, 9.5)


# ---- the blocks ------------------------------------------------------------------------------
def test_vehicle_dynamics_loads_match_the_plant_and_forces_balance() -> None:
    p = VehicleParams()
    th = dynamics_params(p)
    rng = np.random.default_rng(0)
    for _ in range(20):
        v, a_x, a_y = rng.uniform(0, 70), rng.uniform(-25, 10), rng.uniform(-25, 25)
        f = vehicle_dynamics(a_x - float(f_drag(v, th)), a_y, v, th)
        assert f.F_z.shape == (4,)
        assert np.allclose(f.F_z, wheel_loads(p, v, a_x, a_y), rtol=1e-12, atol=1e-9)
        F_drag = 0.5 * p.rho_air * p.C_dA * v * v
        assert math.isclose(f.F_x.sum(), p.m * a_x + F_drag, rel_tol=1e-9, abs_tol=1e-6)
        assert math.isclose(f.F_y.sum(), p.m * a_y, rel_tol=1e-9, abs_tol=1e-6)
        yaw = p.l_f * f.F_y[:2].sum() - p.l_r * f.F_y[2:].sum()
        assert abs(yaw) < 1e-6 * p.m * G  # lateral split holds yaw equilibrium


def test_vehicle_dynamics_broadcasts() -> None:
    th = dynamics_params()
    f = vehicle_dynamics(np.zeros((3, 5)), np.linspace(0, 10, 5), 40.0, th)
    assert f.F_x.shape == f.F_y.shape == f.F_z.shape == (3, 5, 4)
    assert tire_limit(f, th).shape == (3, 5, 4)


def test_drive_on_rear_and_brake_balance() -> None:
    p = VehicleParams()
    th = dynamics_params(p)
    f = vehicle_dynamics(5.0, 0.0, 30.0, th)  # drive: the fronts only roll
    assert np.all(f.F_x[:2] < 0.0) and np.all(f.F_x[2:] > 0.0)
    f = vehicle_dynamics(-20.0, 0.0, 30.0, th)  # brake: close to the torque balance
    front = f.F_x[:2].sum() / f.F_x.sum()
    assert abs(front - p.brake_balance_f) < 0.03


def test_tire_limit_flags_a_lifted_wheel() -> None:
    th = dynamics_params()
    f = vehicle_dynamics(0.0, 60.0, 0.0, th)  # far beyond rollover at rest
    assert np.isinf(tire_limit(f, th)[0]) and f.F_z[0] < 0.0


def test_engine_and_brake_limits_against_hand_values() -> None:
    p = VehicleParams()
    th = dynamics_params(p)
    v = 70.0
    q = 0.5 * p.rho_air * v * v
    F_res = q * p.C_dA + p.C_rr * (p.m * G + q * p.C_lA)
    m_eff = p.m + 2.0 * (p.I_wf + p.I_wr) / p.R_w**2
    a_eng = (p.eta_drive * p.P_max / v - F_res) / m_eff
    a_brk = (p.T_brake_max / p.R_w + F_res) / m_eff
    assert math.isclose(float(engine_limit(v, th)), a_eng, rel_tol=1e-12)
    assert math.isclose(float(brake_limit(v, th)), a_brk, rel_tol=1e-12)
    assert 29.0 < a_brk < 31.0  # ~3 g of the plant at high speed
    assert float(engine_limit(0.0, th)) > 0.0  # no power limit at rest
    assert float(f_drag(v, th)) == pytest.approx(-q * p.C_dA / p.m)


# ---- the real car against the plant ----------------------------------------------------------
def test_E0_pure_direction_limits_match_the_plant(
    car_E0: NominalEnvelope, plant_ggv: GGVEnvelope
) -> None:
    g = car_E0.E0
    i = np.searchsorted(g.speeds, PLANT_SPEEDS)
    assert np.allclose(g.speeds[i], PLANT_SPEEDS)
    for ours, theirs in (
        (g.a_x_max_acc[i], plant_ggv.a_x_acc_max),
        (g.a_x_max_dec[i], plant_ggv.a_x_dec_max),
        (g.a_y_max[i], plant_ggv.a_y_max),
    ):
        assert np.all(np.abs(ours - theirs) <= 0.02 * theirs + 0.03)


def test_E0_is_monotone_where_physics_says(car_E0: NominalEnvelope) -> None:
    g = car_E0.E0
    assert np.all(np.diff(g.a_y_max) > 0.0)  # downforce
    assert np.all(np.diff(g.a_x_max_dec) > 0.0)  # downforce and drag
    fast = g.speeds >= 20.0
    assert np.all(np.diff(g.a_x_max_acc[fast]) < 0.0)  # power and drag
    assert np.all(g.a_x_max_acc <= car_E0.a_x_max_eng + 1e-12)
    assert np.all(g.a_x_max_dec <= car_E0.a_x_max_brk + 1e-12)
    assert 29.0 < g.a_x_max_dec[-1] < 31.5  # brake-torque limited at 70 m/s
    assert np.all((g.c >= 1.0) & (g.c <= 5.0))


def test_recorded_points_are_the_last_feasible_radius(car_E0: NominalEnvelope) -> None:
    th, P = car_E0.theta_dyn, car_E0.points
    dR = 0.02
    assert P.recorded.all()
    for i in (0, 7, 14):
        v = float(P.speeds[i])
        c, s = np.cos(P.theta), np.sin(P.theta)
        for R, ok in ((P.R[i], True), (P.R[i] + dR, False)):
            f = vehicle_dynamics(R * c - float(f_drag(v, th)), R * s, v, th)
            inside = np.all(tire_limit(f, th) <= 0.0, axis=-1)
            assert np.all(inside == ok)
    # the limits are the points on the axes
    A = P.theta.size
    assert np.allclose(car_E0.E0.a_y_max, P.a_y[:, A // 4])
    assert np.allclose(car_E0.E0.a_x_max_acc, P.a_x[:, 0])
    assert np.allclose(car_E0.E0.a_x_max_dec, -P.a_x[:, A // 2])


def test_exponent_rules_order_and_enclose_reaches_every_point() -> None:
    speeds = [10.0, 40.0, 70.0]
    c = {r: nominal_envelope(speeds=speeds, settings=NominalSettings(c_rule=r)) for r in C_RULES}
    assert np.all(c["inscribe"].E0.c <= c["median"].E0.c)
    assert np.all(c["median"].E0.c <= c["enclose"].E0.c)
    nom = c["enclose"]
    env, P = Envelope(nom.E0), nom.points
    # one Δc more and every point that sets c is strictly inside
    bigger = Envelope(dataclasses.replace(nom.E0, c=nom.E0.c + nom.settings.dc))
    v = np.broadcast_to(P.speeds[:, None], P.a_x.shape)
    sets_c = np.isfinite(P.c_i)
    assert np.all(bigger.eta(P.a_x, P.a_y, v)[sets_c] < 1.0)
    assert np.any(env.eta(P.a_x, P.a_y, v)[sets_c] >= 1.0 - 1e-12)


def test_settings_fail_loudly() -> None:
    with pytest.raises(ValueError, match="enclose"):
        NominalSettings(c_rule="lsq")
    with pytest.raises(ValueError, match="multiple of 4"):
        nominal_envelope(n_dir=30)
    with pytest.raises(ValueError, match="R_max"):
        nominal_envelope(speeds=[0.0, 10.0], settings=NominalSettings(R_max=5.0))
    with pytest.raises(ValueError):
        nominal_envelope(speeds=[10.0, 5.0])
    with pytest.raises(ValueError):
        dataclasses.replace(dynamics_params(), brake_balance_f=1.5)


# ---- ρ_a and E_t --------------------------------------------------------------------------------
T_OPT4 = np.full(4, 90.0)


def test_rho_a_is_one_at_reference_conditions() -> None:
    assert rho_a(1.0, 1.0, T_OPT4, 0.0, lambda_wm=3.0) == 1.0


def test_rho_a_is_proportional_to_mu() -> None:
    mus = np.linspace(0.3, 1.3, 11)
    vals = np.array([rho_a(m, 1.0, T_OPT4, 0.1, lambda_wm=2.0) for m in mus])
    assert np.all(np.diff(vals) > 0.0)
    assert np.allclose(vals / mus, vals[0] / mus[0])
    assert rho_a(0.8, 0.8, T_OPT4, 0.0, lambda_wm=1.0) == pytest.approx(1.0)


def test_rho_a_peaks_in_the_temperature_window() -> None:
    temps = np.arange(20.0, 161.0, 1.0)
    vals = np.array([rho_a(1.0, 1.0, np.full(4, t), 0.0, lambda_wm=1.0) for t in temps])
    assert vals.max() == 1.0
    best = temps[vals == 1.0]
    assert best.min() >= 85.0 and best.max() <= 95.0 and 90.0 in best
    below, above = temps < 85.0, temps > 95.0
    assert np.all(np.diff(vals[below]) >= 0.0) and np.all(np.diff(vals[above]) <= 0.0)
    assert vals[0] < 0.9 and vals[-1] < 0.9 and vals.min() >= 0.6
    # the mean of the four tires is what counts
    assert rho_a(1.0, 1.0, [70.0, 110.0, 80.0, 100.0], 0.0, lambda_wm=1.0) == 1.0


def test_psi_follows_the_plant_grip_factor() -> None:
    p = VehicleParams()
    psi = TireTemperatureWindow()
    for t in np.arange(40.0, 141.0, 5.0):
        f_T = grip_temperature_factor(float(t), p.T_opt_c, p.k_T, p.f_T_min)
        assert abs(psi(float(t)) - f_T) <= 0.006


def test_rho_a_decreases_with_world_model_error() -> None:
    eps = np.linspace(0.0, 2.0, 9)
    vals = np.array([rho_a(1.0, 1.0, T_OPT4, float(e), lambda_wm=0.5) for e in eps])
    assert np.all(np.diff(vals) < 0.0)
    assert np.allclose(vals, np.exp(-0.5 * eps))
    assert rho_a(1.0, 1.0, T_OPT4, 5.0, lambda_wm=0.0) == 1.0


def test_adaptive_factor_parts_multiply() -> None:
    f = adaptive_factor(0.9, 1.0, [60.0, 62.0, 70.0, 72.0], 0.2, lambda_wm=1.5)
    assert isinstance(f, AdaptiveFactor)
    assert f.T_bar_c == 66.0
    psi = 1.0 - 5e-5 * (85.0 - 66.0) ** 2
    assert f.psi == pytest.approx(psi)
    assert f.rho_a == pytest.approx(0.9 * psi * math.exp(-0.3))
    custom = adaptive_factor(1.0, 1.0, T_OPT4, 0.0, lambda_wm=1.0, psi=lambda t: 0.5)
    assert custom.rho_a == 0.5


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mu": 0.0},
        {"mu_ref": -1.0},
        {"tire_temps_c": [90.0, 90.0]},
        {"eps_wm": -0.1},
        {"lambda_wm": -1.0},
    ],
)
def test_adaptive_factor_rejects_bad_inputs(kwargs: dict[str, object]) -> None:
    args: dict[str, object] = {
        "mu": 1.0,
        "mu_ref": 1.0,
        "tire_temps_c": T_OPT4,
        "eps_wm": 0.0,
        "lambda_wm": 1.0,
    }
    args.update(kwargs)
    with pytest.raises(ValueError):
        adaptive_factor(**args)  # type: ignore[arg-type]


def test_online_envelope_scales_as_eq_supp_online_envelope() -> None:
    E0 = EnvelopeGrid(
        speeds=np.array([0.0, 50.0]),
        a_x_max_acc=np.array([10.0, 6.0]),
        a_x_max_dec=np.array([17.0, 27.0]),
        a_y_max=np.array([16.0, 23.0]),
        c=np.array([2.0, 3.0]),
    )
    f = adaptive_factor(0.8, 1.0, [60.0] * 4, 0.1, lambda_wm=1.0)
    rho_e = (1.1, 1.05, 1.2)
    E = online_envelope(E0, f, rho_e=rho_e, mode_scale=0.9)
    assert isinstance(E, Envelope)
    lim = E.limits(25.0)
    k = f.rho_a * 0.9
    assert float(lim.a_x_dec) == pytest.approx(k * 1.1 * 22.0)
    assert float(lim.a_x_acc) == pytest.approx(k * 1.05 * 8.0)
    assert float(lim.a_y) == pytest.approx(k * 1.2 * 19.5)
    assert float(lim.c) == pytest.approx(2.5)  # the shape is not scaled
    assert (E.mu, E.psi_temp, E.tire_temp_c, E.eps_wm) == (0.8, f.psi, 60.0, 0.1)
    # η_env of a point scales accordingly: E0's boundary point is inside E_t iff factor ≥ 1
    assert float(E.eta(0.0, k * 1.2 * 19.5, 25.0)) == pytest.approx(1.0)
    assert online_envelope(E0).limits_at(25.0) == Envelope(E0).limits_at(25.0)
