"""The learned decision layer in the loop (S5.1, S7.1, S7.4): the deployed policy, the
exploring behaviour that records D_real, and the reward and transitions D is made of.

* :class:`LearnedDecisionPolicy` (``"learned"`` in ``DECISION_POLICIES``): ξ_d =
  decision_from_action(tanh μ(s_t)), the trained actor's mean on the policy state s_t
  (deterministic at deployment, S5.1), loaded from a ``models/policy/NAME.npz`` file.
* :class:`ExploringPolicy`: the behaviour that collects D_real: a base policy's action a^e
  (the rule state machine's, the demonstration of the BC term) plus Gaussian noise of scale σ
  in action space, drawn anew every ``hold_cycles`` and held in between (exploration at the
  time scale of a decision, not of the 10 Hz cycle).
* :func:`episode_transitions`: one recorded episode, cycle by cycle (:class:`Cycle`), as
  transitions (s_t, a_t, R_t, s_t+n, done) over n = ``macro_cycles`` planner cycles (1 s):

  R_t = Δs_ego / d₀                                  progress [d₀ = ``progress_m``]
      + w_rel Σ_j (Δs_ego − Δs_j) / d₀               relative to each opponent within range
      + r_pass (overtakes − overtaken)                completed overtakes, taken back
      − λ_η mean (η_lim,max − 1)_+                    predicted limit use of τ* over 1 s
      + r_incident                                    the episode ended in a collision, a
                                                      boundary violation or instability

  and done = 1 on the transitions that reach an incident (the scenario's 20 s limit is a
  truncation: those bootstrap). Weights in :class:`RewardSettings`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from racing.geometry import wrap_progress
from racing.planning.decision import (
    DECISION_POLICIES,
    Decision,
    DecisionContext,
    DecisionPolicy,
    ReferenceLine,
)
from racing.planning.policy import MeanActor, Transitions
from racing.planning.policy_state import (
    STATE_DIM,
    STATE_FORMAT,
    PolicyStateSettings,
    action_from_decision,
    decision_from_action,
    policy_state,
)
from racing.track import Track
from racing.vehicle.envelope import Envelope
from racing.world_model.rollout import WorldState

__all__ = [
    "POLICY_DIR",
    "POLICY_FILES",
    "Cycle",
    "ExploringPolicy",
    "LearnedDecisionPolicy",
    "RewardSettings",
    "episode_transitions",
    "load_actor",
    "policy_version",
    "save_actor",
]

FloatArray = npt.NDArray[np.float64]

#: the shipped policies: ``NAME.npz`` (the actor) and ``metadata.json`` (one entry per NAME)
POLICY_DIR = Path(__file__).resolve().parents[2] / "models" / "policy"


def save_actor(folder: Path, name: str, actor: MeanActor, meta: dict[str, Any]) -> Path:
    """Write ``folder/NAME.npz`` and merge ``meta`` (plus the state format) into
    ``folder/metadata.json`` under NAME; returns the weights' path."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.npz"
    arrays: dict[str, Any] = dict(actor.arrays())
    np.savez(path, **arrays)
    index = folder / "metadata.json"
    all_meta = json.loads(index.read_text()) if index.exists() else {}
    all_meta[name] = {"state_format": STATE_FORMAT, "state_dim": STATE_DIM, **meta}
    index.write_text(json.dumps(all_meta, indent=2, sort_keys=True) + "\n")
    return path


def load_actor(name: str, folder: Path | str | None = None) -> MeanActor:
    """The actor ``NAME`` of a policy folder (the shipped one by default); clear errors for
    a missing file or a state format this code does not produce."""
    root = Path(folder) if folder else POLICY_DIR
    path = root / f"{name}.npz"
    if not path.exists():
        raise FileNotFoundError(
            f"{path}: no trained policy {name!r} (train it with `limitrace train policy`)"
        )
    index = root / "metadata.json"
    meta = json.loads(index.read_text()).get(name, {}) if index.exists() else {}
    fmt = meta.get("state_format", STATE_FORMAT)
    if fmt != STATE_FORMAT:
        raise ValueError(f"{path} was trained on states {fmt!r}, this code makes {STATE_FORMAT!r}")
    with np.load(path) as z:
        actor = MeanActor.from_arrays({k: z[k] for k in z.files})
    if actor.state_dim != STATE_DIM:
        raise ValueError(f"{path} takes {actor.state_dim} state entries, not {STATE_DIM}")
    return actor


