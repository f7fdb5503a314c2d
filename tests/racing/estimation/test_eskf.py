import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import chi2

from racing.estimation import (
    Eskf,
    EskfSettings,
    Kind,
    Measurement,
    NavState,
    huber_weight,
    predict,
    propagate,
    residual,
    so3,
)
from racing.estimation.measurements import N_ERR

from .synthetic import DT, LEVER_GNSS, gnss, heading, optical, start_state, trajectory


def _boxminus(a: NavState, b: NavState) -> np.ndarray:
    """a ⊟ b (18,): the error state that takes b to a."""
    D = b.R.T @ a.R
    theta = math.acos(max(-1.0, min(1.0, (np.trace(D) - 1.0) / 2.0)))
    w = np.array([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]]) / 2.0
    if theta > 1e-9:
        w *= theta / math.sin(theta)
    return np.concatenate((w, a.p - b.p, a.v - b.v, a.b_g - b.b_g, a.b_a - b.b_a, a.g - b.g))


def _perturbed(x: NavState, dx: np.ndarray) -> NavState:
    y = x.copy()
    y.inject(dx)
    return y


def test_transition_jacobian_against_finite_differences() -> None:
    st = EskfSettings()
    x = start_state()
    omega, acc = np.array([0.01, -0.02, 0.4]), np.array([2.0, 11.0, 9.7])
    dt = 0.01
    nxt, F, _ = propagate(x, omega, acc, dt, st)
    eps = 1e-6
    for i in range(N_ERR):
        d = np.zeros(N_ERR)
        d[i] = eps
        plus, _, _ = propagate(_perturbed(x, d), omega, acc, dt, st)
        minus, _, _ = propagate(_perturbed(x, -d), omega, acc, dt, st)
        col = (_boxminus(plus, nxt) - _boxminus(minus, nxt)) / (2 * eps)
        np.testing.assert_allclose(col, F[:, i], atol=2e-6, err_msg=f"column {i}")


@pytest.mark.parametrize(
    "meas",
    [
        Measurement(
            "gnss_pos", "gnss", Kind.position, 0.0, np.zeros(3), np.ones(3), lever=LEVER_GNSS
        ),
        Measurement(
            "lidar_pos",
            "lidar",
            Kind.position,
            0.0,
            np.zeros(2),
            np.ones(2),
            lever=LEVER_GNSS,
            axes=(0, 1),
        ),
        Measurement("gnss_psi", "gnss", Kind.yaw, 0.0, np.zeros(1), np.ones(1)),
        Measurement(
            "optical_v", "kis", Kind.body_velocity, 0.0, np.zeros(2), np.ones(2), axes=(0, 1)
        ),
    ],
    ids=lambda m: m.name,
)
def test_measurement_jacobians_against_finite_differences(meas: Measurement) -> None:
    x = start_state()
    x.R = x.R @ so3.exp(np.array([0.05, -0.03, 0.0]))
    _h, H = predict(meas, x)
    eps = 1e-6
    for i in range(N_ERR):
        d = np.zeros(N_ERR)
        d[i] = eps
        hp, _ = predict(meas, _perturbed(x, d))
        hm, _ = predict(meas, _perturbed(x, -d))
        np.testing.assert_allclose((hp - hm) / (2 * eps), H[:, i], atol=1e-6, err_msg=f"col {i}")


def _start(f: Eskf, s0, std=None) -> None:  # type: ignore[no-untyped-def]
    x = s0.x
    f.initialize(
        s0.t, x.R, x.p, x.v, omega_m=s0.omega_m, a_m=s0.a_m, std=std, b_g=x.b_g, b_a=x.b_a, g=x.g
    )


def test_noise_free_trajectory_gives_no_error() -> None:
    traj = trajectory(800)
    f = Eskf()
    _start(f, traj[0])
    for k, s in enumerate(traj[1:], start=1):
        f.on_imu(s.t, s.omega_m, s.a_m)
        if k % 10 == 0:  # GNSS and heading 60 ms late, optical on time
            late = traj[k - 12] if k >= 12 else s
            f.add(gnss(late))
            f.add(heading(late))
        if k % 2 == 0:
            f.add(optical(s))
    f.flush()
    err = _boxminus(f.x, traj[-1].x)
    assert np.abs(err).max() < 1e-9, err


