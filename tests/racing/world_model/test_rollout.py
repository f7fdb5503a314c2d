"""Parallel futures (S5.4): tracking a candidate through known single-track dynamics."""

from __future__ import annotations

import numpy as np
import pytest

from racing.track import load_track
from racing.vehicle import car_envelope
from racing.vehicle.single_track import step
from racing.world_model.rollout import (
    RolloutSettings,
    WorldModel,
    WorldState,
    frenet_velocity,
)
from tests.racing.physics_stepper import PARAMS, PhysicsStepper

TRACK = load_track("yas_north")


def _state_on_line(s0: float, v: float, l0: float = 0.0) -> WorldState:
    pose = TRACK.to_cartesian(s0, l0)
    x = np.array([float(pose.x), float(pose.y), float(pose.psi), v, 0.0, 0.0])
    prev = x.copy()
    prev[:2] -= v * PhysicsStepper.dt * np.array([np.cos(x[2]), np.sin(x[2])])
    return WorldState(
        x_hist=np.stack((prev, x)),
        u_hist=np.zeros((2, 2)),
        ego_frenet=(s0, l0),
        opponents=np.zeros((0, 4)),
        ids=np.zeros(0, dtype=np.int64),
    )


def _candidate(s0: float, v: np.ndarray, l: np.ndarray, dt: float = 0.1) -> np.ndarray:  # noqa: E741
    s = s0 + np.cumsum(v) * dt
    return np.stack((s, l, v), axis=-1)


S0 = 300.0  # [m] a straight-ish part of Yas North
ENV = car_envelope()


def test_tracks_a_feasible_candidate_along_the_centreline() -> None:
    wm = WorldModel(PhysicsStepper(), TRACK)
    w = _state_on_line(S0, 25.0)  # into a corner of κ ≈ 0.029 1/m: a_y ≈ 18 m/s²
    cand = _candidate(S0, np.full(30, 25.0), np.zeros(30))[None]
    f = wm.rollout(w, cand, ENV)
    assert f.ego.shape == (1, 31, 6) and f.ego_frenet.shape == (1, 31, 2)
    assert f.eta_env.shape == f.eta_lim.shape == (1, 30)
    np.testing.assert_allclose(f.ego[0, 0], w.x)
    assert np.max(np.abs(f.ego_frenet[0, :, 1])) < 0.5  # stays on the line
    assert np.max(np.abs(f.ego[0, :, 3] - 25.0)) < 1.0
    # progress along the track matches the candidate's
    assert abs(f.ego_frenet[0, -1, 0] - cand[0, -1, 0]) < 2.0
    assert np.all(f.eta_env < 1.0) and np.all(f.eta_control < 1.0)


def test_an_impossible_speed_demand_is_flagged_and_the_law_stays_in_the_envelope() -> None:
    """50 m/s more in a second is beyond a_x,max^acc: the speed cannot be tracked. The speed
    law keeps a_x inside E_t (the friction ellipse, as the deployed controller does); an
    unlimited law asks the car for more than E_t allows."""
    w = _state_on_line(S0, 30.0)
    v = np.concatenate((np.linspace(45.0, 80.0, 10), np.full(20, 80.0)))
    cand = _candidate(S0, v, np.zeros(30))[None]
    f = WorldModel(PhysicsStepper(), TRACK).rollout(w, cand, ENV)
    assert float(np.max(f.eta_control)) >= 1.0
    lim = ENV.limits(np.maximum(f.ego[0, :-1, 3], 1.0))
    assert np.all(f.u[0, :, 0] <= lim.a_x_acc + 1e-9)
    free = RolloutSettings(friction_limited=False)
    g = WorldModel(PhysicsStepper(), TRACK, settings=free).rollout(w, cand, ENV)
    assert float(np.max(g.u[0, :, 0])) > float(np.max(lim.a_x_acc)) + 1.0
    assert float(np.max(g.eta_env)) > 1.0


