"""RateGovernor: slows the clock when the control loop lags, speeds up when it keeps up."""

from __future__ import annotations

import pytest

from services.runtime import RateGovernor, RateGovernorSettings


def run(gov: RateGovernor, lag_s: float, seconds: float, t0: float = 0.0) -> float:
    """Feed ``lag_s`` at 50 Hz for ``seconds`` of wall time; the wall time at the end."""
    t = t0
    while t < t0 + seconds:
        gov.lag(lag_s)
        gov.update(t)
        t += 0.02
    return t


def test_a_lagging_fleet_slows_the_clock_down_to_the_floor() -> None:
    gov = RateGovernor()
    t = run(gov, 0.2, 2.0)
    assert gov.rate < 0.8  # a few periods of 0.5 s, ×0.8 each
    run(gov, 0.2, 30.0, t)
    assert gov.rate == pytest.approx(gov.settings.min_rate)


def test_a_fleet_that_keeps_up_returns_to_real_time_and_no_further() -> None:
    gov = RateGovernor(rate=0.3)
    t = run(gov, 0.01, 2.0)
    assert gov.rate == pytest.approx(0.3)  # calm_s (4 s) before the first speed-up
    run(gov, 0.01, 200.0, t)
    assert gov.rate == pytest.approx(1.0)


def test_lags_between_the_thresholds_hold_the_rate() -> None:
    gov = RateGovernor(rate=0.5)
    run(gov, 0.03, 20.0)
    assert gov.rate == pytest.approx(0.5)


def test_no_samples_no_change() -> None:
    gov = RateGovernor(rate=0.5)
    for k in range(100):
        assert gov.update(0.1 * k) is None
    assert gov.rate == 0.5


def test_the_decision_uses_a_high_quantile_not_the_mean() -> None:
    gov = RateGovernor()
    t = 0.0
    gov.update(t)
    for _ in range(5):  # 20 % of the cycles late: the 90 % quantile sees them
        for k in range(25):
            gov.lag(0.2 if k % 5 == 0 else 0.005)
        t += 0.5
        gov.update(t)
    assert gov.rate < 1.0


@pytest.mark.parametrize(
    "bad",
    [
        {"min_rate": 0.0},
        {"min_rate": 2.0},
        {"lag_low_s": 0.05, "lag_high_s": 0.04},
        {"down": 1.2},
        {"up": 0.9},
        {"quantile": 0.0},
    ],
)
def test_bad_settings_fail_loudly(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        RateGovernorSettings(**bad)
