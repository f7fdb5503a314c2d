"""Frenet geometry of `racing.track.Track`: known answers and hypothesis properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from racing.track import Track, TrackSettings, centerline_crossings, load_track

SHIPPED = ("yas_north", "yas_gp", "autonodrome", "suzuka")
R = 100.0  # [m] radius of the test circle


def circle(n: int = 400, *, clockwise: bool = False, w_left: float = 5.0, w_right: float = 6.0):
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    if clockwise:
        th = -th
    return Track(
        R * np.cos(th),
        R * np.sin(th),
        np.full(n, w_left),
        np.full(n, w_right),
        name="circle",
    )


# ----------------------------------------------------------------------------- known answers
def test_circle_length_heading_and_curvature() -> None:
    tr = circle()
    assert math.isclose(tr.L, 2.0 * np.pi * R, rel_tol=1e-6)
    assert tr.ds == pytest.approx(tr.L / tr.N)
    assert np.allclose(tr.kappa, 1.0 / R, rtol=1e-4)  # anticlockwise: a left turn
    # heading at s: the tangent of a circle started at (R, 0) going anticlockwise
    s = np.array([0.0, 0.25 * tr.L, 0.5 * tr.L])
    q = tr.interp(s)
    assert np.allclose(q.psi, [np.pi / 2, np.pi, -np.pi / 2], atol=1e-5)
    assert np.allclose(q.kappa, 1.0 / R, rtol=1e-4)
    assert np.allclose(tr.psi, np.arctan2(np.sin(tr.psi), np.cos(tr.psi)))  # in (-π, π]
    assert np.all(tr.psi > -np.pi) and np.all(tr.psi <= np.pi)


def test_circle_frenet_known_answer() -> None:
    tr = circle()
    # a point at radius r and polar angle φ: s = R·φ, l = R - r (the centre is to the left)
    phi, r = 1.0, 97.0
    f = tr.to_frenet(r * math.cos(phi), r * math.sin(phi))
    assert float(f.s) == pytest.approx(R * phi * tr.L / (2 * np.pi * R), abs=1e-4)
    assert float(f.l) == pytest.approx(R - r, abs=1e-6)
    p = tr.to_frenet_point(r * math.cos(phi), r * math.sin(phi))
    assert p.s == pytest.approx(float(f.s), abs=1e-9) and p.l == pytest.approx(float(f.l))


def test_clockwise_circle_turns_right() -> None:
    tr = circle(clockwise=True)
    assert np.allclose(tr.kappa, -1.0 / R, rtol=1e-4)
    # the centre is now to the right: a point inside has l < 0
    assert float(tr.to_frenet(0.5 * R, 0.0).l) == pytest.approx(-0.5 * R, abs=1e-6)


def test_edges_lie_at_the_widths() -> None:
    tr = circle(w_left=5.0, w_right=6.0)
    assert np.allclose(np.hypot(*tr.left_edge().T), R - 5.0)
    assert np.allclose(np.hypot(*tr.right_edge().T), R + 6.0)
    le = tr.left_edge()
    f = tr.to_frenet(le[:, 0], le[:, 1], tr.s)
    assert np.allclose(f.l, 5.0) and np.allclose(tr.delta_s(f.s, tr.s), 0.0, atol=1e-6)


def test_edge_distances_and_on_track() -> None:
    tr = circle(w_left=5.0, w_right=6.0)
    s = np.zeros(5)
    lat = np.array([-7.0, -6.0, 0.0, 5.0, 5.5])
    d = tr.edge_distances(s, lat)
    assert np.allclose(d.left, 5.0 - lat) and np.allclose(d.right, 6.0 + lat)
    assert tr.on_track(s, lat).tolist() == [False, True, True, True, False]
    assert tr.on_track(s, lat, margin=1.0).tolist() == [False, False, True, False, False]


def test_interp_wraps_periodically() -> None:
    tr = load_track("yas_north")
    s = np.linspace(-2.0 * tr.L, 3.0 * tr.L, 101)
    a, b = tr.interp(s), tr.interp(np.mod(s, tr.L))
    for name in ("x", "y", "psi", "kappa", "w_left", "w_right"):
        assert np.allclose(getattr(a, name), getattr(b, name), atol=1e-6), name
    assert np.all((a.s >= 0.0) & (a.s < tr.L))
    # continuity across the start line
    q = tr.interp(np.array([-1e-6, 1e-6]))
    assert abs(q.x[1] - q.x[0]) < 1e-5 and abs(q.kappa[1] - q.kappa[0]) < 1e-6


def test_shapes_are_preserved() -> None:
    tr = load_track("yas_north")
    s = np.linspace(0.0, 100.0, 12).reshape(3, 4)
    pose = tr.to_cartesian(s, 1.0)
    assert pose.x.shape == pose.psi.shape == (3, 4)
    f = tr.to_frenet(pose.x, pose.y)
    assert f.s.shape == f.l.shape == (3, 4)
    f = tr.to_frenet(pose.x, pose.y, s)
    assert f.s.shape == (3, 4)
    assert tr.interp(5.0).kappa.shape == ()
    assert tr.to_frenet(pose.x[0, 0], pose.y[0, 0]).s.shape == ()


def test_progress_helpers() -> None:
    tr = circle()
    L = tr.L
    ds = tr.delta_s(np.array([1.0, L - 1.0, 0.5 * L, 0.0]), np.array([L - 1.0, 1.0, 0.0, 0.5 * L]))
    assert np.allclose(ds, [2.0, -2.0, 0.5 * L, 0.5 * L])  # (-L/2, L/2]
    s_true = np.arange(0.0, 2.5 * L, 7.0)
    s_total = tr.unwrap_s(np.mod(s_true, L))
    assert np.allclose(s_total, s_true)
    assert np.allclose(tr.unwrap_s(np.mod(s_true, L), s_total0=-3.0), s_true - 3.0)


def test_track_is_read_only() -> None:
    tr = load_track("yas_north")
    with pytest.raises(ValueError):
        tr.kappa[0] = 1.0
    with pytest.raises(AttributeError, match="immutable"):
        tr.name = "other"


# ----------------------------------------------------------------------------- properties
@st.composite
def frenet_points(draw: st.DrawFn, name: str) -> tuple[float, float]:
    tr = load_track(name)
    s = draw(st.floats(0.0, tr.L, exclude_max=True))
    q = tr.interp(s)
    f = draw(st.floats(-1.0, 1.0))
    lat = f * float(q.w_left) if f >= 0.0 else f * float(q.w_right)
    return s, lat


@pytest.mark.parametrize("name", SHIPPED)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_round_trip_is_sub_centimetre(name: str, data: st.DataObject) -> None:
    tr = load_track(name)
    s, lat = data.draw(frenet_points(name))
    pose = tr.to_cartesian(s, lat)
    x, y = float(pose.x), float(pose.y)
    for p in (
        tr.to_frenet_point(x, y, s + data.draw(st.floats(-10.0, 10.0))),
        tr.to_frenet_point(x, y, s),
    ):
        assert abs(float(tr.delta_s(p.s, s))) < 0.01
        assert abs(p.l - lat) < 0.01
        assert 0.0 <= p.s < tr.L
    f = tr.to_frenet(x, y, s)
    assert abs(float(tr.delta_s(f.s, s))) < 0.01 and abs(float(f.l) - lat) < 0.01
    # without a hint: the nearest centerline point, which is this one away from a crossover
    g = tr.to_frenet_point(x, y)
    if abs(float(tr.delta_s(g.s, s))) > 0.01:
        assert name == "suzuka" and abs(g.l) <= abs(lat) + 1e-9  # the other branch is closer
        X = centerline_crossings(tr)[0]
        assert math.hypot(x - X[0], y - X[1]) < 30.0
    else:
        assert abs(g.l - lat) < 0.01


@pytest.mark.parametrize("name", SHIPPED)
def test_batch_round_trip(name: str) -> None:
    tr = load_track(name)
    rng = np.random.default_rng(0)
    s = rng.uniform(0.0, tr.L, 10_000)
    q = tr.interp(s)
    lat = rng.uniform(-q.w_right, q.w_left)
    pose = tr.to_cartesian(s, lat)
    f = tr.to_frenet(pose.x, pose.y, s + rng.uniform(-5.0, 5.0, s.size))
    assert np.max(np.abs(tr.delta_s(f.s, s))) < 1e-6
    assert np.max(np.abs(f.l - lat)) < 1e-6
    g = tr.to_frenet(pose.x, pose.y)
    same = np.abs(tr.delta_s(g.s, s)) < 1e-6
    assert np.all(np.abs(g.l[same] - lat[same]) < 1e-6)
    assert np.all(np.abs(g.l[~same]) <= np.abs(lat[~same]) + 1e-9)  # never a farther point
    assert name == "suzuka" or np.all(same)


def test_round_trip_on_a_tum_style_input() -> None:
    # a coarse (5 m) irregular input still round-trips on the spline
    th = np.linspace(0.0, 2.0 * np.pi, 150, endpoint=False)
    x = 300.0 * np.cos(th) + 40.0 * np.cos(3 * th)
    y = 200.0 * np.sin(th)
    tr = Track(x, y, np.full(150, 6.0), np.full(150, 7.0), settings=TrackSettings(ds_m=1.5))
    s = np.linspace(0.0, tr.L, 777, endpoint=False)
    pose = tr.to_cartesian(s, 3.0)
    f = tr.to_frenet(pose.x, pose.y)
    assert np.max(np.abs(tr.delta_s(f.s, s))) < 1e-6 and np.allclose(f.l, 3.0, atol=1e-6)
    # the input points lie on the centerline (interpolating spline)
    g = tr.to_frenet(x, y)
    assert np.max(np.abs(g.l)) < 1e-4  # [m] the resampled spline stays within 0.1 mm


# ----------------------------------------------------------------------------- crossover
def _drive(tr: Track, s0: float, n: int, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A car weaving across the track: true s (n,), and its world x, y."""
    s = s0 + step * np.arange(n)
    q = tr.interp(s)
    lat = 0.8 * np.where(np.sin(s / 40.0) >= 0.0, q.w_left, q.w_right) * np.sin(s / 40.0)
    pose = tr.to_cartesian(s, lat)
    return s, pose.x, pose.y