@pytest.mark.parametrize("v", [5.0, 20.0, 47.0, 80.0])
@pytest.mark.parametrize("r", [0.0, 0.2, -0.4, 0.9])
def test_the_speed_laws_bounds_are_the_envelopes_friction_ellipse(v: float, r: float) -> None:
    """On the table's grid speeds the bounds are E_t's a_x available at a_y = v r, with the
    floor where |a_y| reaches a_y,max."""
    from racing.world_model.rollout import _friction_bounds

    wm = WorldModel(PhysicsStepper(), TRACK)
    lo, hi = _friction_bounds(np.array([v]), np.array([r]), wm._friction_table(ENV), 1.0, 0.1)
    lim = ENV.limits(v)
    acc = max(float(ENV.a_x_available(v * r, v, braking=False)), 0.1 * float(lim.a_x_acc))
    dec = max(float(ENV.a_x_available(v * r, v, braking=True)), 0.1 * float(lim.a_x_dec))
    assert hi[0] == pytest.approx(acc, rel=1e-9) and lo[0] == pytest.approx(-dec, rel=1e-9)


def test_at_rest_slip_angles_and_yaw_mismatch_fade_out() -> None:
    """Steering while standing is no loss of control: below v_active the slip angles and
    η_stability fade linearly to 0 at rest (the longitudinal part of η_tire stays)."""
    from dataclasses import replace

    from racing.world_model.limits import LimitSettings

    w = _state_on_line(S0, 0.0)
    cand = _candidate(S0, np.linspace(0.2, 6.0, 30), np.full(30, 2.0))[None]  # launch aside
    f = WorldModel(PhysicsStepper(), TRACK).rollout(w, cand, ENV)
    unfaded = RolloutSettings(limits=replace(LimitSettings(), v_active=1e-9))
    g = WorldModel(PhysicsStepper(), TRACK, settings=unfaded).rollout(w, cand, ENV)
    np.testing.assert_allclose(f.ego, g.ego)  # the same motion
    fade = np.clip(f.ego[0, 1:, 3] / LimitSettings().v_active, 0.0, 1.0)
    np.testing.assert_allclose(f.eta_stability, g.eta_stability * fade, atol=1e-12)
    assert np.all(f.eta_tire <= g.eta_tire + 1e-12)
    assert float(np.max(g.eta_tire - f.eta_tire)) > 0.1
    # above v_active nothing fades
    np.testing.assert_allclose(f.eta_tire[0, fade >= 1.0], g.eta_tire[0, fade >= 1.0])


def test_lateral_offset_is_followed_and_batch_rows_are_independent() -> None:
    wm = WorldModel(PhysicsStepper(), TRACK)
    w = _state_on_line(S0, 40.0)
    hold = _candidate(S0, np.full(30, 40.0), np.zeros(30))
    left = _candidate(S0, np.full(30, 40.0), np.minimum(np.arange(1, 31) * 0.2, 3.0))
    both = wm.rollout(w, np.stack((hold, left)), ENV)
    alone = wm.rollout(w, left[None], ENV)
    np.testing.assert_allclose(both.ego[1], alone.ego[0], atol=1e-9)
    assert abs(both.ego_frenet[1, -1, 1] - 3.0) < 0.6
    assert abs(both.ego_frenet[0, -1, 1]) < 0.5


def test_opponents_without_an_interaction_model_move_at_constant_velocity() -> None:
    wm = WorldModel(PhysicsStepper(), TRACK)
    w0 = _state_on_line(S0, 40.0)
    opp = np.array([[S0 + 30.0, 1.0, 35.0, 0.0], [S0 - 400.0, -1.0, 30.0, 0.5]])
    w = WorldState(w0.x_hist, w0.u_hist, w0.ego_frenet, opp, np.array([7, 9]))
    f = wm.rollout(w, _candidate(S0, np.full(30, 40.0), np.zeros(30))[None], ENV)
    assert list(f.opponent_ids) == [7, 9]
    np.testing.assert_allclose(f.opponents[0, 0, -1, :2], [S0 + 30.0 + 3.0 * 35.0, 1.0])
    np.testing.assert_allclose(f.opponents[0, 1, -1, 1], -1.0 + 3.0 * 0.5)


