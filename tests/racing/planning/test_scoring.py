"""S5.5 on constructed futures: rejection, selection and the braking fallback."""

from __future__ import annotations

import numpy as np
import pytest

from racing.planning.scoring import (
    PredictedFutures,
    ScoreSettings,
    score_current,
    score_futures,
    select,
)
from tests.racing.planning.test_planner import TRACK

S0, H, DT = 300.0, 30, 0.1


def _futures(speeds: list[float], lanes: list[float], opp: list[list[float]] | None = None):
    """Straight-line futures: candidate k at constant speed speeds[k] on lane lanes[k]."""
    K = len(speeds)
    t = np.arange(H + 1) * DT
    ego = np.zeros((K, H + 1, 6))
    fr = np.zeros((K, H + 1, 2))
    for k, (v, l) in enumerate(zip(speeds, lanes, strict=True)):  # noqa: E741
        fr[k, :, 0] = S0 + v * t
        fr[k, :, 1] = l
        ego[k, :, 3] = v
    o = np.zeros((0, 4)) if opp is None else np.asarray(opp, dtype=float)
    J = o.shape[0]
    opps = np.zeros((K, J, H + 1, 4))
    for j in range(J):
        opps[:, j, :, 0] = o[j, 0] + o[j, 2] * t
        opps[:, j, :, 1] = o[j, 1]
        opps[:, j, :, 2] = o[j, 2]
    return PredictedFutures(
        dt=DT,
        ego=ego,
        ego_frenet=fr,
        opponent_ids=np.arange(J, dtype=np.int64) + 7,
        opponents=opps,
        a=np.zeros((K, H, 2)),
        eta_env=np.full((K, H), 0.5),
        eta_lim=np.full((K, H), 0.5),
    )


def test_a_certain_collision_is_rejected_and_the_safe_candidate_wins() -> None:
    # an opponent at 30 m/s 20 m ahead on lane 0: candidate 0 (40 m/s, lane 0) hits it
    f = _futures([40.0, 38.0], [0.0, 4.0], opp=[[S0 + 20.0, 0.0, 30.0, 0.0]])
    sc = select(score_futures(f, TRACK, np.full(2, 60.0)), braking=[])
    assert sc.rejected[0] and sc.reasons[0].startswith("collision: opponent 7")
    assert not sc.rejected[1] and sc.selected == 1 and not sc.fallback
    assert sc.rho_opponent[0] > 0.0


def test_a_boundary_crossing_is_rejected() -> None:
    f = _futures([40.0, 40.0], [0.0, 6.9], opp=None)  # 6.9 m: the body over the 7.5 m edge
    sc = score_futures(f, TRACK, np.full(2, 60.0))
    assert sc.rejected[1] and sc.reasons[1].startswith("boundary")
    w_left = TRACK.interp(f.ego_frenet[1, 1:, 0]).w_left
    assert sc.rho_track[1] == pytest.approx(float(np.max(6.9 - (w_left - 0.95))), abs=1e-9)
    assert sc.rho_track[0] == 0.0


def test_the_faster_of_two_safe_candidates_wins_and_the_parts_add_up() -> None:
    f = _futures([45.0, 40.0], [0.0, 1.0])
    sc = select(score_futures(f, TRACK, np.full(2, 50.0)), braking=[])
    assert sc.selected == 0
    np.testing.assert_allclose(sc.s_speed, [0.9, 0.8])
    np.testing.assert_allclose(sc.score, sc.s_safety + sc.s_speed - sc.s_violation)
    np.testing.assert_allclose(sc.s_safety, 1.0)  # no risk, no yaw rate


def test_limit_violation_is_penalised_and_loss_of_control_rejected() -> None:
    f = _futures([45.0, 44.0, 43.0, 42.0], [0.0, 0.0, 0.0, 0.0])
    f.ego[:, 0, 3] = 40.0  # the speed now: well above control_v_min
    eta = f.eta_lim.copy()
    eta[0, 10] = 1.4  # over η_th: penalised
    eta[1, 12:14] = 1.95  # beyond the rejection threshold for 0.2 s: rejected
    eta[3, 12] = 1.95  # for one step only: a transient, penalised but not rejected
    f = PredictedFutures(**{**f.__dict__, "eta_lim": eta})
    st = ScoreSettings()
    sc = score_futures(f, TRACK, np.full(4, 50.0), settings=st)
    assert sc.s_violation[0] == pytest.approx(st.lambda_eta * 0.4**2)
    assert sc.rejected[1] and "loss of control" in sc.reasons[1]
    assert not sc.rejected[3] and sc.s_violation[3] == pytest.approx(st.lambda_eta * 0.95**2)
    assert select(sc, braking=[]).selected == 2  # 0.9 - 0.8 penalty < 0.86


def test_a_car_below_control_v_min_is_not_rejected_for_loss_of_control() -> None:
    """From rest every launch the model predicts poorly would be "loss of control", and a
    stopped car would brake for ever: below control_v_min η does not reject, below
    launch_v_max it costs nothing, and in between its penalty fades in with the speed."""
    st = ScoreSettings()
    mid = 0.5 * (st.launch_v_max + st.control_v_min)
    for v0, rejected, fade in (
        (0.5 * st.launch_v_max, False, 0.0),
        (mid, False, 0.5),
        (st.control_v_min + 0.5, True, 1.0),
    ):
        f = _futures([v0, v0], [0.0, 0.0])
        f.ego[:, 0, 3] = v0  # the speed now
        eta = f.eta_lim.copy()
        eta[:, 12:14] = np.array([1.95, 1.2])[:, None]
        f = PredictedFutures(**{**f.__dict__, "eta_lim": eta})
        sc = score_futures(f, TRACK, np.full(2, 50.0), settings=st)
        assert bool(sc.rejected[0]) is rejected
        assert sc.s_violation[0] == pytest.approx(fade * st.lambda_eta * 0.95**2)
        if fade > 0.0:
            assert select(sc, braking=[]).selected == 1  # the penalty still ranks them