def _run(settings: EskfSettings, traj, measurements, *, delay_steps: int = 0) -> Eskf:  # type: ignore[no-untyped-def]
    """Feed ``traj``; each measurement list of step k arrives ``delay_steps`` later."""
    f = Eskf(settings)
    _start(f, traj[0])
    for k, s in enumerate(traj[1:], start=1):
        f.on_imu(s.t, s.omega_m, s.a_m)
        j = k - delay_steps
        if j >= 1:
            for m in measurements.get(j, ()):
                f.add(m)
        if delay_steps == 0:
            f.flush()  # in time order: fused at its own node, right now
    for j in range(len(traj) - delay_steps, len(traj)):  # what was still in flight
        for m in measurements.get(j, ()) if delay_steps else ():
            f.add(m)
    f.flush()
    return f


def _noisy_measurements(traj, seed: int, *, every=(10, 2)) -> dict[int, list[Measurement]]:  # type: ignore[no-untyped-def]
    """GNSS + heading every ``every[0]`` IMU samples, optical speed every ``every[1]``."""
    rng = np.random.default_rng(seed)
    out: dict[int, list[Measurement]] = {}
    for k, s in enumerate(traj):
        if k == 0:
            continue
        ms = []
        if k % every[0] == 0:
            ms += [gnss(s, rng=rng), heading(s, rng=rng)]
        if k % every[1] == 0:
            ms.append(optical(s, rng=rng))
        out[k] = ms
    return out


def test_delayed_measurement_at_its_node_equals_time_order() -> None:
    traj = trajectory(400, rng=np.random.default_rng(1))
    meas = _noisy_measurements(traj, 2)
    st = EskfSettings()
    in_order = _run(st, traj, meas)
    delayed = _run(st, traj, meas, delay_steps=12)
    np.testing.assert_allclose(_boxminus(delayed.x, in_order.x), 0.0, atol=1e-10)
    np.testing.assert_allclose(delayed.P, in_order.P, rtol=1e-8, atol=1e-14)
    # a small re-propagation budget spreads the work over samples, same result
    lazy = _run(EskfSettings(budget=3), traj, meas, delay_steps=12)
    np.testing.assert_allclose(_boxminus(lazy.x, in_order.x), 0.0, atol=1e-10)


def test_square_root_and_full_covariance_filters_agree() -> None:
    traj = trajectory(300, rng=np.random.default_rng(4))
    meas = _noisy_measurements(traj, 5)
    a = _run(EskfSettings(form="sqrt"), traj, meas, delay_steps=7)
    b = _run(EskfSettings(form="full"), traj, meas, delay_steps=7)
    np.testing.assert_allclose(_boxminus(a.x, b.x), 0.0, atol=1e-9)
    np.testing.assert_allclose(a.P, b.P, rtol=1e-6, atol=1e-13)


def test_filter_is_consistent_nees_within_chi_square_bounds() -> None:
    """Monte Carlo NEES of [δθ, δp, δv] (9 dof): truth driven by the noise the filter
    assumes, initial error drawn from P0; the average must lie in the two-sided 99.8% band."""
    # sparse fixes, so that the process noise matters: a filter that assumes a 3× smaller
    # IMU noise than the truth's fails this test
    st = EskfSettings(sigma_acc=0.4, sigma_gyro=0.01, init_sigma_p=0.05, init_sigma_v=0.05)
    n_runs, checkpoints = 24, (100, 250, 399)
    nees = {k: [] for k in checkpoints}
    std0 = st.initial_std()
    for run in range(n_runs):
        rng = np.random.default_rng(1000 + run)
        x0 = start_state()
        traj = trajectory(400, x0=_perturbed(x0, rng.normal(0.0, std0)), rng=rng, st=st)
        meas = _noisy_measurements(traj, 5000 + run, every=(40, 20))
        f = Eskf(st)
        f.initialize(
            0.0,
            x0.R,
            x0.p,
            x0.v,
            omega_m=traj[0].omega_m,
            a_m=traj[0].a_m,
            std=std0,
            b_g=x0.b_g,
            b_a=x0.b_a,
            g=x0.g,
        )
        for k, s in enumerate(traj[1:], start=1):
            f.on_imu(s.t, s.omega_m, s.a_m)
            for m in meas.get(k, ()):
                f.add(m)
            f.flush()
            if k in nees:
                e = _boxminus(traj[k].x, f.x)[:9]
                nees[k].append(float(e @ np.linalg.solve(f.P[:9, :9], e)))
    dof = 9 * n_runs
    lo, hi = chi2.ppf(0.001, dof) / n_runs, chi2.ppf(0.999, dof) / n_runs
    for k, values in nees.items():
        mean = float(np.mean(values))
        assert lo <= mean <= hi, f"NEES at step {k}: {mean:.2f} outside [{lo:.2f}, {hi:.2f}]"


