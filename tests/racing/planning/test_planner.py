"""The planner end to end (S5): variants by name, on Yas North, with a known-dynamics world
model (the single-track PhysicsStepper of tests/racing/world_model/test_rollout.py)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from racing.planning import racing_line
from racing.planning.decision import ReferenceLine
from racing.planning.planner import PLANNERS, PlannerSettings, make_planner
from racing.planning.scoring import PredictedFutures
from racing.track import load_track
from racing.vehicle import car_envelope
from racing.world_model.rollout import WorldModel, WorldState
from schemas import TRAJECTORY_COLUMNS, Mode
from tests.racing.physics_stepper import PhysicsStepper

TRACK = load_track("yas_north")
ENV = car_envelope()
LINE = racing_line(TRACK, ENV)
REF = ReferenceLine(LINE, TRACK)


WM = WorldModel(PhysicsStepper(), TRACK)


def futures_fn(w: WorldState, candidates: np.ndarray, dt: float) -> PredictedFutures:
    return PredictedFutures.from_futures(WM.rollout(w, candidates, ENV, dt))


def on_line(i: int, opponents: np.ndarray | None = None, v: float | None = None) -> WorldState:
    """The ego on the racing line at its point i, at the line's speed (or v)."""
    speed = float(LINE.v[i]) if v is None else v
    x = np.array([LINE.x[i], LINE.y[i], LINE.psi[i], speed, 0.0, 0.0])
    prev = x.copy()
    prev[:2] -= speed * 0.05 * np.array([np.cos(x[2]), np.sin(x[2])])
    opp = np.zeros((0, 4)) if opponents is None else np.asarray(opponents, dtype=float)
    return WorldState(
        x_hist=np.stack((prev, x)),
        u_hist=np.zeros((2, 2)),
        ego_frenet=(float(LINE.s_center[i]), float(LINE.l[i])),
        opponents=opp,
        ids=np.arange(opp.shape[0], dtype=np.int64) + 1,
    )


def _check_feasible(traj: np.ndarray, H: int = 30) -> None:
    assert traj.shape == (H, len(TRAJECTORY_COLUMNS))
    assert np.all(np.isfinite(traj))
    np.testing.assert_allclose(traj[:, 0], np.arange(1, H + 1) * 0.1)
    q = TRACK.interp(traj[:, 7])
    assert np.all(traj[:, 8] <= q.w_left - 0.95) and np.all(traj[:, 8] >= -q.w_right + 0.95)
    eta = ENV.eta(traj[:, 5], traj[:, 4] ** 2 * traj[:, 6], traj[:, 4])
    assert float(np.max(eta)) <= 1.05


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_variants_run_end_to_end_and_produce_a_feasible_trajectory(name: str) -> None:
    i = 300
    s_i = float(LINE.s_center[i])
    opp = np.array([[s_i + 35.0, float(LINE.l[i]), float(LINE.v[i]) - 12.0, 0.0]])
    kw = {"futures_fn": futures_fn} if PLANNERS[name].world_model else {}
    planner = make_planner(name, TRACK, REF, **kw)
    res = planner.plan(on_line(i, opp), ENV)
    _check_feasible(res.trajectory)
    K = res.candidates.shape[0]
    assert res.scores.score.shape == res.scores.rejected.shape == (K,)
    assert len(res.scores.reasons) == K
    assert 0 <= res.selected < K and res.planner == name
    np.testing.assert_allclose(res.trajectory, res.candidates[res.selected])
    if PLANNERS[name].world_model:
        assert K == 36
        assert res.opponent_futures.shape == (1, 31, 2)
        assert not res.fallback
        # the slower car ahead is not hit by the selected candidate's predicted future
        assert not res.scores.rejected[res.selected]
    elif name == "rule":
        assert res.decision.mode in ("overtake_left", "overtake_right", "follow")


def test_unknown_planner_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match="known: bc, no_world_model, rule, sac, world_model"):
        make_planner("mpc", TRACK, REF)