def test_launch_speeds_must_lie_below_control_v_min() -> None:
    with pytest.raises(ValueError, match="launch_v_max"):
        ScoreSettings(launch_v_max=9.0, control_v_min=8.0)


def test_collisions_and_boundaries_are_rejected_at_any_speed() -> None:
    f = _futures([3.0, 3.0], [0.0, 6.9], opp=[[S0 + 2.0, 0.0, 0.0, 0.0]])
    sc = score_futures(f, TRACK, np.full(2, 50.0))
    assert sc.reasons[0].startswith("collision") and sc.reasons[1].startswith("boundary")


def test_near_ties_go_to_the_candidate_closest_to_the_decision() -> None:
    # three free lanes at one speed: equal scores; lane 0 is the decision's own path
    f = _futures([40.0, 40.0, 39.9], [3.0, 0.0, -3.0])
    sc = score_futures(f, TRACK, np.full(3, 50.0))
    assert sc.score[0] == pytest.approx(sc.score[1])
    dev = np.array([0.0, 3.0, 3.0])
    assert select(sc, braking=[], deviation=dev, tie_tol=0.02).selected == 0
    # without a tolerance, or when the best is clearly better, the argmax stands
    assert select(sc, braking=[], deviation=dev[::-1], tie_tol=0.0).selected == 0
    far = _futures([30.0, 40.0], [0.0, 3.0])
    sc = score_futures(far, TRACK, np.full(2, 50.0))
    assert select(sc, braking=[], deviation=np.array([0.0, 3.0]), tie_tol=0.02).selected == 1
    with pytest.raises(ValueError, match="tie_tol"):
        ScoreSettings(tie_tol=-0.1)


def test_all_rejected_falls_back_to_the_braking_candidate() -> None:
    # every candidate hits the car stopped just ahead; index 2 is the braking candidate
    f = _futures([40.0, 35.0, 20.0], [0.0, 0.5, 0.0], opp=[[S0 + 6.0, 0.0, 0.0, 0.0]])
    sc = select(score_futures(f, TRACK, np.full(3, 60.0)), braking=[2], hold_brake=2)
    assert sc.rejected.all() and sc.fallback and sc.selected == 2
    assert "all 3 candidates rejected" in sc.fallback_reason


def test_when_braking_collides_too_the_softest_contact_is_the_fallback() -> None:
    # a car closing at 40 m/s from 8 m behind: every candidate is hit, braking (index 2)
    # first and hardest; the fastest one is hit latest and softest, so it is the least bad
    f = _futures([30.0, 25.0, 10.0], [0.0, 0.0, 0.0], opp=[[S0 - 8.0, 0.0, 40.0, 0.0]])
    raw = score_futures(f, TRACK, np.full(3, 60.0))
    assert raw.rejected.all()
    assert raw.t_collision is not None and raw.impact_speed is not None
    np.testing.assert_allclose(raw.t_collision, [0.3, 0.2, 0.1])
    np.testing.assert_allclose(raw.impact_speed, [10.0, 15.0, 30.0], atol=1e-9)
    sc = select(raw, braking=[2], hold_brake=2)
    assert sc.fallback and sc.selected == 0
    assert (
        "braking collides too" in sc.fallback_reason and "10.0 m/s at 0.3 s" in sc.fallback_reason
    )
    # a car stopped ahead: braking is the softest contact, so it stays the fallback
    ahead = _futures([40.0, 35.0, 20.0], [0.0, 0.5, 0.0], opp=[[S0 + 6.0, 0.0, 0.0, 0.0]])
    sc = select(score_futures(ahead, TRACK, np.full(3, 60.0)), braking=[2], hold_brake=2)
    assert sc.fallback and sc.selected == 2
    # a candidate without a predicted contact reports inf and no impact
    free = score_futures(_futures([30.0], [5.0], opp=[[S0 - 8.0, 0.0, 40.0, 0.0]]), TRACK, [60.0])
    assert free.t_collision is not None and np.isinf(free.t_collision[0])
    assert free.impact_speed is not None and free.impact_speed[0] == 0.0


def test_from_futures_matches_the_arrays_and_the_field_prefers_the_free_lane() -> None:
    f = _futures([40.0], [0.0])
    assert f.K == 1 and f.H == H
    pts = np.zeros((2, H, 9))
    t = np.arange(1, H + 1) * DT
    pts[..., 7] = S0 + 40.0 * t
    pts[0, :, 8], pts[1, :, 8] = 0.0, 4.0
    pts[..., 4] = 40.0
    sc = score_current(pts, np.array([[S0 + 60.0, 0.0, 30.0, 0.0]]), TRACK, np.full(2, 50.0), s0=S0)
    assert sc.s_safety[1] > sc.s_safety[0] and select(sc, braking=[]).selected == 1
