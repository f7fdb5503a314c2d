"""The EKF tracker (S2.5): prediction, updates against known answers, Jacobians, gating,
Hungarian assignment, lifecycle and out-of-order measurements."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racing.perception import (
    LidarDetection,
    RadarDetection,
    Tracker,
    TrackerSettings,
    associate,
    ekf_update,
    kinematic_model,
    lidar_model,
    predict,
    radar_model,
)

ST = TrackerSettings()


def lidar(x: float, y: float, psi: float = 0.0, *, n: int = 200) -> LidarDetection:
    return LidarDetection(x, y, psi, 5.0, 1.9, 5.0, 1.9, math.hypot(x, y), n)


def radar(
    x: float, y: float, v_r: float, *, sensor: tuple[float, float] = (0.0, 0.0)
) -> RadarDetection:
    d = np.array([x - sensor[0], y - sensor[1]])
    u = d / np.linalg.norm(d)
    return RadarDetection(x, y, v_r, float(u[0]), float(u[1]), sensor[0], sensor[1], 5)


# ---- the filter's math ---------------------------------------------------------------------
def test_ekf_update_matches_the_hand_computed_answer() -> None:
    """Position update of a state whose p_x and v_x are correlated: S = 2, K = [½ 0 ½ 0 0]ᵀ."""
    x = np.array([0.0, 0.0, 10.0, 0.0, 0.0])
    P = np.diag([1.0, 1.0, 4.0, 4.0, 0.01])
    P[0, 2] = P[2, 0] = 1.0
    H = np.zeros((1, 5))
    H[0, 0] = 1.0
    x1, P1 = ekf_update(x, P, np.array([1.0]), H, np.array([[1.0]]))
    np.testing.assert_allclose(x1, [0.5, 0.0, 10.5, 0.0, 0.0])
    assert P1[0, 0] == pytest.approx(0.5)
    assert P1[0, 2] == pytest.approx(0.5)
    assert P1[2, 2] == pytest.approx(3.5)
    assert P1[1, 1] == pytest.approx(1.0) and P1[3, 3] == pytest.approx(4.0)


def test_lidar_update_of_a_diagonal_state_halves_the_variances() -> None:
    st = TrackerSettings(
        sigma_lidar_p=1.0,
        sigma_lidar_p_per_m=0.0,
        sigma_lidar_psi=0.1,
        n_ref=1,
        sigma_lidar_psi_min=0.1,
    )
    x = np.array([0.0, 0.0, 10.0, 0.0, 0.0])
    P = np.diag([1.0, 1.0, 4.0, 4.0, 0.01])
    det = LidarDetection(1.0, -2.0, 0.1, 5.0, 1.9, 5.0, 1.9, 0.0, 1)
    nu, H, R, _ = lidar_model(x, det, st, 5.0, 1.9)
    np.testing.assert_allclose(R, np.diag([1.0, 1.0, 0.01]), atol=1e-12)
    x1, P1 = ekf_update(x, P, nu, H, R)
    np.testing.assert_allclose(x1, [0.5, -1.0, 10.0, 0.0, 0.05], atol=1e-12)
    np.testing.assert_allclose(np.diag(P1), [0.5, 0.5, 4.0, 4.0, 0.005], atol=1e-12)


def test_lidar_heading_innovation_is_folded_by_pi() -> None:
    x = np.array([0.0, 0.0, 10.0, 0.0, 0.2])
    nu, *_ = lidar_model(x, lidar(0.0, 0.0, 0.2 + math.pi - 0.05), ST, 5.0, 1.9)
    assert nu[2] == pytest.approx(-0.05)


def _numeric_jacobian(h, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:  # type: ignore[no-untyped-def]
    cols = []
    for k in range(x.size):
        dx = np.zeros_like(x)
        dx[k] = eps
        cols.append((h(x + dx) - h(x - dx)) / (2 * eps))
    return np.column_stack(cols)


def test_radar_jacobian_matches_finite_differences() -> None:
    x = np.array([20.0, 3.0, 30.0, 2.0, 0.3])
    det = radar(17.0, 2.0, 29.0, sensor=(2.0, 0.0))
    _, H, _, z = radar_model(x, det, ST, 5.0, 1.9)
    np.testing.assert_allclose(
        H, _numeric_jacobian(lambda xx: z - radar_model(xx, det, ST, 5.0, 1.9)[0], x), atol=1e-6
    )


def test_radar_sees_the_faces_towards_the_sensor() -> None:
    """From straight behind only the rear face reflects: h_p is 2.5 m short of the centre."""
    x = np.array([30.0, 0.0, 20.0, 0.0, 0.0])
    nu, *_ = radar_model(x, radar(27.5, 0.0, 20.0), ST, 5.0, 1.9)
    np.testing.assert_allclose(nu, [0.0, 0.0, 0.0], atol=1e-12)


def test_kinematic_constraint_jacobian_and_value() -> None:
    x = np.array([0.0, 0.0, 20.0, 5.0, 0.1])
    nu, H, _ = kinematic_model(x, ST)
    assert nu[0] == pytest.approx(-(0.1 - math.atan2(5.0, 20.0)))
    h = lambda xx: np.array([xx[4] - math.atan2(xx[3], xx[2])])  # noqa: E731
    np.testing.assert_allclose(H, _numeric_jacobian(h, x), atol=1e-8)


def test_prediction_constant_velocity_and_coordinated_turn() -> None:
    x = np.array([1.0, 2.0, 10.0, -1.0, 0.0])
    P = np.eye(5) * 0.1
    xp, Pp = predict(x, P, 0.5, ST)
    np.testing.assert_allclose(xp, [6.0, 1.5, 10.0, -1.0, 0.0])
    F = np.eye(5)
    F[0, 2] = F[1, 3] = 0.5
    Q_xx = ST.q_long**2 * 0.5**3 / 3
    Q_yy = ST.q_lat**2 * 0.5**3 / 3
    np.testing.assert_allclose(np.diag(Pp)[:2], np.diag(F @ P @ F.T)[:2] + np.array([Q_xx, Q_yy]))
    # a quarter turn at ω = v / ρ lands on the circle
    v, rho = 20.0, 50.0
    x0 = np.array([0.0, 0.0, v, 0.0, 0.0])
    xq, _ = predict(x0, P, math.pi / 2 * rho / v, ST, omega=v / rho)
    np.testing.assert_allclose(xq, [rho, rho, 0.0, v, math.pi / 2], atol=1e-9)
    # backwards in time undoes the mean
    xb, Pb = predict(xp, Pp, -0.5, ST)
    np.testing.assert_allclose(xb, x, atol=1e-12)
    assert np.all(np.diag(Pb) > np.diag(P))  # but never shrinks the covariance


# ---- association ---------------------------------------------------------------------------
def test_hungarian_beats_greedy() -> None:
    cost = np.array([[1.0, 2.0], [2.0, 100.0]])
    gate = np.ones_like(cost, dtype=bool)
    assert associate(cost, gate) == [(0, 1), (1, 0)]
    gate[0, 1] = False
    assert associate(cost, gate) == [(0, 0), (1, 1)]
    assert associate(np.zeros((0, 2)), np.zeros((0, 2), dtype=bool)) == []


def _two_tracks(st: TrackerSettings | None = None) -> Tracker:
    tr = Tracker(st)
    for k in range(3):
        tr.update_lidar(
            0.1 * k, [lidar(10.0 * 0.1 * k, 0.0), lidar(10.0 * 0.1 * k, 2.5)], v_birth=10.0
        )
    return tr


def test_the_tracker_assigns_jointly() -> None:
    """Both cars moved 1.4 m left: greedy nearest-neighbour would give the first detection to
    the second track and lose the first; the joint assignment shifts both (σ 0.6 m boxes, so
    that 1.4 m is inside the gate and 3.9 m is not)."""
    tr = _two_tracks(TrackerSettings(sigma_lidar_p=0.6))
    ids = [t.id for t in tr.tracks]
    pairs = tr.update_lidar(0.3, [lidar(3.0, 1.4), lidar(3.0, 3.9)])
    assert sorted(pairs) == [(ids[0], 0), (ids[1], 1)]


def test_gating_rejects_a_far_detection() -> None:
    tr = _two_tracks()
    pairs = tr.update_lidar(0.3, [lidar(3.0, 15.0)])
    assert pairs == []
    assert len(tr.tracks) == 3  # the far box starts its own track
    assert tr.tracks[-1].id == 3 and not tr.tracks[-1].confirmed


def test_lifecycle_confirmation_coasting_and_deletion() -> None:
    st = TrackerSettings(confirm_hits=3)
    tr = Tracker(st)
    tr.update_lidar(0.0, [lidar(20.0, 0.0)], v_birth=10.0)
    assert not tr.tracks[0].confirmed
    tr.update_radar(0.05, [radar(18.0, 0.0, 10.0)])  # radar does not confirm
    tr.update_lidar(0.1, [lidar(21.0, 0.0)])
    assert not tr.tracks[0].confirmed
    tr.update_lidar(0.2, [lidar(22.0, 0.0)])
    assert tr.tracks[0].confirmed and tr.tracks[0].id == 1
    tr.update_lidar(0.2 + st.coast_s - 0.05, [])
    assert len(tr.tracks) == 1  # coasting
    tr.update_lidar(0.2 + st.coast_s + 0.05, [])
    assert tr.tracks == []
    tr.update_lidar(2.0, [lidar(40.0, 0.0)])
    assert tr.tracks[0].id == 2  # IDs are never reused


def test_a_tentative_track_without_support_is_dropped() -> None:
    tr = Tracker()
    tr.update_lidar(0.0, [lidar(20.0, 5.0)], v_birth=10.0)
    tr.update_lidar(0.4, [])
    assert tr.tracks == []


def test_out_of_order_radar_is_applied_at_its_own_time() -> None:
    """LiDAR arrives 50 ms late, radar 30 ms: a radar frame older than the track's state
    updates it in the past; the state then holds at that time."""
    tr = _two_tracks()  # state at t = 0.2, cars at x = 2
    trk = tr.tracks[0]
    pairs = tr.update_radar(0.15, [radar(1.5 - 2.5, 0.0, 10.0, sensor=(-30.0, 0.0))])
    assert pairs == [(trk.id, 0)]
    assert trk.t == pytest.approx(0.15)
    assert trk.x[0] == pytest.approx(1.5, abs=0.3)
