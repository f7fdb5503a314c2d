"""The rule-based decision state machine (S8.4) and f_tran (eq. supp_ref_traj)."""

from __future__ import annotations

import numpy as np
import pytest

from racing.planning.decision import (
    Decision,
    YieldSettings,
    make_decision_policy,
    quintic_step,
    soft_clip,
    transition,
    yield_lane,
)
from racing.world_model.rollout import WorldState
from tests.racing.planning.test_planner import REF, TRACK

S0 = 300.0  # [m] a straight of Yas North (κ ≈ 0, 7.5 m to each edge)


def _w(opp: list[list[float]], v: float = 50.0, l0: float = 0.0) -> WorldState:
    pose = TRACK.to_cartesian(S0, l0)
    x = np.array([float(pose.x), float(pose.y), float(pose.psi), v, 0.0, 0.0])
    o = np.asarray(opp, dtype=float).reshape(-1, 4)
    return WorldState(
        np.stack((x, x)), np.zeros((2, 2)), (S0, l0), o, np.arange(o.shape[0], dtype=np.int64) + 1
    )


def test_a_slower_car_ahead_is_overtaken_on_the_free_side() -> None:
    pol = make_decision_policy("rule", TRACK, REF)
    d = pol.decide(_w([[S0 + 30.0, -3.0, 40.0, 0.0]]))  # on the right: the left is free
    assert d.mode == "overtake_left" and d.target_id == 1
    assert d.l_d > -3.0 + 1.9 + 1.0
    pol.reset()
    d = pol.decide(_w([[S0 + 30.0, 3.0, 40.0, 0.0]]))
    assert d.mode == "overtake_right" and d.l_d < 3.0 - 2.9


def test_blocked_on_both_sides_follows_and_matches_speed() -> None:
    pol = make_decision_policy("rule", TRACK, REF)
    two_abreast = [[S0 + 30.0, -3.8, 40.0, 0.0], [S0 + 32.0, 2.2, 40.0, 0.0]]  # no lane free
    d = pol.decide(_w(two_abreast))
    assert d.mode == "follow"
    assert d.v_d < 50.0 and abs(d.l_d - (-3.8)) < 1e-9
    # gap closes: the follow speed drops under the leader's
    d_close = pol.decide(_w([[S0 + 12.0, -3.8, 40.0, 0.0], [S0 + 14.0, 2.2, 40.0, 0.0]]))
    assert d_close.v_d < 40.0


def test_a_faster_car_close_behind_is_defended_and_the_side_is_kept() -> None:
    pol = make_decision_policy("rule", TRACK, REF)
    d = pol.decide(_w([[S0 - 10.0, 2.5, 58.0, 0.0]]))
    assert d.mode == "defend" and d.l_d > float(REF.l(S0)) + 2.0  # onto the attacker's side
    # the attacker moves across: one move only, the defended position is kept
    d2 = pol.decide(_w([[S0 - 8.0, -2.5, 58.0, 0.0]]))
    assert d2.mode == "defend" and d2.l_d == pytest.approx(d.l_d)


def test_no_one_around_races_the_line_and_hysteresis_keeps_the_side() -> None:
    pol = make_decision_policy("rule", TRACK, REF)
    d = pol.decide(_w([]))
    assert d.mode == "race" and d.on_line
    d = pol.decide(_w([[S0 + 30.0, -1.0, 40.0, 0.0]]))
    assert d.mode == "overtake_left"
    # the car drifts a little left: the right now has slightly more room, but not enough
    d = pol.decide(_w([[S0 + 25.0, -0.3, 40.0, 0.0]]))
    assert d.mode == "overtake_left"


def test_unknown_policy_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match="known: bc, learned, rule, sac"):
        make_decision_policy("timid", TRACK, REF)


def test_transition_blends_to_the_command_smoothly() -> None:
    w = _w([], v=50.0, l0=0.0)
    ref = transition(w, Decision(v_d=40.0, l_d=3.0), TRACK, REF)
    assert ref.s.shape == ref.l.shape == ref.v.shape == (31,)
    assert ref.l[0] == pytest.approx(0.0) and ref.l[-1] == pytest.approx(3.0, abs=1e-6)
    v_end = min(40.0, float(REF.v(ref.s[-1])))  # v_d caps the line's speed profile
    assert ref.v[0] == pytest.approx(50.0) and ref.v[-1] == pytest.approx(v_end, abs=1e-6)
    assert np.all(np.diff(ref.s) > 0.0) and np.all(np.diff(ref.l) >= -1e-12)
    assert np.max(np.abs(np.diff(ref.l, 2))) < 0.2  # smooth