class LearnedDecisionPolicy:
    """π at deployment: ξ_d from the actor's mean on s_t (module docstring).

    Args:
        track, reference: the circuit and its racing line.
        actor: the trained actor (default: ``load_actor(name)``).
        name: which shipped policy to load when no actor is given.
        explore: draw a ~ π(·|s_t) instead of the mean, held ``hold_cycles`` calls (online
            SAC's data collection); ``last`` holds (mean, executed action) of the last call.
    """

    def __init__(
        self,
        track: Track,
        reference: ReferenceLine,
        actor: MeanActor | None = None,
        *,
        name: str = "world_model",
        settings: PolicyStateSettings | None = None,
        explore: bool = False,
        seed: int = 0,
        hold_cycles: int = 10,
    ) -> None:
        from racing.world_model.bundle import agent_envelope

        self.track = track
        self.ref = reference
        self.actor = actor if actor is not None else load_actor(name)
        self.settings = settings or PolicyStateSettings()
        self._e0 = agent_envelope()  # until the planner hands it E_t
        self.explore, self.hold_cycles = explore, max(1, hold_cycles)
        self._rng = np.random.default_rng(seed)
        self._calls = 0
        self._held = np.zeros(2)
        self.last: tuple[FloatArray, FloatArray] = (np.zeros(2), np.zeros(2))

    def reset(self) -> None:
        """A new episode: a fresh exploration draw (the deployed mean keeps no state)."""
        self._calls = 0

    def decide(self, w: WorldState, context: DecisionContext | None = None) -> Decision:
        ctx = context or DecisionContext()
        s = policy_state(
            w,
            self.track,
            self.ref,
            ctx.envelope or self._e0,
            intention=ctx.intention,
            settings=self.settings,
        )
        mean = self.actor(s[None])[0]
        a = mean
        if self.explore:
            if self._calls % self.hold_cycles == 0:
                self._held = self.actor.sample(s[None], self._rng)[0]
            a = self._held
        self._calls += 1
        d = decision_from_action(a, w, self.track, self.ref, self.settings)
        self.last = (mean, action_from_decision(d, w, self.track, self.ref, self.settings))
        return d


def _learned(name: str) -> Any:
    def factory(track: Track, reference: ReferenceLine) -> DecisionPolicy:
        return LearnedDecisionPolicy(track, reference, name=name)

    return factory


#: decision policy → the shipped policy file it runs: "learned" (SAC + CQL + BC, ours), the
#: BC and the online-SAC baselines
POLICY_FILES = {"learned": "world_model", "bc": "bc", "sac": "sac"}
DECISION_POLICIES.update({d: _learned(f) for d, f in POLICY_FILES.items()})


def policy_version(decision: str, folder: Path | str | None = None) -> str:
    """A short content hash of the weights a learned decision policy runs ('' for a policy
    with no weights, such as "rule", or weights not trained yet): results of one set of
    weights are kept apart from another's."""
    if decision not in POLICY_FILES:
        return ""
    path = (Path(folder) if folder else POLICY_DIR) / f"{POLICY_FILES[decision]}.npz"
    if not path.exists():
        return ""
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()[:8]


@dataclass
class ExploringPolicy:
    """The D_real behaviour (module docstring); ``last`` holds (a^e, a) of the last call, a
    the action ξ_d executes (after l_d is clipped into the track), ``noise`` the draw held."""

    base: DecisionPolicy
    track: Track
    reference: ReferenceLine
    sigma: float = 0.0  # [-] noise scale in action units (a ∈ [−1, 1]²)
    seed: int = 0
    hold_cycles: int = 10  # [-] calls a noise draw is held
    settings: PolicyStateSettings = field(default_factory=PolicyStateSettings)

    def __post_init__(self) -> None:
        if self.sigma < 0.0 or self.hold_cycles < 1:
            raise ValueError("ExploringPolicy needs sigma >= 0 and hold_cycles >= 1")
        self._rng = np.random.default_rng(self.seed)
        self.noise = np.zeros(2)
        self._calls = 0
        self.last: tuple[FloatArray, FloatArray] = (np.zeros(2), np.zeros(2))

    def reset(self) -> None:
        self.base.reset()
        self._calls = 0

    def decide(self, w: WorldState, context: DecisionContext | None = None) -> Decision:
        d = self.base.decide(w, context)
        a_e = action_from_decision(d, w, self.track, self.reference, self.settings)
        if self._calls % self.hold_cycles == 0:
            self.noise = self._rng.normal(0.0, self.sigma, 2) if self.sigma > 0 else np.zeros(2)
        self._calls += 1
        if self.sigma == 0.0:
            self.last = (a_e, a_e)
            return d  # the base's own decision, exactly (on-line targets included)
        a = np.clip(a_e + self.noise, -1.0, 1.0)
        d = decision_from_action(a, w, self.track, self.reference, self.settings)
        self.last = (a_e, action_from_decision(d, w, self.track, self.reference, self.settings))
        return d


