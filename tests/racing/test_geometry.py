"""racing.geometry: the angle wrap's range and identity mod 2π; the arc-length table."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from racing.geometry import arc_length_table, wrap_angle, wrap_progress

ANGLES = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)


@given(ANGLES)
def test_wrap_angle_range_and_identity_mod_2pi(a: float) -> None:
    w = wrap_angle(a)
    assert isinstance(w, float)
    assert -math.pi < w <= math.pi
    k = (a - w) / (2.0 * math.pi)
    assert abs(k - round(k)) < 1e-9 * max(1.0, abs(a))


@given(st.lists(ANGLES, min_size=1, max_size=20))
def test_wrap_angle_array_matches_scalar(a: list[float]) -> None:
    w = wrap_angle(np.array(a))
    assert w.shape == (len(a),)
    assert list(w) == [wrap_angle(x) for x in a]


def test_wrap_angle_at_pi() -> None:
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(np.array([-math.pi]))[0] == math.pi


def test_arc_length_table_of_a_circle() -> None:
    th = np.linspace(0.0, 2.0 * math.pi, 65)
    pts = np.column_stack((np.cos(th), np.sin(th)))
    pts[-1] = pts[0]
    spline = CubicSpline(th, pts, bc_type="periodic")
    s, u = arc_length_table(spline, th)
    assert s.shape == u.shape == (8 * 64 + 1,)
    assert s[0] == 0.0 and np.all(np.diff(s) > 0)
    assert abs(s[-1] - 2.0 * math.pi) < 1e-6


@given(
    st.floats(-1e5, 1e5, allow_nan=False),
    st.floats(10.0, 1e4, allow_nan=False),
)
def test_wrap_progress_range_and_identity_mod_L(d: float, L: float) -> None:
    w = float(wrap_progress(d, L))
    assert -0.5 * L < w <= 0.5 * L
    k = (d - w) / L
    assert abs(k - round(k)) < 1e-6


def test_wrap_progress_across_the_line() -> None:
    np.testing.assert_allclose(wrap_progress([2990.0 - 10.0, 10.0 - 2990.0, 1500.0], 3000.0),
                               [2980.0 - 3000.0, 20.0, 1500.0])  # fmt: skip
