"""The planner: decision → τ_ref → candidates → R(τ, E_t) → futures → scores → τ* (S5).

Variants by name (:data:`PLANNERS`, :func:`make_planner`), each an evaluation and a
decision policy (``DECISION_POLICIES``):

* ``"world_model"`` (ours): the 36 candidates go to one batched futures call (S5.4) and are
  scored on the predicted futures (S5.5);
* ``"world_model_rule"``: the same scoring around the rule state machine's decision;
* ``"no_world_model"``: the S10.1 ablation — the same candidates scored on the *current*
  world state with a driving-safety field (no prediction of any kind);
* ``"rule"``: the rule-based state machine's own τ_ref (S8.4), replanned under E_t, no
  candidate evaluation;
* ``"bc"``, ``"sac"``: the behaviour-cloning and model-free SAC baselines (S8.4): the
  learned decision's own τ_ref, no world-model scoring (``models/policy/``).

The futures come from a callable ``futures_fn(w, candidates (K, H, 3) [s, l, v_x], dt) ->
PredictedFutures``: the service plugs in the ``wm/rollout`` query, tests a `WorldModel`.
Safety modes (S9.4): ``normal``; ``degradation`` (speed ≤ 30 m/s, E_t × 0.7, speeds
replanned under that); ``emergency_stop`` (the braking candidate, nothing evaluated).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from racing.planning import learned as _learned  # noqa: F401  (registers "learned", "bc", "sac")
from racing.planning.candidates import (
    CandidateSet,
    CandidateSettings,
    build_candidates,
    make_delta_planner,
)
from racing.planning.decision import (
    Decision,
    DecisionContext,
    ReferenceLine,
    TransitionSettings,
    YieldSettings,
    make_decision_policy,
    transition,
    with_speed_cap,
    yield_lane,
)
from racing.planning.policy_state import intentions
from racing.planning.scoring import (
    FieldSettings,
    PredictedFutures,
    Scores,
    ScoreSettings,
    score_current,
    score_futures,
    select,
)
from racing.planning.speed import SpeedSettings
from racing.track import Track
from racing.vehicle.envelope import Envelope
from racing.world_model.rollout import WorldState
from schemas.safety import Mode

__all__ = [
    "PLANNERS",
    "FuturesFn",
    "PlanResult",
    "Planner",
    "PlannerSettings",
    "Variant",
    "make_planner",
]

FloatArray = npt.NDArray[np.float64]
FuturesFn = Callable[[WorldState, FloatArray, float], PredictedFutures]


@dataclass(frozen=True)
class PlannerSettings:
    """One planner's settings (S5); sub-settings per component."""

    decision: str = "rule"  # decision policy by name (DECISION_POLICIES)
    delta: str = "geometric"  # delta planner by name (DELTA_PLANNERS): geometric | learned
    transition: TransitionSettings = field(default_factory=TransitionSettings)  # H, Δt
    candidates: CandidateSettings = field(default_factory=CandidateSettings)
    speed: SpeedSettings = field(default_factory=SpeedSettings)
    scores: ScoreSettings = field(default_factory=ScoreSettings)
    yielding: YieldSettings = field(default_factory=YieldSettings)  # yield_lane
    field: FieldSettings = field(default_factory=FieldSettings)
    degradation_v_max: float = 30.0  # [m/s] speed limit in Degradation (S9.4)
    degradation_envelope_scale: float = 0.7  # [-] E_t contraction in Degradation (S9.4)

    def __post_init__(self) -> None:
        if not self.degradation_v_max > 0.0:
            raise ValueError("PlannerSettings.degradation_v_max must be > 0")
        if not 0.0 < self.degradation_envelope_scale <= 1.0:
            raise ValueError("PlannerSettings.degradation_envelope_scale must be in (0, 1]")


@dataclass(frozen=True)
class PlanResult:
    """One planner cycle: what the Trajectory and Candidates messages carry."""

    trajectory: FloatArray  # (H, 9) TRAJECTORY_COLUMNS of τ*
    candidates: FloatArray  # (K, H, 9)
    scores: Scores  # per-candidate parts, rejected, reasons, selected, fallback
    decision: Decision  # ξ_d and the intention
    opponent_futures: FloatArray  # (J, H+1, 2) predicted opponent s, l for τ* ((0, ·) none)
    names: tuple[str, ...]  # (K,) candidate names
    feasible: npt.NDArray[np.bool_]  # (K,) speed replanning kept the path inside E_t (S5.3)
    planner: str
    mode: Mode
    speed_limit: float | None  # [m/s] the Degradation cap, if applied
    compute_ms: float  # [ms] the cycle without the futures call
    futures_ms: float  # [ms] the futures call
    context: DecisionContext | None = None  # what the decision policy was given

    @property
    def selected(self) -> int:
        return self.scores.selected

    @property
    def fallback(self) -> bool:
        return self.scores.fallback


