"""D_wm: world-model rollout data (S7.3, eq. supp_wm_rollout_dataset), Rollout(W, π, φ, E).

An imagined episode starts from a generated scenario whose ranges are wider than the
benchmark's (:class:`ImaginationSettings`: the controlled variations of initial gaps and
opponent speeds, opponent behaviours, μ, tire temperature and near-limit entry speeds) and
steps 1 s at a time *inside the world model*: the planner (world-model scoring around an
exploring decision, the behaviour that records D_real) selects τ* on W's futures; the next
world state is W's own prediction along τ* at +1 s (the ego from the dynamics model, the
opponents from the interaction model conditioned on τ*). E_t = E0 scaled by
ρ_a = (μ / μ_ref) ψ(T̄) (eq. supp_adaptive_factor, no prediction-error term).

An episode ends at ``steps`` or at a predicted incident within the step: the boxes of the ego
and an opponent overlapping (collision), the body over a track edge (boundary), or
η_lim > ``eta_incident`` for ``incident_hold_s`` (loss of control). Its cycles (one per
second) become transitions with ``RewardSettings(macro_cycles=1)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from racing.planning.decision import ReferenceLine
from racing.planning.learned import (
    Cycle,
    ExploringPolicy,
    LearnedDecisionPolicy,
    MeanActor,
    cycle_of,
)
from racing.planning.planner import make_planner
from racing.planning.scoring import PredictedFutures
from racing.sim.scenario import ScenarioSettings, generate_scenario
from racing.track import Track
from racing.vehicle.adaptive import TireTemperatureWindow
from racing.vehicle.envelope import Envelope
from racing.world_model.dataset import HISTORY_S, observed_acceleration
from racing.world_model.rollout import Futures, WorldModel, WorldState

__all__ = ["ImaginationSettings", "ImaginedEpisode", "imagine_episode"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ImaginationSettings:
    """The imagined episodes and their controlled variations (engineering choices)."""

    steps: int = 20  # [-] 1-s steps (the scenarios' 20 s)
    dt: float = 0.1  # [s] the futures' step
    ds_range: tuple[float, float] = (-60.0, 100.0)  # [m] opponent starts (bench: −50, 80)
    dv_range: tuple[float, float] = (-14.0, 5.0)  # [m/s] opponent − ego speed (bench: −10, 3)
    ego_speed_frac: tuple[float, float] = (0.6, 1.05)  # [-] near-limit entries (bench: ≤ 0.9)
    mu_range: tuple[float, float] = (0.8, 1.1)  # [-] (bench: 0.9, 1.05)
    tire_temp_range: tuple[float, float] = (40.0, 110.0)  # [°C] (bench: 55, 95)
    mu_ref: float = 1.0  # [-] μ of E0
    w_car: float = 1.9  # [m]
    l_car: float = 5.0  # [m]
    eta_incident: float = 1.8  # [-] η_lim this high ...
    incident_hold_s: float = 0.3  # [s] ... this long is a loss of control

    def scenarios(self) -> ScenarioSettings:
        return ScenarioSettings(
            ds_range=self.ds_range,
            dv_range=self.dv_range,
            ego_speed_frac=self.ego_speed_frac,
            mu_range=self.mu_range,
            tire_temp_range=self.tire_temp_range,
        )


@dataclass(frozen=True)
class ImaginedEpisode:
    cycles: list[Cycle]  # one per second
    outcome: str  # success | collision | boundary | instability
    mu: float
    tire_temp_c: float


def _start(track: Track, s0: float, l0: float, v0: float, h: int, dt: float) -> WorldState:
    q = track.interp(s0)
    p = track.to_cartesian(s0, l0)
    psi = float(q.psi)
    r = v0 * float(q.kappa)
    k = np.arange(h - 1, -1, -1, dtype=np.float64) * dt  # time before now, oldest first
    xh = np.stack(
        (
            float(p.x) - v0 * np.cos(psi) * k,
            float(p.y) - v0 * np.sin(psi) * k,
            psi - r * k,
            np.full(h, v0),
            np.zeros(h),
            np.full(h, r),
        ),
        axis=1,
    )
    return WorldState(xh, np.zeros((h, 2)), (s0, l0), np.zeros((0, 4)), np.zeros(0, np.int64))


def _incident(f: Futures, k: int, n: int, track: Track, st: ImaginationSettings) -> str:
    """What ends the episode within steps 1..n of candidate k's future ('' if nothing)."""
    s, l = f.ego_frenet[k, 1 : n + 1, 0], f.ego_frenet[k, 1 : n + 1, 1]  # noqa: E741
    if f.opponents.shape[1]:
        o = f.opponents[k, :, 1 : n + 1]
        ds = track.delta_s(o[..., 0], s)
        if np.any((np.abs(ds) < st.l_car) & (np.abs(o[..., 1] - l) < st.w_car)):
            return "collision"
    q = track.interp(s)
    half = 0.5 * st.w_car
    if np.any(l > q.w_left - half) or np.any(l < -q.w_right + half):
        return "boundary"
    over = f.eta_lim[k, :n] > st.eta_incident
    run = max(1, round(st.incident_hold_s / f.dt))
    if over.size >= run and np.any(np.convolve(over, np.ones(run), "valid") >= run):
        return "instability"
    return ""


