"""Recorded world-model data (racing/world_model/dataset.py): an agent's observed
acceleration from its history (S4.2's w_{t−h:t}), against known answers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from racing.world_model.dataset import (
    A_OBS_MAX,
    HISTORY_S,
    WORLD_HZ,
    observed_acceleration,
    world_accelerations,
)


@settings(max_examples=60, deadline=None)
@given(
    a=st.floats(-25.0, 25.0),
    v0=st.floats(0.0, 80.0),
    n=st.integers(2, 6),
    t_end=st.floats(-100.0, 100.0),
)
def test_the_slope_of_a_uniformly_accelerating_car_is_its_acceleration(
    a: float, v0: float, n: int, t_end: float
) -> None:
    t = t_end + np.linspace(-HISTORY_S, 0.0, n)
    assert observed_acceleration(t, v0 + a * (t - t_end), np.ones(n, bool)) == pytest.approx(
        a, abs=1e-6
    )


def test_invalid_samples_are_ignored_and_too_short_a_history_is_unknown() -> None:
    t = np.array([-0.2, -0.1, 0.0])
    v = np.array([99.0, 41.0, 42.0])  # the first sample is a glitch, marked invalid
    assert observed_acceleration(t, v, [False, True, True]) == pytest.approx(10.0)
    assert observed_acceleration(t, v, [False, False, True]) == 0.0  # one sample: unknown
    near = np.array([-0.01, 0.0])
    assert observed_acceleration(near, [40.0, 41.0], [True, True]) == 0.0  # span < HISTORY_S/4
    assert observed_acceleration(t, [0.0, 50.0, 100.0], [True] * 3) == A_OBS_MAX  # clipped


def test_world_accelerations_of_recorded_rows() -> None:
    """Agent 1 speeds up at 3 m/s² from row 0, agent 2 appears at row 4 and holds its speed:
    a_obs is 0 at a first sighting and the slope once two rows are seen."""
    n_t = 8
    world = np.zeros((n_t, 5, 5))
    t = np.arange(n_t) / WORLD_HZ
    world[:, 1, 2] = 40.0 + 3.0 * t
    world[:, 1, 4] = 1.0
    world[4:, 2, 2] = 55.0
    world[4:, 2, 4] = 1.0
    a = world_accelerations(world)
    assert a.shape == (n_t, 5)
    np.testing.assert_allclose(a[0, 1], 0.0)
    np.testing.assert_allclose(a[1:, 1], 3.0, atol=1e-9)
    np.testing.assert_array_equal(a[:, 2], 0.0)
    np.testing.assert_array_equal(a[:, 3], 0.0)  # never present