def _as_mode(mode: Mode | str | int) -> Mode:
    if isinstance(mode, Mode):
        return mode
    if isinstance(mode, str):
        try:
            return Mode[mode]
        except KeyError:
            raise ValueError(
                f"unknown safety mode {mode!r}; known: {[m.name for m in Mode]}"
            ) from None
    return Mode(int(mode))


class Planner:
    """Future-aware reasoning of S5 (the ``world_model`` variant; subclasses change the
    evaluation).

    Args:
        track: the circuit.
        reference: the racing line with v_ref(s; E0).
        futures_fn: the parallel futures (S5.4); needed by ``world_model`` only.
        settings: the planner's settings.
    """

    name = "world_model"

    def __init__(
        self,
        track: Track,
        reference: ReferenceLine,
        *,
        futures_fn: FuturesFn | None = None,
        settings: PlannerSettings | None = None,
    ) -> None:
        self.track = track
        self.reference = reference
        self.settings = settings or PlannerSettings()
        self.futures_fn = futures_fn
        self.policy = make_decision_policy(self.settings.decision, track, reference)
        self.delta = make_delta_planner(self.settings.delta, self.settings.candidates)
        # the last cycle's predicted opponents along τ*: ids (J,), (J, H+1, 2) s, l, and Δt
        self._predicted: tuple[npt.NDArray[np.int64], FloatArray, float] | None = None
        self._future_ids = np.zeros(0, dtype=np.int64)

    def reset(self) -> None:
        self.policy.reset()
        self.delta.reset()
        self._predicted = None

    def context(self, w: WorldState, envelope: Envelope) -> DecisionContext:
        """E_t and the intention ι of w_t's opponents from the last cycle's futures."""
        opp = np.asarray(w.opponents, dtype=np.float64).reshape(-1, 4)
        p = self._predicted
        iota = intentions(
            w.ids,
            opp,
            p[1] if p else None,
            p[0] if p else None,
            p[2] if p else 0.1,
            track_length=self.track.L,
        )
        return DecisionContext(envelope=envelope, intention=iota)

    # ---- the cycle --------------------------------------------------------------------------
    def plan(
        self, w: WorldState, envelope: Envelope, *, mode: Mode | str = Mode.normal
    ) -> PlanResult:
        """τ* for w_t under E_t in the given safety mode."""
        t0 = time.perf_counter()
        st = self.settings
        m = _as_mode(mode)
        env, speed, trans, cap = envelope, st.speed, st.transition, None
        ctx = self.context(w, envelope)
        decision = yield_lane(
            self.policy.decide(w, ctx), w, self.track, self.reference, st.yielding
        )
        if m is Mode.degradation:
            cap = st.degradation_v_max
            env = envelope.scaled(
                mode_scale=min(envelope.mode_scale, st.degradation_envelope_scale)
            )
            speed = replace(speed, v_max=min(speed.v_max, cap))
            trans = replace(trans, v_max=min(trans.v_max, cap))
            decision = with_speed_cap(decision, cap)
        ref = transition(w, decision, self.track, self.reference, trans)
        v0 = float(w.x[3])
        only = self._only(m)
        cands = build_candidates(
            ref,
            self.delta,
            self.track,
            env,
            v0,
            settings=st.candidates,
            speed=speed,
            only=only,
            w=w,
        )
        fut_ms = 0.0
        if m is Mode.emergency_stop:
            scores = _unscored(cands.K, cands.modes.brake_index, "emergency_stop: braking")
            opp_f = np.zeros((0, ref.H + 1, 2))
        else:
            scores, opp_f, fut_ms = self._evaluate(w, cands)
            self._predicted = (self._future_ids, opp_f, cands.dt) if opp_f.shape[0] else None
        k = scores.selected
        ms = (time.perf_counter() - t0) * 1e3 - fut_ms
        return PlanResult(
            trajectory=cands.points[k].copy(),
            candidates=cands.points,
            scores=scores,
            decision=decision,
            opponent_futures=opp_f,
            names=cands.modes.names,
            feasible=cands.speed.feasible,
            planner=self.name,
            mode=m,
            speed_limit=cap,
            compute_ms=ms,
            futures_ms=fut_ms,
            context=ctx,
        )

    def _only(self, mode: Mode) -> npt.NDArray[np.intp] | None:
        return None

    def _v_ref_terminal(self, s_terminal: FloatArray) -> FloatArray:
        return self.reference.v(s_terminal)

    def _evaluate(self, w: WorldState, c: CandidateSet) -> tuple[Scores, FloatArray, float]:
        if self.futures_fn is None:
            raise RuntimeError("the world_model planner needs a futures_fn")
        t = time.perf_counter()
        f = self.futures_fn(w, c.rollout_request(), c.dt)
        fut_ms = (time.perf_counter() - t) * 1e3
        self._future_ids = np.asarray(f.opponent_ids, dtype=np.int64)
        v_ref = self._v_ref_terminal(f.ego_frenet[:, -1, 0])
        raw = score_futures(
            f, self.track, v_ref, kappa_path=c.points[..., 6], settings=self.settings.scores
        )
        sc = self._select(raw, c)
        opp = (
            f.opponents[sc.selected, :, :, :2]
            if f.opponents.shape[1]
            else np.zeros((0, f.H + 1, 2))
        )
        return sc, np.asarray(opp, dtype=np.float64), fut_ms

    def _select(self, raw: Scores, c: CandidateSet) -> Scores:
        """argmax S, near-ties to the candidate closest to τ_ref: |Δl mode| [m] plus the
        speed factor's distance from 1 (so at equal scores the decision's own path wins)."""
        m = c.modes
        deviation = np.abs(m.lateral_mode) + np.abs(m.speed_factor - 1.0)
        return select(
            raw,
            _brake_rows(c),
            hold_brake=m.brake_index,
            deviation=deviation,
            tie_tol=self.settings.scores.tie_tol,
            impact_tie=self.settings.scores.impact_tie,
        )