def test_quintic_step_and_soft_clip() -> None:
    np.testing.assert_allclose(quintic_step([0.0, 0.5, 1.0, 2.0]), [0.0, 0.5, 1.0, 1.0])
    x = np.linspace(-10.0, 10.0, 201)
    y = soft_clip(x, -5.0, 5.0, 0.3)
    assert np.all(y >= -5.0) and np.all(y <= 5.0) and np.all(np.diff(y) >= 0.0)
    assert abs(float(soft_clip(0.0, -5.0, 5.0, 0.3))) < 1e-6


def test_a_turn_in_across_a_faster_car_closing_from_behind_is_held_on_the_ego_side() -> None:
    # the ego wide on the right, a car 25 m behind in the middle at +20 m/s: 1.25 s away
    w = _w([[S0 - 25.0, -0.3, 50.0, 0.0]], v=30.0, l0=-4.0)
    d = yield_lane(Decision(v_d=60.0, l_d=3.0, mode="learned"), w, TRACK, REF)
    assert d.l_d == pytest.approx(-0.3 - (1.9 + 0.6)) and not d.on_line
    assert d.v_d == 60.0 and d.mode == "learned"  # only the lateral target moves
    # on its left instead: the target is kept left of the band
    w = _w([[S0 - 25.0, -0.3, 50.0, 0.0]], v=30.0, l0=3.0)
    assert yield_lane(Decision(60.0, -4.0), w, TRACK, REF).l_d == pytest.approx(2.2)


def test_inside_the_band_the_target_moves_out_to_the_ego_side() -> None:
    w = _w([[S0 - 20.0, -0.3, 50.0, 0.0]], v=30.0, l0=0.5)
    assert yield_lane(Decision(60.0, 0.5), w, TRACK, REF).l_d == pytest.approx(2.2)


@pytest.mark.parametrize(
    "car",
    [
        [S0 - 25.0, -0.3, 31.0, 0.0],  # behind but not closing fast enough
        [S0 - 70.0, -0.3, 60.0, 0.0],  # too far behind
        [S0 - 50.0, -0.3, 45.0, 0.0],  # closing, but 3.3 s away
        [S0 + 20.0, -0.3, 50.0, 0.0],  # ahead: the decision's own business
    ],
)
def test_no_car_closing_from_behind_leaves_the_decision_as_it_is(car: list[float]) -> None:
    w = _w([car], v=30.0, l0=-4.0)
    d = Decision(v_d=60.0, l_d=3.0, mode="learned")
    assert yield_lane(d, w, TRACK, REF) is d
    assert yield_lane(d, _w([], v=30.0, l0=-4.0), TRACK, REF) is d


def test_an_on_line_decision_is_held_only_when_the_line_enters_the_band() -> None:
    l_line = float(REF.l(S0))
    on_line = Decision(v_d=60.0, l_d=l_line, on_line=True)
    clear = _w([[S0 - 25.0, l_line + 6.0, 50.0, 0.0]], v=30.0, l0=l_line)
    assert yield_lane(on_line, clear, TRACK, REF) is on_line
    # the car is where the line goes: the ego keeps its side of it, off the line
    across = _w([[S0 - 25.0, l_line - 1.0, 50.0, 0.0]], v=30.0, l0=l_line + 0.5)
    d = yield_lane(on_line, across, TRACK, REF)
    assert not d.on_line and d.l_d == pytest.approx(l_line - 1.0 + 2.5)


def test_yield_settings_validate_and_can_be_switched_off() -> None:
    w = _w([[S0 - 25.0, -0.3, 50.0, 0.0]], v=30.0, l0=-4.0)
    d = Decision(v_d=60.0, l_d=3.0)
    assert yield_lane(d, w, TRACK, REF, YieldSettings(enabled=False)) is d
    with pytest.raises(ValueError, match="t_reach_s"):
        YieldSettings(t_reach_s=0.0)
    with pytest.raises(ValueError, match="margin_m"):
        YieldSettings(margin_m=-1.0)