def imagine_episode(
    seed: int,
    track: Track,
    reference: ReferenceLine,
    model: WorldModel,
    E0: Envelope,
    *,
    sigma: float = 0.3,
    settings: ImaginationSettings | None = None,
    progress: Callable[[int], None] | None = None,
    actor: MeanActor | None = None,
) -> ImaginedEpisode:
    """One imagined episode of ``seed`` (module docstring). With ``actor`` the decisions are
    π's, sampled (Rollout(W, π, φ, E) of the refinement loop), instead of the exploring rule."""
    st = settings or ImaginationSettings()
    sc = generate_scenario(seed, track, st.scenarios())
    psi = TireTemperatureWindow()(sc.tire_temp_c)
    env = E0.scaled(rho_a=sc.mu / st.mu_ref * float(psi), mu=sc.mu, psi_temp=float(psi))
    last: dict[str, Futures] = {}

    def futures(w: WorldState, cands: FloatArray, dt: float) -> PredictedFutures:
        f = model.rollout(w, cands, env, dt)
        last["f"] = f
        return PredictedFutures.from_futures(f)

    planner = make_planner("world_model_rule", track, reference, futures_fn=futures)
    pol: ExploringPolicy | LearnedDecisionPolicy = (
        ExploringPolicy(planner.policy, track, reference, sigma=sigma, seed=seed, hold_cycles=1)
        if actor is None
        else LearnedDecisionPolicy(track, reference, actor, explore=True, seed=seed, hold_cycles=1)
    )
    planner.policy = pol
    dyn = model.dynamics
    h, ddt = int(getattr(dyn, "h", 2)), float(dyn.dt)
    w = _start(track, sc.s0, sc.l0, sc.v0, h, ddt)
    J = len(sc.opponents)
    opp = np.array([[sc.s0 + o.ds, o.l, o.v, 0.0] for o in sc.opponents]).reshape(J, 4)
    opp[:, 0] %= track.L
    w = WorldState(w.x_hist, w.u_hist, w.ego_frenet, opp, np.arange(J, dtype=np.int64))
    n = round(1.0 / st.dt)
    cycles: list[Cycle] = []
    outcome = "success"
    for i in range(st.steps):
        res = planner.plan(w, env)
        k = res.selected
        f = last["f"]
        a_e, a = pol.last
        eta = float(res.scores.eta_lim_max[k])
        ctx = res.context
        cycles.append(
            cycle_of(w, track, reference, env, ctx.intention if ctx else None, a, a_e, eta)
        )
        why = _incident(f, k, n, track, st)
        # the world a second later, as W predicts it along τ*
        x1 = f.ego[k, n]
        s1, l1 = float(f.ego_frenet[k, n, 0]) % track.L, float(f.ego_frenet[k, n, 1])
        o1 = f.opponents[k, :, n].copy() if J else np.zeros((0, 4))
        if J:
            o1[:, 0] %= track.L
        u1 = f.u[k, n - 1]
        # the opponents' observed acceleration, from their predicted last HISTORY_S
        back = min(n, round(HISTORY_S / f.dt))
        v_hist = f.opponents[k, :, n - back : n + 1, 2]  # (J, back + 1)
        a1 = observed_acceleration(np.arange(-back, 1) * f.dt, v_hist, True)
        w = WorldState(
            np.repeat(x1[None], h, 0), np.repeat(u1[None], h, 0), (s1, l1), o1, w.ids, a1
        )
        if progress is not None:
            progress(i)
        if why or i == st.steps - 1:
            # the state it ends in (its action is never used: no transition starts there)
            cycles.append(cycle_of(w, track, reference, env, None, a, a_e, 0.0))
            outcome = why or outcome
            break
    return ImaginedEpisode(cycles, outcome, float(sc.mu), float(sc.tire_temp_c))
