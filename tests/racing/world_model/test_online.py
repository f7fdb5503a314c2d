"""The world model's view of the present (racing/world_model/online.py): steady histories,
tracked objects ↔ opponents, the sampled ego history, ε_ego^wm and E_t (S4,
eq. supp_adaptive_factor), against known answers."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from racing.track import DEFAULT_TRACK, load_track
from racing.vehicle.envelope import EnvelopeGrid
from racing.world_model import (
    OnlineSettings,
    OnlineWorldState,
    objects_from_opponents,
    opponents_from_objects,
    steady_history,
    with_present,
)
from racing.world_model.rollout import WorldState
from schemas import EgoState

TRACK = load_track(DEFAULT_TRACK)
DT = 0.1  # [s] model step of the fake stepper
H = 3  # [steps] its history


class HoldStepper:
    """A DynamicsStepper that predicts x_{t+1} = x_t + bias (the bias on (vx, vy, r))."""

    dt = DT
    h = H

    def __init__(self, bias: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.bias = np.array([0.0, 0.0, 0.0, *bias])

    def start(self, x_hist: np.ndarray, u_hist: np.ndarray) -> Any:
        return x_hist[:, -1].copy()

    def step(self, carry: Any, u: np.ndarray) -> tuple[Any, np.ndarray]:
        return carry, carry + self.bias


def _grid() -> EnvelopeGrid:
    v = np.array([0.0, 100.0])
    return EnvelopeGrid(
        speeds=v,
        a_x_max_acc=np.full(2, 10.0),
        a_x_max_dec=np.full(2, 25.0),
        a_y_max=np.full(2, 20.0),
        c=np.full(2, 2.0),
    )


def _ego(**kw: float) -> EgoState:
    base: dict[str, Any] = {"x": 0.0, "y": 0.0, "psi": 0.0, "vx": 10.0, "vy": 0.0, "r": 0.0}
    base.update(kw)
    return EgoState(**base, cov=np.zeros((6, 6)))


# ---- steady_history ----------------------------------------------------------------------------
def test_steady_history_on_a_straight_line() -> None:
    xh, uh = steady_history(_ego(x=5.0, y=1.0, vx=10.0), 3, 0.1)
    np.testing.assert_allclose(xh[:, 0], [3.0, 4.0, 5.0], atol=1e-12)  # oldest first
    np.testing.assert_allclose(xh[:, 1], 1.0, atol=1e-12)
    np.testing.assert_allclose(xh[:, 2:], np.tile([0.0, 10.0, 0.0, 0.0], (3, 1)), atol=1e-12)
    np.testing.assert_array_equal(uh, np.zeros((3, 2)))


def test_steady_history_heading_and_velocity_along_a_turn() -> None:
    ego = _ego(x=2.0, y=-1.0, psi=0.5, vx=20.0, vy=0.5, r=0.2)
    xh, uh = steady_history(ego, 4, 0.05)
    assert xh.shape == (4, 6) and uh.shape == (4, 2)
    np.testing.assert_array_equal(xh[-1], [2.0, -1.0, 0.5, 20.0, 0.5, 0.2])  # the present
    np.testing.assert_allclose(xh[:, 2], 0.5 - 0.2 * 0.05 * np.arange(3, -1, -1), atol=1e-15)
    # each back step moves by the world velocity at that row's heading
    psi = xh[:, 2]
    vx_w = 20.0 * np.cos(psi) - 0.5 * np.sin(psi)
    np.testing.assert_allclose(xh[:, 0], 2.0 - vx_w * 0.05 * np.arange(3, -1, -1), atol=1e-12)


def test_a_steady_history_holds_the_latest_command() -> None:
    _, uh = steady_history(_ego(vx=30.0, r=0.3), 4, 0.1, u=(1.5, 0.04))
    np.testing.assert_array_equal(uh, np.tile([1.5, 0.04], (4, 1)))


def test_the_present_replaces_the_newest_sample_and_keeps_the_inputs() -> None:
    xh = np.array([[0.0, 0.0, 3.1, 20.0, 0.0, 0.1], [2.0, 0.0, 3.12, 20.0, 0.0, 0.1]])
    uh = np.array([[0.5, 0.02], [0.6, 0.03]])
    w = WorldState(xh, uh, (10.0, 0.2), np.zeros((0, 4)), np.zeros(0, dtype=np.int64))
    now = with_present(w, _ego(x=3.0, y=0.1, psi=-3.14, vx=20.5, vy=0.1, r=0.12, s=11.0, l=0.3))
    np.testing.assert_array_equal(now.x_hist[0], xh[0])
    np.testing.assert_array_equal(now.u_hist, uh)
    assert now.ego_frenet == (11.0, 0.3)
    # the heading stays continuous across ±π: −3.14 is 3.1432 after 3.12
    assert now.x[2] == pytest.approx(-3.14 + 2 * math.pi)
    np.testing.assert_allclose(now.x[[0, 1, 3, 4, 5]], [3.0, 0.1, 20.5, 0.1, 0.12])
    np.testing.assert_array_equal(w.x_hist, xh)  # the history it came from is untouched


# ---- objects ↔ opponents -----------------------------------------------------------------------
def test_objects_opponents_round_trip() -> None:
    s_ego, l_ego = 300.0, 0.5
    p = TRACK.to_cartesian(np.array([s_ego]), np.array([l_ego]))
    ego = _ego(
        x=float(p.x[0]), y=float(p.y[0]), psi=float(p.psi[0]) + 0.05, vx=40.0, s=s_ego, l=l_ego
    )
    opp = np.array(
        [[320.0, -1.5, 42.0, 0.3], [280.0, 2.0, 35.0, -0.2], [TRACK.L - 5.0, 0.0, 50.0, 0.0]]
    )
    ids = np.array([7, 3, 11])
    objects = objects_from_opponents(opp, ids, ego, TRACK)
    assert [o.id for o in objects.objects] == [7, 3, 11]
    o0 = objects.objects[0]
    assert o0.ds == pytest.approx(20.0) and o0.dl == pytest.approx(-2.0)
    assert objects.objects[2].ds == pytest.approx(-305.0)  # wrapped across the line
    back, back_ids = opponents_from_objects(objects, ego.psi, TRACK)
    np.testing.assert_array_equal(back_ids, ids)
    np.testing.assert_allclose(back, opp, atol=1e-6)


def test_opponents_from_objects_keeps_only_confirmed() -> None:
    ego = _ego()
    objects = objects_from_opponents(np.array([[10.0, 0.0, 30.0, 0.0]]), [1], ego, TRACK)
    objects.objects[0].confirmed = False
    opp, ids = opponents_from_objects(objects, ego.psi, TRACK)
    assert opp.shape == (0, 4) and ids.shape == (0,)


# ---- OnlineWorldState --------------------------------------------------------------------------
def _feed(ows: OnlineWorldState, n: int, t0: float = 0.0, vx: float = 10.0) -> float:
    """n ego samples of a car on a straight line at vx, one per model step; returns the last t."""
    t = t0
    for k in range(n):
        t = t0 + k * DT
        ows.on_ego(_ego(x=vx * t, vx=vx), t)
    return t


def test_world_state_after_a_steady_history() -> None:
    ows = OnlineWorldState(HoldStepper(), TRACK, _grid())
    assert not ows.ready(0.0)
    ows.on_command(2.0, 0.01)
    t = _feed(ows, H)
    assert ows.ready(t)
    w = ows.world_state(t)
    np.testing.assert_allclose(w.x_hist[:, 0], [0.0, 1.0, 2.0], atol=1e-12)
    np.testing.assert_array_equal(w.u_hist, np.tile([2.0, 0.01], (H, 1)))
    assert w.opponents.shape == (0, 4)
    assert ows.eps_wm() == 0.0  # no comparison yet
    _feed(ows, 2, t0=t + DT)
    assert ows.eps_wm() == 0.0  # the hold model is exact on a steady car


def test_eps_wm_of_a_biased_model() -> None:
    st = OnlineSettings()
    ows = OnlineWorldState(HoldStepper(bias=(0.197, 0.0, 0.0)), TRACK, _grid(), st)
    _feed(ows, H + 4)
    # every comparison: e = (1, 0, 0) in eps_scale units, mean over the 3 channels = 1/3
    assert ows.eps_wm() == pytest.approx(math.sqrt(1.0 / 3.0), rel=1e-9)


def test_stale_and_broken_history() -> None:
    ows = OnlineWorldState(HoldStepper(), TRACK, _grid(), OnlineSettings(stale_s=0.5))
    t = _feed(ows, H)
    assert ows.ready(t) and not ows.ready(t + 0.6)
    with pytest.raises(ValueError, match="no world state"):
        ows.world_state(t + 0.6)
    ows.on_ego(_ego(x=100.0), t + 1.0)  # a hole of more than two steps: history restarts
    assert not ows.ready(t + 1.0)
    ows.reset()
    assert not ows.ready(t + 1.0) and ows.eps_wm() == 0.0


def test_envelope_shrinks_by_exp_of_lambda_eps() -> None:
    ows = OnlineWorldState(HoldStepper(), TRACK, _grid(), OnlineSettings(lambda_wm=0.05))
    v = np.array([30.0])
    a0 = ows.envelope(eps_wm=0.0).limits(v)
    a1 = ows.envelope(eps_wm=1.0).limits(v)
    assert a1.a_y[0] / a0.a_y[0] == pytest.approx(math.exp(-0.05), rel=1e-12)
    assert a1.a_x_acc[0] / a0.a_x_acc[0] == pytest.approx(math.exp(-0.05), rel=1e-12)
    half = ows.envelope(eps_wm=0.0, mu=0.5).limits(v)
    assert half.a_y[0] / a0.a_y[0] == pytest.approx(0.5, rel=1e-12)


@pytest.mark.parametrize(
    ("degradation", "thermal", "deviation"),
    [("none", False, False), ("thermal", True, False), ("wm", False, True),
     ("synergistic", True, True)],
)  # fmt: skip
def test_each_degradation_contracts_the_envelope_by_its_own_signals(
    degradation: str, thermal: bool, deviation: bool
) -> None:
    """Cold tires (ψ(40 °C) = 1 − 5e-5 · 45² = 0.89875) and ε = 2 (exp(−0.1)): each S10.3
    mechanism applies only its signals; μ_t / μ_ref applies in every one."""
    st = OnlineSettings(lambda_wm=0.05, degradation=degradation)  # type: ignore[arg-type]
    ows = OnlineWorldState(HoldStepper(), TRACK, _grid(), st)
    env = ows.envelope(mu=0.9, tire_temps_c=[40.0] * 4, eps_wm=2.0)
    expected = 0.9 * (0.89875 if thermal else 1.0) * (math.exp(-0.1) if deviation else 1.0)
    assert env.rho_a == pytest.approx(expected, rel=1e-12)
    assert env.tire_temp_c == pytest.approx(40.0) and env.eps_wm == pytest.approx(2.0)


def test_an_unknown_degradation_is_refused() -> None:
    with pytest.raises(ValueError, match="degradation must be one of"):
        OnlineSettings(degradation="aggressive")  # type: ignore[arg-type]


# ---- the opponents' history: observed acceleration ---------------------------------------------
def test_opponent_history_gives_the_slope_of_a_speeding_up_car() -> None:
    """Objects at 20 Hz of a car whose v_s grows 4 m/s² and one that holds 50 m/s: a_obs is
    4 and 0; an id never seen is 0, a repeated stamp adds nothing and an id unseen for over
    a second is forgotten."""
    ows = OnlineWorldState(HoldStepper(), TRACK, _grid())
    ego = _ego(x=0.0, vx=40.0, s=0.0, l=0.0)
    ows.on_ego(ego, 0.0)
    for k in range(10):
        t = 0.05 * k
        opp = np.array([[100.0 + 40.0 * t, 0.0, 40.0 + 4.0 * t, 0.0], [150.0, 1.0, 50.0, 0.0]])
        objects = objects_from_opponents(opp, [3, 8], ego, TRACK)
        objects.header.stamp = t
        ows.on_objects(objects)
        ows.on_objects(objects)  # the same message twice
    np.testing.assert_allclose(ows.history.accel([3, 8, 99]), [4.0, 0.0, 0.0], atol=1e-6)
    ows.on_ego(ego, 0.1)
    ows.on_ego(ego, 0.2)
    ows.on_ego(ego, 0.3)
    w = ows.world_state(0.45)
    np.testing.assert_allclose(w.opponent_accel(), [4.0, 0.0], atol=1e-6)
    later = objects_from_opponents(np.array([[200.0, 0.0, 40.0, 0.0]]), [8], ego, TRACK)
    later.header.stamp = 2.0
    ows.on_objects(later)
    assert ows.history.accel([3]) == pytest.approx([0.0])  # 3 unseen since 0.45 s: forgotten
    ows.reset()
    assert ows.history.accel([8]) == pytest.approx([0.0])


def test_world_state_accelerations_must_match_the_ids() -> None:
    w = WorldState(np.zeros((H, 6)), np.zeros((H, 2)), (0.0, 0.0), np.zeros((2, 4)), np.arange(2))
    np.testing.assert_array_equal(w.opponent_accel(), [0.0, 0.0])
    bad = WorldState(w.x_hist, w.u_hist, w.ego_frenet, w.opponents, w.ids, np.zeros(3))
    with pytest.raises(ValueError, match="3 opponent accelerations but 2 ids"):
        bad.opponent_accel()
