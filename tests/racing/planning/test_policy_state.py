"""The policy state s_t (S5.1): slots, scales and the action's round trip."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from racing.planning.decision import Decision
from racing.planning.policy_state import (
    SLOTS,
    STATE_DIM,
    PolicyStateSettings,
    action_from_decision,
    decision_from_action,
    intentions,
    policy_state,
)
from tests.racing.planning.test_planner import ENV, LINE, REF, TRACK, on_line

_SLOT0 = 7  # the ego block's size
_SLOT = 6


def _slot(s: np.ndarray, name: str) -> np.ndarray:
    i = SLOTS.index(name)
    return s[_SLOT0 + i * _SLOT : _SLOT0 + (i + 1) * _SLOT]


def test_an_empty_track_fills_no_slot_and_the_ego_block_is_the_state() -> None:
    w = on_line(30, v=40.0)
    s = policy_state(w, TRACK, REF, ENV)
    assert s.shape == (STATE_DIM,) and np.all(np.isfinite(s))
    assert s[0] == pytest.approx(40.0 / 50.0)
    assert s[3] == pytest.approx(w.ego_frenet[1] / 10.0)
    for name in SLOTS:
        assert np.all(_slot(s, name) == 0.0)


def test_opponents_go_to_their_semantic_slots() -> None:
    w0 = on_line(30, v=40.0)
    s0, l0 = w0.ego_frenet
    opp = np.array(
        [
            [s0 + 30.0, l0, 35.0, 0.0],  # ahead
            [s0 + 90.0, l0, 35.0, 0.0],  # further ahead: not the nearest
            [s0 - 20.0, l0, 45.0, 0.0],  # behind
            [s0 + 3.0, l0 + 3.0, 40.0, 0.0],  # beside, left (and ahead, but nearer is taken)
            [s0 - 5.0, l0 - 3.0, 40.0, 0.0],  # beside, right
        ]
    )
    w = on_line(30, opponents=opp, v=40.0)
    s = policy_state(w, TRACK, REF, ENV)
    ahead = _slot(s, "ahead")
    # the nearest car ahead is the one beside on the left (Δs = 3 m)
    assert ahead[0] == 1.0 and ahead[1] == pytest.approx(3.0 / 50.0)
    assert _slot(s, "behind")[1] == pytest.approx(-5.0 / 50.0)
    left, right = _slot(s, "left"), _slot(s, "right")
    assert left[0] == 0.0  # its car is already "ahead"
    assert right[0] == 0.0  # its car is already "behind"
    # without the two side cars, the slots show the others
    w2 = on_line(30, opponents=opp[:3], v=40.0)
    s2 = policy_state(w2, TRACK, REF, ENV)
    assert _slot(s2, "ahead")[1] == pytest.approx(30.0 / 50.0)
    assert _slot(s2, "behind")[1] == pytest.approx(-20.0 / 50.0)
    assert _slot(s2, "behind")[3] == pytest.approx((45.0 - 40.0) / 10.0, abs=0.05)


def test_a_car_alongside_fills_the_side_slot() -> None:
    w0 = on_line(30, v=40.0)
    s0, l0 = w0.ego_frenet
    opp = np.array([[s0 + 30.0, l0, 35.0, 0.0], [s0 - 2.0, l0 + 3.0, 40.0, 0.0]])
    s = policy_state(on_line(30, opponents=opp, v=40.0), TRACK, REF, ENV)
    # the car 2 m behind on the left is "behind" (nearest behind) ...
    assert _slot(s, "behind")[2] == pytest.approx(3.0 / 5.0)
    opp2 = np.array([[s0 + 30.0, l0, 35.0, 0.0], [s0 - 50.0, l0, 35.0, 0.0]])
    opp2 = np.vstack((opp2, [s0 - 2.0, l0 + 3.0, 40.0, 0.0], [s0 - 1.0, l0 + 3.0, 40.0, 0.0]))
    s3 = policy_state(on_line(30, opponents=opp2, v=40.0), TRACK, REF, ENV)
    # ... and with two cars there, the second fills "left"
    assert _slot(s3, "left")[0] == 1.0 and _slot(s3, "left")[2] == pytest.approx(0.6)


def test_intention_is_the_departure_from_constant_velocity() -> None:
    opp = np.array([[100.0, 1.0, 30.0, 0.0], [200.0, -1.0, 20.0, 0.5]])
    fut = np.zeros((1, 31, 2))
    fut[0, :, 0] = 200.0 + 18.0 * np.arange(31) * 0.1  # slower than it drives now
    fut[0, :, 1] = -1.0 + 0.5 * np.arange(31) * 0.1
    iota = intentions([5, 9], opp, fut, [9], 0.1)
    assert iota[0] == pytest.approx([0.0, 0.0])  # not predicted
    assert iota[1] == pytest.approx([-2.0, 0.0])  # 2 m behind the guess after 1 s
    # a car that crossed the line since the futures were made: s wrapped, not −L
    crossed = np.array([[2.0, 0.0, 30.0, 0.0]])
    fut2 = np.zeros((1, 31, 2))
    fut2[0, :, 0] = 2998.0 + 30.0 * np.arange(31) * 0.1
    iota2 = intentions([4], crossed, fut2, [4], 0.1, track_length=3000.0)
    assert iota2[0] == pytest.approx([-4.0, 0.0])


@settings(max_examples=60, deadline=None)
@given(
    i=hs.integers(0, 400),
    a0=hs.floats(-1.0, 1.0),
    a1=hs.floats(-0.8, 0.8),
)
def test_the_action_round_trips_through_the_decision(i: int, a0: float, a1: float) -> None:
    w = on_line(i % LINE.N, v=40.0)
    d = decision_from_action([a0, a1], w, TRACK, REF)
    back = action_from_decision(d, w, TRACK, REF)
    assert back[0] == pytest.approx(a0, abs=1e-9)
    st = PolicyStateSettings()
    s_d = w.ego_frenet[0] + max(40.0 * st.lookahead_s, st.lookahead_min_m)
    q = TRACK.interp(s_d)
    half = 0.5 * st.w_car + st.edge_margin
    assert -q.w_right + half - 1e-9 <= d.l_d <= q.w_left - half + 1e-9
    if -q.w_right + half + 1e-6 < d.l_d < q.w_left - half - 1e-6:  # not clipped
        assert back[1] == pytest.approx(a1, abs=1e-9)


def test_racing_the_line_is_the_centre_of_the_action_space() -> None:
    w = on_line(50, v=40.0)
    a = action_from_decision(Decision(v_d=90.0, l_d=0.0, on_line=True), w, TRACK, REF)
    assert a == pytest.approx([1.0, 0.0])