def test_opponents_across_the_finish_line_are_unwrapped_and_the_nearest_kept() -> None:
    wm = WorldModel(PhysicsStepper(), TRACK, settings=RolloutSettings(J_max=1))
    L = TRACK.L
    s_ego = L - 10.0
    w0 = _state_on_line(s_ego, 40.0)
    opp = np.array([[200.0, 0.0, 40.0, 0.0], [5.0, 0.0, 40.0, 0.0]])  # 15 m ahead, across
    w = WorldState(w0.x_hist, w0.u_hist, w0.ego_frenet, opp, np.array([1, 2]))
    f = wm.rollout(w, _candidate(s_ego, np.full(10, 40.0), np.zeros(10))[None], ENV)
    assert list(f.opponent_ids) == [2]
    assert f.opponents[0, 0, 0, 0] == pytest.approx(s_ego + 15.0)


def test_frenet_velocity() -> None:
    v_s, v_l = frenet_velocity(10.0, 0.0, np.pi / 2)
    assert v_s == pytest.approx(0.0, abs=1e-12) and v_l == pytest.approx(10.0)


def test_predict_ego_is_the_kernel_stepped_open_loop() -> None:
    wm = WorldModel(PhysicsStepper(), TRACK)
    w = _state_on_line(S0, 40.0)
    u = np.tile([1.0, 0.02], (10, 1))
    pred = wm.predict_ego(w, u)
    x = w.x.copy()
    for k in range(10):
        x = step(x, u[k], PARAMS, 0.05, substeps=4)
        np.testing.assert_allclose(pred[k + 1], x, atol=1e-12)


@pytest.mark.parametrize(
    ("candidates", "dt", "error", "match"),
    [
        (np.zeros((2, 30)), 0.1, ValueError, "shape"),
        (np.zeros((0, 30, 3)), 0.1, ValueError, "at least one"),
        (np.zeros((65, 30, 3)), 0.1, OverflowError, "exceed"),
        (np.zeros((4, 61, 3)), 0.1, OverflowError, "exceed"),
        (np.full((1, 5, 3), np.nan), 0.1, ValueError, "NaN"),
        (np.zeros((1, 5, 3)), 0.07, ValueError, "multiple"),
        (np.zeros((1, 5, 3)), 2.0, ValueError, "dt"),
        (np.full((1, 5, 3), -3.0), 0.1, ValueError, "speeds"),
    ],
)
def test_bad_requests_say_what_is_wrong(
    candidates: np.ndarray, dt: float, error: type[Exception], match: str
) -> None:
    wm = WorldModel(PhysicsStepper(), TRACK)
    with pytest.raises(error, match=match):
        wm.rollout(_state_on_line(S0, 40.0), candidates, ENV, dt=dt)


@pytest.mark.parametrize(
    "changes",
    [{}, {"tire": "linear", "actuator": "none", "h": 3}, {"use_residual": False}],
)
def test_compiled_closed_loop_equals_the_kernel_stepped(changes: dict[str, object]) -> None:
    """With a DynamicsKernel the closed loop runs compiled (``_jit``): the same futures as
    the kernel's ``step`` batched over the candidates, to round-off."""
    import dataclasses

    import torch

    from racing.world_model.dynamics import DynamicsSettings, EgoDynamicsModel

    model = EgoDynamicsModel(dataclasses.replace(DynamicsSettings(), **changes))  # type: ignore[arg-type]
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for q in model.parameters():  # a non-zero residual
            q.add_(0.05 * torch.randn(q.shape, generator=gen, dtype=q.dtype))
    kernel = model.kernel()
    rng = np.random.default_rng(4)
    h = kernel.h
    base = _state_on_line(S0, 45.0, 0.5)
    xh = np.repeat(base.x_hist[-1:], h, axis=0) + rng.normal(0.0, 0.05, (h, 6))
    uh = np.column_stack([rng.normal(0.0, 2.0, h), rng.normal(0.0, 0.02, h)])
    w = WorldState(xh, uh, base.ego_frenet, base.opponents, base.ids)
    t = np.arange(1, 31) * 0.1
    cands = np.stack(
        [
            _candidate(S0, 45.0 + dv * t, dl * np.minimum(t, 1.0))
            for dv in (-8, 0, 4)
            for dl in (-3, 2)
        ]
    )
    fast = WorldModel(kernel, TRACK).rollout(w, cands, ENV)
    ref = WorldModel(kernel, TRACK, compiled=False).rollout(w, cands, ENV)
    for name in ("ego", "u", "a", "eta_env", "eta_lim"):
        np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), rtol=0, atol=1e-9)
