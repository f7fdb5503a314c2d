"""RateGovernor: slows the clock when the control or the plan loop lags, speeds up when both
keep up."""

from __future__ import annotations

import pytest

from services.runtime import RateGovernor, RateGovernorSettings


def run(
    gov: RateGovernor,
    lag_s: float,
    seconds: float,
    t0: float = 0.0,
    plan_lag_s: float | None = None,
) -> float:
    """Feed ``lag_s`` at 50 Hz (and ``plan_lag_s`` at 10 Hz) for ``seconds`` of wall time; the
    wall time at the end."""
    t, k = t0, 0
    while t < t0 + seconds:
        gov.lag(lag_s)
        if plan_lag_s is not None and k % 5 == 0:
            gov.lag(plan_lag_s, "plan")
        gov.update(t)
        t += 0.02
        k += 1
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


def test_a_passing_stall_is_climbed_back_in_seconds_not_minutes() -> None:
    """Three seconds of lag (a burst of CPU steal) cut the clock to ~0.2; once the fleet keeps
    up again the clock is back at the rate it ran before within a dozen seconds."""
    gov = RateGovernor()
    t = run(gov, 0.01, 10.0)
    t = run(gov, 0.2, 3.0, t)
    assert gov.rate < 0.25
    t = run(gov, 0.01, 12.0, t)
    assert gov.rate == pytest.approx(1.0)


def test_a_stall_that_comes_back_lowers_the_rate_it_climbs_back_to() -> None:
    gov = RateGovernor()
    t = run(gov, 0.01, 5.0)
    t = run(gov, 0.2, 1.0, t)
    t = run(gov, 0.01, 10.0, t)
    assert gov.rate == pytest.approx(1.0)  # the first stall passed
    t = run(gov, 0.2, 1.0, t)  # again, 11 s later: 1.0 does not hold
    t = run(gov, 0.01, 6.0, t)
    assert 0.74 < gov.rate < 0.8  # back fast to one step lower than before (0.75), no higher
    run(gov, 0.01, 12.0, t)  # then on at the slow pace: ×1.05 every 4 s
    assert 0.76 < gov.rate < 0.9


def test_lags_between_the_thresholds_hold_the_rate() -> None:
    gov = RateGovernor(rate=0.5)
    run(gov, 0.03, 20.0)
    assert gov.rate == pytest.approx(0.5)


def test_a_lagging_planner_slows_the_clock_though_the_control_loop_keeps_up() -> None:
    """The control path may run at a real-time priority while the planner starves; the plan
    loop counts after its warm-up (the world model's first compiles)."""
    gov = RateGovernor()
    t = run(gov, 0.01, gov.settings.plan_warmup_s - 1.0, plan_lag_s=0.35)
    assert gov.rate == pytest.approx(1.0)  # warming up
    run(gov, 0.01, 3.0, t, plan_lag_s=0.35)
    assert gov.rate < 0.6


def test_one_slow_plan_cycle_a_period_does_not_slow_the_clock() -> None:
    """A garbage collection or a timed-out query is one late plan, not a starved planner."""
    gov = RateGovernor()
    t = 0.0
    gov.update(t)
    for _ in range(20):
        for k in range(25):
            gov.lag(0.01)
            if k % 5 == 0:
                gov.lag(0.5 if k == 0 else 0.05, "plan")
        t += 0.5
        gov.update(t)
    assert gov.rate == pytest.approx(1.0)


def test_a_fleet_speeds_up_only_when_both_loops_keep_up() -> None:
    gov = RateGovernor(rate=0.3)
    t = run(gov, 0.01, gov.settings.plan_warmup_s + 1.0, plan_lag_s=0.15)
    held = gov.rate
    t = run(gov, 0.01, 60.0, t, plan_lag_s=0.15)  # the planner between its marks: held
    assert gov.rate == pytest.approx(held)
    run(gov, 0.01, 60.0, t, plan_lag_s=0.05)
    assert gov.rate > 1.5 * held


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
        {"plan_lag_low_s": 0.3, "plan_lag_high_s": 0.2},
        {"down": 1.2},
        {"up": 0.9},
        {"quantile": 0.0},
        {"plan_quantile": 1.5},
    ],
)
def test_bad_settings_fail_loudly(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        RateGovernorSettings(**bad)
