"""The geometric delta manifold (S5.2): 36 candidates, all inside the track."""

from __future__ import annotations

import numpy as np
import pytest

from racing.planning.candidates import CandidateSettings, build_candidates, make_delta_planner
from racing.planning.decision import Decision, transition
from tests.racing.planning.test_planner import ENV, LINE, REF, TRACK, on_line


def test_36_candidates_inside_the_track_less_half_a_car_and_the_margin() -> None:
    delta = make_delta_planner("geometric")
    assert CandidateSettings().K == 36
    for i in np.linspace(0, LINE.N, 12, endpoint=False).astype(int):
        w = on_line(int(i))
        for d in (Decision(v_d=90.0, l_d=0.0, on_line=True), Decision(v_d=40.0, l_d=6.5)):
            ref = transition(w, d, TRACK, REF)
            c = build_candidates(ref, delta, TRACK, ENV, float(w.x[3]))
            assert c.points.shape == (36, 30, 9)
            q = TRACK.interp(c.s_nodes)
            half = 0.95 + 0.5
            assert np.all(c.l_nodes[:, 1:] <= q.w_left[1:] - half + 1e-9)
            assert np.all(c.l_nodes[:, 1:] >= -q.w_right[1:] + half - 1e-9)
            # between nodes (linear in arc length) within a few cm of it
            qp = TRACK.interp(c.points[..., 7])
            assert np.all(c.points[..., 8] <= qp.w_left - half + 0.05)
            assert np.all(c.points[..., 8] >= -qp.w_right + half - 0.05)
            # x, y are the Frenet points
            pose = TRACK.to_cartesian(c.points[..., 7], c.points[..., 8])
            np.testing.assert_allclose(c.points[..., 1], pose.x, atol=1e-9)


def test_modes_spread_to_both_sides_and_the_braking_candidate_exists() -> None:
    w = on_line(1500)
    ref = transition(w, Decision(v_d=90.0, l_d=0.0, on_line=True), TRACK, REF)
    c = build_candidates(ref, make_delta_planner("geometric"), TRACK, ENV, float(w.x[3]))
    m = c.modes
    assert m.names[m.hold_index] == "holdx1.00" and m.names[m.brake_index] == "hold-brake"
    l_end = c.points[:, -1, 8]
    assert l_end.max() - l_end.min() > 8.0  # the manifold spans most of the track
    hold = c.points[m.hold_index]
    np.testing.assert_allclose(hold[:, 8], ref.l_at(c.s_unwrapped[m.hold_index]), atol=0.05)
    brake = c.points[m.brake_index, :, 4]
    assert brake[-1] < 0.5 * brake[0] and np.all(np.diff(brake) <= 1e-9)
    # speed factors order the hold rows' progress
    prog = c.s_unwrapped[m.hold_index - 1 : m.hold_index + 2, -1]
    assert prog[0] >= prog[1] - 1e-3 and prog[1] >= prog[2] - 1e-3


def test_unknown_delta_planner() -> None:
    with pytest.raises(ValueError, match="known: geometric"):
        make_delta_planner("transformer")


def test_every_speed_row_starts_at_the_current_speed_and_reaches_its_factor() -> None:
    """A slower row must not brake by (1 − f) v0 at once: the factor is reached over D_m."""
    from racing.planning.candidates import _speed_ceilings

    st = CandidateSettings()
    s = 100.0 + np.linspace(0.0, 120.0, 61)
    v_ref = np.full(s.size, 30.0)
    cap = _speed_ceilings(np.array([1.1, 1.0, 0.85, 0.0]), v_ref, s, 30.0, st)
    np.testing.assert_allclose(cap[:3, 0], 30.0)  # no jump at the start
    D_m = max(30.0 * st.T_mode, st.D_mode_min)
    far = s - s[0] >= D_m
    np.testing.assert_allclose(
        cap[:3, far], np.array([[33.0], [30.0], [25.5]]) * np.ones(far.sum())
    )
    assert np.all(cap[3] == 0.0)  # braking: as hard as E_t allows from the start
    assert np.all(np.diff(cap[0]) >= 0.0) and np.all(np.diff(cap[2]) <= 0.0)  # monotone blend


def test_a_slower_row_plans_no_braking_dip_at_the_start() -> None:
    w = on_line(40, v=30.0)
    ref = transition(w, Decision(v_d=90.0, l_d=0.0, on_line=True), TRACK, REF)
    c = build_candidates(ref, make_delta_planner("geometric"), TRACK, ENV, float(w.x[3]))
    slow = np.nonzero(c.modes.speed_factor == 0.85)[0]
    v0 = float(w.x[3])
    # 0.85 v0 at once would take a_x = −0.15 v0 / Δt; the blend keeps the first step gentle
    assert np.all(c.points[slow, 0, 4] > v0 - 0.05 * v0)
