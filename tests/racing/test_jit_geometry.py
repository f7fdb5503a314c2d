"""The numba angle wrap (racing/_jit_geometry.py) is racing.geometry.wrap_angle, bit for bit."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from racing._jit_geometry import wrap_angle_jit
from racing.geometry import wrap_angle


@given(st.floats(min_value=-1e4, max_value=1e4, allow_nan=False))
def test_wrap_angle_jit_equals_wrap_angle(a: float) -> None:
    assert wrap_angle_jit(a) == wrap_angle(a)


def test_wrap_angle_jit_at_pi_and_multiples() -> None:
    for a in (math.pi, -math.pi, 3.0 * math.pi, -3.0 * math.pi, 0.0, 2.0 * math.pi):
        assert wrap_angle_jit(a) == wrap_angle(a)
    assert wrap_angle_jit(-math.pi) == math.pi
