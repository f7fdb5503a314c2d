"""The equations of S9 against their case tables, and the merge's algebra (hypothesis)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from racing.safety import (
    ChannelTest,
    ResidualIndicators,
    dropout_mode,
    e_ke,
    e_kw,
    merge,
    residual_indicators,
    residual_magnitude,
    residual_mode,
    s_pos,
    v_est,
    v_whl,
    velocity_mode,
)
from schemas import Mode

E, D, N = Mode.emergency_stop, Mode.degradation, Mode.normal
BOOLS = (False, True)


@pytest.mark.parametrize("flags", list(itertools.product(BOOLS, repeat=5)))
def test_dropout_table_all_32_rows(flags: tuple[bool, ...]) -> None:
    """eq. supp_safety_dropout_logic, row by row."""
    s_imu, s_gnss, s_lidar, s_whl, s_kis = flags
    pos = s_gnss or s_lidar
    if not s_imu or not pos or not s_whl:
        expect = E
    elif not s_kis:
        expect = D
    else:
        expect = N
    assert dropout_mode(*flags) == expect
    assert s_pos(s_gnss, s_lidar) == pos


def test_dropout_gnss_and_lidar_back_each_other_up() -> None:
    assert dropout_mode(True, False, True, True, True) == N
    assert dropout_mode(True, True, False, True, True) == N
    assert dropout_mode(True, False, False, True, True) == E


@pytest.mark.parametrize(("kw", "ke"), list(itertools.product(BOOLS, repeat=2)))
def test_velocity_mode_either_term_stops(kw: bool, ke: bool) -> None:
    """eq. supp_speed_consistency_emergency."""
    assert velocity_mode(kw, ke) == (E if kw or ke else N)


def test_mismatch_terms() -> None:
    # v^whl is the mean of the FRONT wheels only (fl, fr), times the radius
    assert v_whl([100.0, 110.0, 0.0, 500.0], 0.3) == pytest.approx(31.5)
    assert v_est(3.0, 4.0) == pytest.approx(5.0)
    assert e_kw(30.0, 31.5) == pytest.approx(1.5)
    assert e_ke(30.0, v_est(30.0, 3.0)) == pytest.approx(math.hypot(30, 3) - 30)


@pytest.mark.parametrize("flags", list(itertools.product(BOOLS, repeat=4)))
def test_residual_mode_all_16_combinations(flags: tuple[bool, ...]) -> None:
    """eq. supp_residual_based_mode."""
    D_res, C_kis, C_gnss, C_lidar = flags
    if C_kis or (C_gnss and C_lidar):
        expect = E
    elif D_res:
        expect = D
    else:
        expect = N
    assert residual_mode(*flags) == expect


def test_a_single_position_source_critical_is_no_emergency_stop() -> None:
    assert residual_mode(True, False, True, False) == D
    assert residual_mode(True, False, False, True) == D


def test_residual_indicators_by_group() -> None:
    """eq. supp_residual_indicators: D over all channels, C per modality."""
    tests = [
        ChannelTest("gnss_pos", "gnss", over_d=True, over_c=True),
        ChannelTest("wheels_vx", "wheels", over_d=True, over_c=True),  # in no critical set
        ChannelTest("lidar_psi", "lidar", over_d=False, over_c=False),
    ]
    assert residual_indicators(tests) == ResidualIndicators(True, False, True, False)
    kis = [ChannelTest("optical_v", "kis", over_d=False, over_c=True)]
    assert residual_indicators(kis) == ResidualIndicators(False, True, False, False)
    assert residual_indicators([]) == ResidualIndicators()


def test_residual_magnitude_is_the_norm_and_wraps_angles() -> None:
    assert residual_magnitude(np.array([0.6, 0.8])) == pytest.approx(1.0)
    assert residual_magnitude(np.array([-0.3])) == pytest.approx(0.3)
    assert residual_magnitude(np.array([2 * math.pi - 0.1]), wrap_angle=True) == pytest.approx(0.1)
    assert math.isnan(residual_magnitude(np.array([np.nan, 0.0])))
    # the localizer's positions are 3-D: only x, y count with axes=(0, 1)
    assert residual_magnitude(np.array([0.6, 0.8, 5.0]), axes=(0, 1)) == pytest.approx(1.0)
    assert residual_magnitude(np.array([0.5]), axes=(0, 1)) == pytest.approx(0.5)


def test_merge_priority_order() -> None:
    """S9.4: Emergency stop > Degradation > Normal."""
    assert merge(N, D, E) == E
    assert merge(D, N) == D
    assert merge(N, N, N) == N
    assert merge() == N
    assert isinstance(merge(D), Mode)


modes = st.sampled_from(list(Mode))


@given(st.lists(modes, max_size=6))
def test_merge_is_the_max(ms: list[Mode]) -> None:
    assert merge(*ms) == max(ms, default=N)
    assert all(merge(*ms) >= m for m in ms)


@given(st.lists(modes, min_size=1, max_size=6), st.integers(0, 5), modes)
def test_merge_is_monotone(ms: list[Mode], i: int, raised: Mode) -> None:
    """Making any input more conservative never makes the result less conservative."""
    i %= len(ms)
    more = list(ms)
    more[i] = max(ms[i], raised)
    assert merge(*more) >= merge(*ms)
    assert merge(*ms, raised) >= merge(*ms)