@dataclass(frozen=True)
class RewardSettings:
    """The reward's weights (module docstring; engineering choices, S7.4 names the terms)."""

    progress_m: float = 50.0  # [m] d₀: 1 s at 50 m/s earns 1
    relative_weight: float = 0.5  # [-] w_rel
    relative_range_m: float = 60.0  # [m] opponents this close (either side) count
    overtake: float = 1.0  # [-] r_pass per completed overtake (and − per one suffered)
    pass_range_m: float = 40.0  # [m] a sign change of Δs closer than this is a pass
    eta_weight: float = 2.0  # [-] λ_η
    incident: float = -10.0  # [-] r_incident
    macro_cycles: int = 10  # [-] n: planner cycles per transition (1 s at 10 Hz)

    def __post_init__(self) -> None:
        if self.progress_m <= 0.0 or self.macro_cycles < 1:
            raise ValueError("RewardSettings needs progress_m > 0 and macro_cycles >= 1")


@dataclass(frozen=True)
class Cycle:
    """One planner cycle of a recorded episode."""

    state: FloatArray  # (STATE_DIM,) s_t
    action: FloatArray  # (2,) a_t that went into f_tran
    expert: FloatArray  # (2,) a^e, the demonstration
    s: float  # [m] the ego's centerline s (wrapped)
    opponent_ids: npt.NDArray[np.int64]  # (J,)
    opponent_s: FloatArray  # (J,) [m] wrapped
    eta_max: float  # [-] η_lim,max of τ*'s predicted future (0 when not predicted)


def _rel(c: Cycle, L: float) -> dict[int, float]:
    d = wrap_progress(c.opponent_s - c.s, L)
    return {int(i): float(v) for i, v in zip(c.opponent_ids, np.atleast_1d(d), strict=True)}


def macro_reward(
    window: list[Cycle], end: Cycle, L: float, st: RewardSettings
) -> tuple[float, dict[str, float]]:
    """R over cycles ``window`` (the first is t) up to ``end`` (t + n); the parts."""
    c0 = window[0]
    ds_ego = float(wrap_progress(end.s - c0.s, L))
    rel0, rel1 = _rel(c0, L), _rel(end, L)
    gain, passes = 0.0, 0.0
    for j, d0 in rel0.items():
        if j not in rel1:
            continue
        d1 = rel1[j]
        if min(abs(d0), abs(d1)) < st.relative_range_m:
            gain += d0 - d1  # Δs_ego − Δs_j
        if max(abs(d0), abs(d1)) < st.pass_range_m:
            passes += float(d0 > 0.0 >= d1) - float(d0 < 0.0 <= d1)
    eta = float(np.mean([max(c.eta_max - 1.0, 0.0) for c in window]))
    parts = {
        "progress": ds_ego / st.progress_m,
        "relative": st.relative_weight * gain / st.progress_m,
        "passes": st.overtake * passes,
        "eta": -st.eta_weight * eta,
    }
    return float(sum(parts.values())), parts


def episode_transitions(
    cycles: list[Cycle], incident: bool, L: float, settings: RewardSettings | None = None
) -> Transitions:
    """One episode's transitions (module docstring): one per cycle t with t + n inside the
    episode, the last ones shortened to end at its final cycle. done = 1 only where that end
    is an incident: the scenario's time limit truncates, it is no terminal state."""
    st = settings or RewardSettings()
    n, T = st.macro_cycles, len(cycles)
    if T < 2:
        raise ValueError(f"an episode needs 2 or more cycles, got {T}")
    s, a, a_e, r, s2, done = [], [], [], [], [], []
    for t in range(T - 1):
        k = min(t + n, T - 1)
        R, _ = macro_reward(cycles[t:k], cycles[k], L, st)
        last = k == T - 1
        if last and incident:
            R += st.incident
        s.append(cycles[t].state)
        a.append(cycles[t].action)
        a_e.append(cycles[t].expert)
        r.append(R)
        s2.append(cycles[k].state)
        done.append(1.0 if last and incident else 0.0)
    return Transitions(
        s=np.asarray(s),
        a=np.clip(np.asarray(a), -1.0, 1.0),
        r=np.asarray(r),
        s_next=np.asarray(s2),
        done=np.asarray(done),
        a_expert=np.clip(np.asarray(a_e), -1.0, 1.0),
    )


def cycle_of(
    w: WorldState,
    track: Track,
    reference: ReferenceLine,
    envelope: Envelope,
    intention: FloatArray | None,
    action: FloatArray,
    expert: FloatArray,
    eta_max: float,
) -> Cycle:
    """The :class:`Cycle` of one planner call."""
    opp = np.asarray(w.opponents, dtype=np.float64).reshape(-1, 4)
    return Cycle(
        state=policy_state(w, track, reference, envelope, intention=intention),
        action=np.asarray(action, dtype=np.float64),
        expert=np.asarray(expert, dtype=np.float64),
        s=float(w.ego_frenet[0]),
        opponent_ids=np.asarray(w.ids, dtype=np.int64).reshape(-1),
        opponent_s=opp[:, 0].copy(),
        eta_max=float(eta_max) if np.isfinite(eta_max) else 0.0,
    )
