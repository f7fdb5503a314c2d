"""The free-run counterfactual: kinematics against known answers, the opponents as the
simulator runs them, and the reachable-overtake count."""

from __future__ import annotations

import numpy as np
import pytest

from racing.sim import Simulator, generate_scenario
from racing.sim.free_run import free_run
from racing.sim.scenario import OpponentSpec, Scenario
from racing.track import load_track
from racing.vehicle import car_envelope


@pytest.fixture(scope="module")
def track():  # type: ignore[no-untyped-def]
    return load_track("yas_north")


def _scenario(v0: float, *opponents: OpponentSpec, horizon_s: float = 10.0) -> Scenario:
    return Scenario(
        seed=0,
        track="yas_north",
        kind="scenario",
        s0=100.0,
        l0=0.0,
        v0=v0,
        mu=1.0,
        tire_temp_c=80.0,
        horizon_s=horizon_s,
        opponents=opponents,
    )


def _const(value: float):  # type: ignore[no-untyped-def]
    return lambda s: np.full(np.shape(s), value)


def test_on_its_profile_the_ghost_drives_v_times_t(track) -> None:  # type: ignore[no-untyped-def]
    run = free_run(track, _scenario(30.0), _const(30.0), _const(0.0), car_envelope())
    assert run.s[-1] == pytest.approx(300.0, rel=1e-9)
    assert np.allclose(run.v, 30.0)
    assert run.v_avg(150.0) == pytest.approx(30.0)
    assert run.reachable == 0


def test_from_rest_it_accelerates_within_e0_up_to_the_profile(track) -> None:  # type: ignore[no-untyped-def]
    e0 = car_envelope()
    run = free_run(track, _scenario(0.0), _const(40.0), _const(0.0), e0)
    dv = np.diff(run.v) / np.diff(run.t)
    a_acc = e0.limits(np.maximum(run.v[:-1], 1.0)).a_x_acc  # at the speed of each step
    assert np.all(dv <= a_acc + 1e-9) and np.all(dv >= -1e-9)
    assert run.v[-1] == pytest.approx(40.0)
    # s is the integral of v (trapezoids): the average over the run is below the top speed
    assert run.s[-1] == pytest.approx(np.trapezoid(run.v, run.t), rel=1e-9)
    assert 0.0 < run.v_avg(run.s[-1]) < 40.0


def test_too_fast_for_the_profile_it_brakes_within_e0(track) -> None:  # type: ignore[no-untyped-def]
    e0 = car_envelope()
    run = free_run(track, _scenario(60.0), _const(20.0), _const(0.0), e0)
    dv = np.diff(run.v) / np.diff(run.t)
    assert np.all(dv <= 1e-9)
    assert np.all(-dv <= e0.limits(run.v[:-1]).a_x_dec + 1e-9)
    assert run.v[-1] == pytest.approx(20.0)


def test_a_slow_car_ahead_is_reachable_and_a_fast_one_is_not(track) -> None:  # type: ignore[no-untyped-def]
    slow = OpponentSpec(ds=30.0, l=3.0, v=15.0, pace=0.3, line_l=3.0, behaviour="hold_line")
    fast = OpponentSpec(ds=60.0, l=-3.0, v=60.0, pace=0.99, line_l=-3.0, behaviour="hold_line")
    run = free_run(track, _scenario(30.0, slow, fast), _const(35.0), _const(0.0), car_envelope())
    assert run.opponents_ds.shape == (run.t.size, 2)
    assert run.opponents_ds[0] == pytest.approx([30.0, 60.0])
    assert run.opponents_ds[-1, 0] < -run.clear_m  # passed
    assert run.opponents_ds[-1, 1] > 0.0  # still ahead
    assert run.reachable == 1


def test_opponents_move_as_in_the_simulator_when_the_ego_drives_the_same(track) -> None:  # type: ignore[no-untyped-def]
    """The ghost's opponents are the simulator's: same start, same policy, same step."""
    sc = generate_scenario(3, track)
    sim = Simulator(track)
    sim.reset(sc)
    run = free_run(track, sc, _const(sc.v0), _const(sc.l0), car_envelope(), horizon_s=0.5)
    assert sim.opponents is not None
    assert run.opponents_ds[0] == pytest.approx(sim.opponents.s - sc.s0)


def test_an_endless_horizon_is_refused(track) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="finite horizon"):
        free_run(
            track, _scenario(30.0, horizon_s=np.inf), _const(30.0), _const(0.0), car_envelope()
        )