class NoWorldModelPlanner(Planner):
    """S10.1: the same candidates, S_current = S_field + S_speed on the present state."""

    name = "no_world_model"

    def _evaluate(self, w: WorldState, c: CandidateSet) -> tuple[Scores, FloatArray, float]:
        s_end = c.s_unwrapped[:, -1]
        raw = score_current(
            c.points,
            np.asarray(w.opponents, dtype=np.float64),
            self.track,
            self.reference.v(s_end),
            s0=float(w.ego_frenet[0]),
            feasible=c.speed.feasible,
            field=self.settings.field,
            settings=self.settings.scores,
        )
        return self._select(raw, c), np.zeros((0, c.H + 1, 2)), 0.0


class RulePlanner(Planner):
    """S8.4: the state machine's τ_ref (the hold path at speed factor 1) under E_t."""

    name = "rule"

    def _only(self, mode: Mode) -> npt.NDArray[np.intp] | None:
        # the hold path and its braking twin (indices fixed by the manifold's layout)
        st = self.settings.candidates
        n_rows = len(st.speed_factors) + int(st.brake_row)
        i_one = int(np.argmin(np.abs(np.asarray(st.speed_factors) - 1.0)))
        keep = [i_one] + ([n_rows - 1] if st.brake_row else [])
        return np.asarray(keep, dtype=np.intp)

    def _evaluate(self, w: WorldState, c: CandidateSet) -> tuple[Scores, FloatArray, float]:
        sc = _unscored(c.K, c.modes.hold_index, "")
        return sc, np.zeros((0, c.H + 1, 2)), 0.0


def _brake_rows(c: CandidateSet) -> npt.NDArray[np.intp]:
    return np.nonzero(c.modes.speed_factor == 0.0)[0]


def _unscored(K: int, selected: int, reason: str) -> Scores:
    z = np.zeros(K)
    return Scores(
        score=z,
        s_safety=z,
        s_speed=z,
        s_violation=z,
        rho_track=z,
        rho_opponent=z,
        eta_lim_max=np.full(K, np.nan),
        rejected=np.zeros(K, dtype=bool),
        reasons=tuple([""] * K),
        selected=max(selected, 0),
        fallback=False,
        fallback_reason=reason,
    )


@dataclass(frozen=True)
class Variant:
    """A planner variant: the evaluation (the class) and the decision policy it runs."""

    cls: type[Planner]
    decision: str  # DECISION_POLICIES name
    description: str

    @property
    def world_model(self) -> bool:
        """Whether it asks the world model for futures."""
        return self.cls is Planner


#: planner variants by name (S8.4, S10.1)
PLANNERS: dict[str, Variant] = {
    "world_model": Variant(
        Planner, "learned", "world-model scoring around the learned decision (ours)"
    ),
    "world_model_rule": Variant(
        Planner, "rule", "world-model scoring around the rule state machine's decision"
    ),
    "no_world_model": Variant(
        NoWorldModelPlanner, "rule", "the S10.1 ablation: the candidates on the present state"
    ),
    "rule": Variant(RulePlanner, "rule", "the rule state machine's own trajectory"),
    "bc": Variant(RulePlanner, "bc", "behaviour-cloned decision, its own trajectory"),
    "sac": Variant(RulePlanner, "sac", "model-free SAC decision, its own trajectory"),
}


def make_planner(
    name: str,
    track: Track,
    reference: ReferenceLine,
    *,
    futures_fn: FuturesFn | None = None,
    settings: PlannerSettings | None = None,
) -> Planner:
    """The planner variant called ``name``; ValueError listing the known names otherwise.
    The variant sets the decision policy of ``settings``."""
    try:
        v = PLANNERS[name]
    except KeyError:
        known = ", ".join(sorted(PLANNERS))
        raise ValueError(f"unknown planner {name!r}; known: {known}") from None
    if v.world_model and futures_fn is None:
        raise ValueError(f"the {name} planner needs a futures_fn")
    st = replace(settings or PlannerSettings(), decision=v.decision)
    p = v.cls(track, reference, futures_fn=futures_fn, settings=st)
    p.name = name
    return p
