"""e >^{W,ρ} δ (S9.2) over a time window of irregular samples."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from racing.safety import WindowedExceedance


def feed(w: WindowedExceedance, samples: list[tuple[float, float]]) -> list[bool]:
    out = []
    for t, e in samples:
        w.push(t, e)
        out.append(w.holds(t))
    return out


def test_isolated_spikes_are_ignored() -> None:
    w = WindowedExceedance(1.0, W_s=0.3, rho=0.5, min_samples=3)
    rng = np.random.default_rng(1)
    samples = [(k * 0.01, 9.0 if k % 7 == 0 else float(rng.uniform(0, 0.5))) for k in range(200)]
    assert not any(feed(w, samples))


def test_sustained_exceedance_triggers_once_more_than_rho_of_the_window() -> None:
    dt = 2.0**-6  # [s] binary fractions keep the window's edges exact
    w = WindowedExceedance(1.0, W_s=30 * dt, rho=0.5, min_samples=3)
    feed(w, [(k * dt, 0.0) for k in range(1, 101)])  # 30 clean samples in the window
    # from sample 101 on every sample exceeds; the window always holds 30 samples
    out = feed(w, [((100 + k) * dt, 5.0) for k in range(1, 31)])
    first = out.index(True)
    assert first == 15  # 16 of 30 exceed: 53 % > 50 %; 15 of 30 is exactly ρ, not above
    assert all(out[first:])


def test_ratio_counts_samples_not_time() -> None:
    """Irregular arrivals: each sample weighs the same, whatever the gap before it."""
    w = WindowedExceedance(1.0, W_s=1.0, rho=0.5)
    for t, e in [(0.1, 2.0), (0.15, 0.0), (0.2, 0.0), (0.9, 2.0), (0.95, 2.0)]:
        w.push(t, e)
    assert w.ratio(0.95) == pytest.approx(3 / 5)
    assert w.holds(0.95)


def test_samples_leave_the_window() -> None:
    w = WindowedExceedance(1.0, W_s=0.5, rho=0.5)
    for k in range(10):
        w.push(k * 0.0625, 3.0)  # 0 … 0.5625
    assert w.holds(0.5625)
    assert w.count(1.0) == 1  # only t = 0.5625 is in (0.5, 1.0]; t = 0.5 has left
    assert not w.holds(1.25)  # an empty window is never exceeded
    assert w.ratio(1.25) == 0.0


def test_too_few_samples_never_hold() -> None:
    w = WindowedExceedance(1.0, W_s=0.5, rho=0.5, min_samples=3)
    assert feed(w, [(0.0, 9.0), (0.1, 9.0), (0.2, 9.0)]) == [False, False, True]


def test_nan_counts_as_exceeding_and_equality_does_not() -> None:
    w = WindowedExceedance(1.0, W_s=1.0, rho=0.0)
    w.push(0.0, 1.0)
    assert not w.holds(0.0)
    w.push(0.1, math.nan)
    assert w.holds(0.1)


def test_time_going_back_is_clamped() -> None:
    w = WindowedExceedance(1.0, W_s=0.5, rho=0.5)
    w.push(1.0, 2.0)
    w.push(0.2, 2.0)  # stamped 1.0
    assert w.count(1.4) == 2


def test_memory_stays_bounded_without_queries() -> None:
    w = WindowedExceedance(1.0, W_s=100 / 1024, rho=0.5)
    for k in range(10_000):
        w.push(k / 1024, 0.0)
    assert len(w._samples) == 100  # evicted on push as well as on query


@pytest.mark.parametrize(("W_s", "rho", "n"), [(0.0, 0.5, 1), (1.0, 1.0, 1), (1.0, 0.5, 0)])
def test_bad_parameters_are_refused(W_s: float, rho: float, n: int) -> None:
    with pytest.raises(ValueError):
        WindowedExceedance(1.0, W_s=W_s, rho=rho, min_samples=n)


@given(
    st.lists(st.tuples(st.floats(0.0, 0.2), st.floats(0.0, 2.0)), min_size=1, max_size=60),
    st.floats(0.05, 1.0),
    st.floats(0.0, 0.95),
)
def test_matches_a_brute_force_window(
    steps: list[tuple[float, float]], W_s: float, rho: float
) -> None:
    w = WindowedExceedance(1.0, W_s=W_s, rho=rho)
    t, seen = 0.0, []
    for dt, e in steps:
        t += dt
        w.push(t, e)
        seen.append((t, e))
        inside = [x for ti, x in seen if ti > t - W_s]
        expect = sum(x > 1.0 for x in inside) > rho * len(inside)
        assert w.holds(t) == expect