def test_huber_weight_is_eq_supp_huber_weight() -> None:
    assert huber_weight(0.5, 2.0) == 1.0
    assert huber_weight(2.0, 2.0) == 1.0
    assert huber_weight(8.0, 2.0) == pytest.approx(0.25)
    # and the cost it comes from (eq. supp_huber_cost) has derivative w·r
    delta = 1.5
    for r in (0.3, 1.5, 4.0, 9.0):

        def cost(x: float) -> float:
            return 0.5 * x * x if x <= delta else delta * x - 0.5 * delta * delta

        d = (cost(r + 1e-6) - cost(r - 1e-6)) / 2e-6
        assert d == pytest.approx(huber_weight(r, delta) * r, rel=1e-5)


def test_an_outlier_is_down_weighted_and_a_gross_one_rejected() -> None:
    traj = trajectory(60)
    st = EskfSettings(huber_delta=3.0, gate=30.0, init_sigma_p=0.02, init_sigma_v=0.05)
    f = Eskf(st)
    _start(f, traj[0])
    for s in traj[1:40]:
        f.on_imu(s.t, s.omega_m, s.a_m)
    s = traj[39]
    good = gnss(s)
    f.add(dataclasses.replace(good, z=good.z + np.array([0.5, 0.0, 0.0])))
    (rep,) = f.flush()
    norm = math.sqrt(rep.nis)
    assert 3.0 < norm < 30.0 and rep.accepted
    assert rep.huber_weight == pytest.approx(3.0 / norm)
    moved = abs(f.x.p[0] - s.x.p[0])
    assert moved < 0.1  # a w = 1 update would have moved about half of the 0.5 m
    gross = dataclasses.replace(good, z=good.z + np.array([20.0, 0.0, 0.0]))
    f.add(gross)
    (rep,) = f.flush()
    assert not rep.accepted and "gated" in rep.reason
    assert f.counters.gated == 1


def test_measurement_older_than_the_history_is_discarded_and_counted() -> None:
    traj = trajectory(200)
    f = Eskf(EskfSettings(T_hist=0.1, N_max=40))
    _start(f, traj[0])
    for s in traj[1:]:
        f.on_imu(s.t, s.omega_m, s.a_m)
    f.add(gnss(traj[100]))  # 0.5 s old
    (rep,) = f.flush()
    assert not rep.accepted and rep.reason == "outside the history"
    assert f.counters.discarded_late == 1
    assert len(f.history) <= 21  # T_hist = 0.1 s at 200 Hz


def test_measurement_ahead_of_the_newest_imu_sample_waits_for_it() -> None:
    traj = trajectory(10)
    f = Eskf()
    _start(f, traj[0])
    f.add(optical(traj[1]))  # arrives before the IMU sample of its instant
    assert f.flush() == [] and len(f.pending) == 1
    reports = f.on_imu(traj[1].t, traj[1].omega_m, traj[1].a_m)
    assert [r.name for r in reports] == ["optical_v"] and not f.pending


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="positive"):
        EskfSettings(sigma_acc=-1.0)
    with pytest.raises(ValueError, match="gate"):
        EskfSettings(huber_delta=5.0, gate=4.0)
    with pytest.raises(ValueError, match="non-finite"):
        Measurement("x", "gnss", Kind.yaw, 0.0, np.array([math.nan]), np.ones(1))


def test_residual_wraps_headings() -> None:
    m = Measurement("gnss_psi", "gnss", Kind.yaw, 0.0, np.array([3.1]), np.ones(1))
    assert residual(m, np.array([-3.1]))[0] == pytest.approx(6.2 - 2 * math.pi)


def test_imu_must_move_forward() -> None:
    f = Eskf()
    f.initialize(1.0, np.eye(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="not after"):
        f.on_imu(1.0, np.zeros(3), np.array([0.0, 0.0, 9.81]))
    assert DT > 0
