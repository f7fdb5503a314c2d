"""Reference paths: projection, time-indexed sampling, road bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from racing.control.reference import Path, ReferenceSettings, build_problem
from racing.track import Track

from .envelopes import linear_envelope

MARGIN = ReferenceSettings(margin=0.3)  # known answers below: 0.95 + 0.3 = 1.25 m


def ring(radius: float = 100.0, width: float = 12.0) -> Track:
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    return Track(
        radius * np.cos(th),
        radius * np.sin(th),
        np.full(400, width / 2),
        np.full(400, width / 2),
        name="ring",
    )


def centerline_points(track: Track, v: float, offset: float = 0.0) -> np.ndarray:
    pose = track.to_cartesian(track.s, offset)
    n = track.s.size
    return np.column_stack(
        (
            np.zeros(n),
            pose.x,
            pose.y,
            pose.psi,
            np.full(n, v),
            np.zeros(n),
            np.asarray(track.kappa) / (1 - np.asarray(track.kappa) * offset),
            track.s,
            np.full(n, offset),
        )
    )


def test_projection_on_a_closed_path() -> None:
    tr = ring()
    path = Path.from_points(centerline_points(tr, 30.0), track_length=tr.L, closed=True)
    assert path.length == pytest.approx(tr.L, rel=1e-4)
    # a point 1 m left of the circle (inside, the ring turns left) at 90°
    proj = path.project(0.0, 99.0, math.pi, hint=None)
    assert proj.e_y == pytest.approx(1.0, abs=1e-2)
    assert proj.sigma == pytest.approx(tr.L / 4, abs=0.1)
    assert abs(proj.e_psi) < 1e-2
    # across the closing point: hint near the end still finds the start
    p0 = path.project(100.0, 0.5, math.pi / 2, hint=path.n - 3)
    assert p0.sigma < 1.0 or p0.sigma > path.length - 1.0


def test_problem_reference_advances_with_the_path_speed() -> None:
    tr = ring()
    path = Path.from_points(centerline_points(tr, 20.0), track_length=tr.L, closed=True)
    x0 = np.array([100.0, 0.0, math.pi / 2, 20.0, 0.0, 0.2])
    prob, proj = build_problem(
        path, tr, x0, np.zeros(2), linear_envelope(), H=10, dt=0.1, wheelbase=3.0, settings=MARGIN
    )
    step = np.hypot(np.diff(prob.x_ref[:, 0]), np.diff(prob.x_ref[:, 1]))
    assert np.allclose(step, 2.0, atol=0.01)  # 20 m/s × 0.1 s
    assert np.allclose(prob.x_ref[:, 3], 20.0)
    assert np.allclose(prob.x_ref[:, 5], 20.0 / 100.0, rtol=1e-2)  # r = v κ
    assert np.allclose(prob.u_ref[:, 1], math.atan(3.0 / 100.0), rtol=1e-2)
    # road: 6 m each side, minus 0.95 + 0.3
    assert np.allclose(prob.road[:, 2], 6.0 - 1.25, atol=1e-3)
    assert np.allclose(prob.road[:, 3], -(6.0 - 1.25), atol=1e-3)
    n = prob.road[:, :2]
    assert np.allclose(np.hypot(n[:, 0], n[:, 1]), 1.0)
    assert proj.remaining == math.inf


def test_an_offset_path_shrinks_the_bounds_on_its_side_and_open_paths_end() -> None:
    tr = ring()
    pts = centerline_points(tr, 10.0, offset=2.0)[:50]
    path = Path.from_points(pts, track_length=tr.L)
    x0 = np.array([pts[0, 1], pts[0, 2], pts[0, 3], 10.0, 0.0, 0.0])
    prob, proj = build_problem(
        path, tr, x0, np.zeros(2), linear_envelope(), H=30, dt=0.2, wheelbase=3.0, settings=MARGIN
    )
    assert prob.road[0, 2] == pytest.approx(6.0 - 2.0 - 1.25, abs=1e-2)
    assert prob.road[0, 3] == pytest.approx(-(6.0 + 2.0 - 1.25), abs=1e-2)
    assert proj.remaining == pytest.approx(path.length, abs=0.5)
    # 30 × 0.2 s × 10 m/s = 60 m > the path's ~49 m: the reference holds its last point
    assert np.allclose(prob.x_ref[-1, :2], pts[-1, 1:3], atol=1e-6)


def test_bad_paths_are_refused() -> None:
    with pytest.raises(ValueError, match="N >= 2, 9"):
        Path.from_points(np.zeros((1, 9)), track_length=100.0)
    with pytest.raises(ValueError, match="finite"):
        Path.from_points(np.full((3, 9), np.nan), track_length=100.0)


def test_speed_at_is_np_interp_of_the_path_speed() -> None:
    """Path.speed_at (the reference's σ recursion, in floats) against np.interp, with the
    period for a closed path and held ends for an open one."""
    tr = ring()
    pts = centerline_points(tr, 30.0)
    pts[:, 4] = 30.0 + 5.0 * np.sin(3.0 * pts[:, 7] / tr.L * 2 * np.pi)  # a varying speed
    closed = Path.from_points(pts, track_length=tr.L, closed=True)
    opened = Path.from_points(pts[:200], track_length=tr.L)
    rng = np.random.default_rng(0)
    for path, period in ((closed, closed.length), (opened, None)):
        sig = np.concatenate(
            [rng.uniform(-2 * path.length, 3 * path.length, 300), path.sigma, [0.0, path.length]]
        )
        ref = np.interp(sig, path.sigma, path.v, period=period)
        got = np.array([path.speed_at(float(s)) for s in sig])
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-9)
