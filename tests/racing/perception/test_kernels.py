"""The ground model's compiled outward walk against the numpy walk it replaced."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from racing.perception.kernels import ground_walk


def _walk(h_min: np.ndarray, k_near: int, dr: float, tan_s: float, cap: float) -> np.ndarray:
    """The walk as remove_ground did it before the kernel: vectorised over the sectors."""
    n_bins = h_min.shape[1] - 1
    h_prev = np.zeros(h_min.shape[0])
    r_prev = np.full(h_min.shape[0], float(k_near) * dr)
    out = np.zeros_like(h_min)
    out[:, n_bins] = -np.inf
    for kb in range(k_near, n_bins):
        r_k = (kb + 0.5) * dr
        ok = h_min[:, kb] - h_prev <= np.minimum((r_k - r_prev) * tan_s, cap)
        h_prev = np.where(ok, h_min[:, kb], h_prev)
        r_prev = np.where(ok, r_k, r_prev)
        out[:, kb] = h_prev
    return out


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    n_sec=st.integers(1, 12),
    n_bins=st.integers(2, 40),
    empty=st.floats(0.0, 0.6),
)
def test_the_walk_matches_the_numpy_walk(seed: int, n_sec: int, n_bins: int, empty: float) -> None:
    rng = np.random.default_rng(seed)
    h = rng.normal(0.0, 0.2, (n_sec, n_bins + 1)).cumsum(axis=1) * 0.3
    h[rng.random(h.shape) < empty] = np.inf  # empty cells
    k_near = int(rng.integers(0, n_bins))
    args = (k_near, 1.0, math.tan(math.radians(8.0)), 0.25)
    np.testing.assert_array_equal(ground_walk(h, *args), _walk(h, *args))


def test_a_step_too_steep_is_not_ground_and_the_walk_goes_on_from_the_last_ground() -> None:
    h = np.array([[0.0, 0.0, 0.05, 1.0, 0.1, 0.0]])  # a 1 m kerb in bin 3
    out = ground_walk(h, 1, 1.0, math.tan(math.radians(8.0)), 0.25)
    np.testing.assert_allclose(out[0, :5], [0.0, 0.0, 0.05, 0.05, 0.1])
    assert out[0, 5] == -math.inf