@pytest.mark.parametrize("branch", [0, 1])
def test_following_a_car_through_the_crossover_never_jumps(branch: int) -> None:
    tr = load_track("suzuka")
    X = centerline_crossings(tr)
    assert X.shape == (1, 2)
    # the two passes over the crossing point
    near = np.flatnonzero(np.hypot(tr.x - X[0, 0], tr.y - X[0, 1]) < 2.0 * tr.ds)
    passes = [float(tr.s[near[0]]), float(tr.s[near[-1]])]
    s_x = passes[branch]
    step = 70.0 / 200.0  # [m] 70 m/s at 200 Hz
    s_true, x, y = _drive(tr, s_x - 150.0, 900, step)
    s_prev = float(tr.wrap_s(s_true[0]))
    jumps = 0
    for i in range(1, s_true.size):
        p = tr.to_frenet_point(float(x[i]), float(y[i]), s_prev)
        d = float(tr.delta_s(p.s, s_prev))
        assert 0.0 < d < 2.0 * step, (i, d)
        assert abs(float(tr.delta_s(p.s, s_true[i]))) < 1e-6
        s_prev = p.s
        g = tr.to_frenet_point(float(x[i]), float(y[i]))  # no hint: may land on the bridge
        jumps += abs(float(tr.delta_s(g.s, s_true[i]))) > 1.0
    assert jumps > 0  # the hint is what keeps the branch
    # the vectorised path with hints agrees
    f = tr.to_frenet(x[1:], y[1:], s_true[:-1])
    assert np.max(np.abs(tr.delta_s(f.s, s_true[1:]))) < 1e-6


def test_hint_window_clamps() -> None:
    tr = load_track("yas_north")
    pose = tr.to_cartesian(500.0, 0.0)
    p = tr.to_frenet_point(float(pose.x), float(pose.y), 400.0, window_m=20.0)
    assert p.s == pytest.approx(420.0, abs=1e-6)  # the window's end, never beyond
    f = tr.to_frenet(pose.x, pose.y, 400.0, window_m=20.0)
    assert float(f.s) == pytest.approx(420.0, abs=1e-6)
    assert tr.to_frenet_point(float(pose.x), float(pose.y), 400.0, window_m=150.0).s == (
        pytest.approx(500.0, abs=1e-6)
    )