def test_degradation_caps_speed_and_emergency_stop_brakes() -> None:
    planner = make_planner("world_model", TRACK, REF, futures_fn=futures_fn)
    w = on_line(1500, v=28.0)
    deg = planner.plan(w, ENV, mode=Mode.degradation)
    assert deg.speed_limit == 30.0
    assert float(np.max(deg.candidates[..., 4])) <= 30.0 + 1e-6
    # replanned under 0.7 E_t: no point beyond the contracted envelope
    env_d = ENV.scaled(mode_scale=0.7)
    P = deg.candidates
    ok = deg.feasible
    assert ok[deg.names.index("holdx1.00")]
    eta = env_d.eta(P[ok][..., 5], P[ok][..., 4] ** 2 * P[ok][..., 6], P[ok][..., 4])
    assert float(np.max(eta)) <= 1.05
    stop = planner.plan(on_line(1500), ENV, mode="emergency_stop")
    assert stop.names[stop.selected] == "hold-brake"
    v = stop.trajectory[:, 4]
    assert np.all(np.diff(v) <= 1e-9) and v[-1] < 0.5 * float(LINE.v[1500])


def test_cycle_time_excluding_the_futures_call() -> None:
    """Reports the median / p95 of 50 cycles (not asserted: numbers come from benchmarks)."""
    planner = make_planner("world_model", TRACK, REF, futures_fn=_canned_futures())
    w = on_line(300)
    times = []
    for _ in range(50):
        t0 = time.perf_counter()
        res = planner.plan(w, ENV)
        times.append((time.perf_counter() - t0) * 1e3 - res.futures_ms)
    med, p95 = float(np.median(times)), float(np.percentile(times, 95))
    print(f"planner cycle without futures: median {med:.2f} ms, p95 {p95:.2f} ms")
    assert med > 0.0


def _canned_futures() -> Any:
    """A futures_fn that answers at once from one real rollout (to time the planner alone)."""
    cache: dict[str, PredictedFutures] = {}

    def fn(w: WorldState, candidates: np.ndarray, dt: float) -> PredictedFutures:
        if "f" not in cache:
            cache["f"] = futures_fn(w, candidates, dt)
        return cache["f"]

    return fn


def test_settings_validate() -> None:
    with pytest.raises(ValueError):
        PlannerSettings(degradation_envelope_scale=1.5)


@pytest.mark.parametrize("name", ["world_model", "world_model_rule"])
def test_a_stopped_or_crawling_car_launches_with_the_shipped_world_model(name: str) -> None:
    """After an Emergency stop, or a start before the world model answered, the car stands
    or crawls; the shipped model predicts launches poorly (η_lim near its clip), and a
    penalty at a crawl would brake for ever. At every speed below launch_v_max, on four
    stretches of the lap, the plan accelerates."""
    from racing.world_model.bundle import load_bundle

    bundle = load_bundle()
    wm = bundle.world_model(TRACK)
    dyn = wm.dynamics
    h, dt = int(getattr(dyn, "h", 2)), float(dyn.dt)

    def fn(w: WorldState, candidates: np.ndarray, step: float) -> PredictedFutures:
        return PredictedFutures.from_futures(wm.rollout(w, candidates, ENV, step))

    planner = make_planner(name, TRACK, REF, futures_fn=fn)
    for i in (50, 300, 800, 1150):
        for v0 in (0.0, 1.0, 2.0, 3.0, 4.0):
            w = on_line(i, v=v0)
            back = np.arange(h - 1, -1, -1)[:, None] * dt * v0
            x = np.repeat(w.x_hist[-1:], h, axis=0)
            x[:, :2] -= back * np.array([np.cos(x[0, 2]), np.sin(x[0, 2])])
            w = WorldState(x, np.zeros((h, 2)), w.ego_frenet, w.opponents, w.ids)
            planner.reset()
            res = planner.plan(w, ENV)
            assert res.trajectory[-1, 4] > v0 + 10.0, (i, v0, res.names[res.selected])
