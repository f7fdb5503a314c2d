"""The decision command ξ_d and the transition model f_tran (S5.1).

* :class:`ReferenceLine`: the racing line and its speed profile v_ref(s; E0) (S5.5) as
  functions of the *centerline* arc length s (the line's own points carry ``s_center``).
* Decision policies ``w_t → ξ_d = [v_d, l_d]`` (eq. supp_decision_command), chosen by name
  from :data:`DECISION_POLICIES` (:func:`make_decision_policy`). ``"rule"`` is the
  state-machine competition stack of the baselines (S8.4): follow, overtake left / right,
  defend and race the line, with speed adjustment from the relative opponent positions and
  the track context, and hysteresis between calls. The learned policy plugs in by name.
* :func:`transition`: τ_ref = f_tran(x_t, ξ_d, H) (eq. supp_ref_traj): from the ego's (s, l,
  v) a smooth (quintic) blend of l to l_d and of v to v_d, on the racing line as the base
  reference.

Frenet conventions per docs/conventions.md: s along the centerline [m], l positive left [m].
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
import numpy.typing as npt

from racing.geometry import wrap_angle
from racing.planning.raceline import RacingLine
from racing.track import Track
from racing.vehicle.envelope import Envelope
from racing.world_model.rollout import WorldState

__all__ = [
    "DECISION_POLICIES",
    "Decision",
    "DecisionContext",
    "DecisionPolicy",
    "Reference",
    "ReferenceLine",
    "RuleDecisionPolicy",
    "RuleDecisionSettings",
    "TransitionSettings",
    "YieldSettings",
    "make_decision_policy",
    "quintic_step",
    "soft_clip",
    "transition",
    "with_speed_cap",
    "yield_lane",
]

FloatArray = npt.NDArray[np.float64]

RACE, FOLLOW, OVERTAKE_LEFT, OVERTAKE_RIGHT, DEFEND = (
    "race",
    "follow",
    "overtake_left",
    "overtake_right",
    "defend",
)


def quintic_step(sigma: npt.ArrayLike) -> FloatArray:
    """b(σ) = 10σ³ − 15σ⁴ + 6σ⁵ on σ clipped to [0, 1]: 0 → 1 with zero slope and curvature
    at both ends (the smooth transition of f_tran and of the delta modes)."""
    x = np.clip(np.asarray(sigma, dtype=np.float64), 0.0, 1.0)
    return np.asarray(x * x * x * (10.0 + x * (-15.0 + 6.0 * x)), dtype=np.float64)


def soft_clip(x: npt.ArrayLike, lo: npt.ArrayLike, hi: npt.ArrayLike, k: float) -> FloatArray:
    """A smooth clip of x into (lo, hi) (softplus corners of width k [m]); never outside,
    ≈ x more than a few k inside. Smooth, so clipped paths keep a finite curvature."""
    xa = np.asarray(x, dtype=np.float64)
    hi_a, lo_a = np.asarray(hi, dtype=np.float64), np.asarray(lo, dtype=np.float64)
    y = hi_a - k * np.logaddexp(0.0, (hi_a - xa) / k)  # smooth min(x, hi)
    y = lo_a + k * np.logaddexp(0.0, (y - lo_a) / k)  # smooth max(·, lo)
    return np.asarray(np.clip(y, lo_a, hi_a), dtype=np.float64)


# --------------------------------------------------------------------------- the racing line
class ReferenceLine:
    """The racing line's lateral offset l_line(s) and speed v_ref(s; E0) at centerline s.

    Args:
        line: the racing line (``racing_line(track, E0)``); its speed profile is v_ref(s; E0)
            of eq. supp_score_speed.
        track: the circuit the line was made for (widths, curvature, L).
    """

    def __init__(self, line: RacingLine, track: Track) -> None:
        if abs(line.track_length - track.L) > 1e-6 * track.L:
            raise ValueError(
                f"racing line of a {line.track_length:.1f} m track for a {track.L:.1f} m track"
            )
        self.line = line
        self.track = track
        self.L = float(track.L)
        order = np.argsort(line.s_center, kind="stable")
        self._s = np.asarray(line.s_center[order], dtype=np.float64)
        self._l = np.asarray(line.l[order], dtype=np.float64)
        self._v = np.asarray(line.v[order], dtype=np.float64)

    def l(self, s: npt.ArrayLike) -> FloatArray:  # noqa: E743
        """l_line(s) [m] at centerline arc length s [m] (any shape, wrapped mod L)."""
        return np.asarray(
            np.interp(np.asarray(s, dtype=np.float64), self._s, self._l, period=self.L),
            dtype=np.float64,
        )

    def v(self, s: npt.ArrayLike) -> FloatArray:
        """v_ref(s; E0) [m/s] at centerline arc length s [m] (any shape, wrapped mod L)."""
        return np.asarray(
            np.interp(np.asarray(s, dtype=np.float64), self._s, self._v, period=self.L),
            dtype=np.float64,
        )


# --------------------------------------------------------------------------- ξ_d
@dataclass(frozen=True)
class Decision:
    """ξ_d = [v_d, l_d] (eq. supp_decision_command) and the intention behind it.

    ``l_d`` [m] is a lateral position; with ``on_line`` the target is the racing line itself
    (``l_d`` is then its value at the ego's s, for display). ``v_d`` [m/s] caps the line's
    speed profile: the reference speed is min(v_d, v_ref(s; E0)), so ``v_d = inf`` races.
    """

    v_d: float  # [m/s] target speed (cap of the line's profile)
    l_d: float  # [m] target lateral position
    mode: str = RACE  # race | follow | overtake_left | overtake_right | defend | learned
    on_line: bool = False  # the lateral target is l_line(s), not the constant l_d
    target_id: int = -1  # the opponent the mode refers to, -1 none

    @property
    def xi(self) -> FloatArray:
        """ξ_d as a (2,) array [v_d, l_d] (v_d = inf reported as is)."""
        return np.array([self.v_d, self.l_d], dtype=np.float64)


@dataclass(frozen=True)
class DecisionContext:
    """What the planner knows beyond w_t when it asks for ξ_d: E_t and the world model's
    intention ι (J, 2) [m] of each opponent of w_t (``policy_state.intentions``)."""

    envelope: Envelope | None = None
    intention: FloatArray | None = None


class DecisionPolicy(Protocol):
    """What the planner needs of a decision policy (S5.1): w_t → ξ_d, possibly stateful."""

    def decide(self, w: WorldState, context: DecisionContext | None = None) -> Decision:
        """ξ_d for the world state w_t."""
        ...

    def reset(self) -> None:
        """Forget the state kept between calls (a new episode)."""
        ...


@dataclass(frozen=True)
class RuleDecisionSettings:
    """Thresholds of the rule-based competition state machine (S8.4; engineering choices)."""

    w_car: float = 1.9  # [m] car width (ego and opponents)
    l_car: float = 5.0  # [m] car length (ego and opponents)
    edge_margin: float = 0.5  # [m] room kept to a track edge beyond the half width
    range_ahead_m: float = 80.0  # [m] a car ahead closer than this is considered
    range_behind_m: float = 25.0  # [m] a car behind closer than this is considered
    closing_min_mps: float = 0.5  # [m/s] ego faster than the car ahead by this: "slower car"
    slower_margin_mps: float = 2.0  # [m/s] or the car ahead this much under v_ref(s; E0)
    defend_closing_mps: float = 1.0  # [m/s] a car behind faster than the ego by this attacks
    lateral_clearance: float = 1.2  # [m] side gap kept to a car being passed (body to body)
    room_enter_m: float = 0.3  # [m] spare lateral room needed to start an overtake
    room_exit_m: float = -0.4  # [m] an overtake under way is kept while room ≥ this
    side_switch_m: float = 1.5  # [m] the other side must have this much more room to switch
    inside_bonus_m: float = 0.5  # [m] extra room credited to the inside of the next corner
    corner_lookahead_m: float = 150.0  # [m] track context: ∫κ ds over this, ahead of the car
    window_m: float = 30.0  # [m] the side must be free over this much track past the car
    gap_min_m: float = 10.0  # [m] following gap at low speed
    time_gap_s: float = 0.5  # [s] following gap per speed: gap = max(gap_min, v t_gap)
    k_gap: float = 0.5  # [1/s] speed correction per metre of gap error when following
    defend_shift_max: float = 3.0  # [m] largest move from the racing line to cover a side
    v_max: float = 90.0  # [m/s] "race" target (the line's profile then sets the speed)
    dwell_calls: int = 3  # [-] calls a mode is held before an ordinary switch (hysteresis)

    def __post_init__(self) -> None:
        for name in ("w_car", "l_car", "range_ahead_m", "range_behind_m", "gap_min_m", "v_max"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"RuleDecisionSettings.{name} must be > 0")
        if self.room_exit_m > self.room_enter_m:
            raise ValueError("RuleDecisionSettings: need room_exit_m <= room_enter_m")
        if self.dwell_calls < 0:
            raise ValueError("RuleDecisionSettings.dwell_calls must be >= 0")


@dataclass
class _RuleState:
    mode: str = RACE
    target_id: int = -1
    calls_in_mode: int = 0
    defend_l: float = 0.0


class RuleDecisionPolicy:
    """The state-machine planner of the competition stack (S8.4).

    Per call, from the opponents' Frenet states relative to the ego (wrapped Δs):

    * a *slower car ahead* within ``range_ahead_m`` (ego closing on it, or it runs under the
      racing line's speed): **overtake** on the side with more room next to it (each side's
      room = the lateral space between the car's body plus ``lateral_clearance`` and the
      track edge less half a car and ``edge_margin``, over ``window_m`` of track, blocked by
      any other car in that lane; the inside of the next corner gets ``inside_bonus_m``);
      no side with ``room_enter_m``: **follow** (v_d = v_opp + k_gap (gap − gap_des), l_d
      behind it);
    * else a *faster car close behind* (within ``range_behind_m``, closing faster than
      ``defend_closing_mps``): **defend** — move (once, at most ``defend_shift_max`` from the
      line) onto the attacker's side, at racing speed;
    * else **race** the line.

    Hysteresis: an overtake keeps its side while that side's room ≥ ``room_exit_m`` and
    switches side only for ``side_switch_m`` more room; any mode is held ``dwell_calls``
    calls unless a car closes in; the defended position is kept while the attacker remains.
    """

    def __init__(
        self, track: Track, reference: ReferenceLine, settings: RuleDecisionSettings | None = None
    ) -> None:
        self.track = track
        self.ref = reference
        self.settings = settings or RuleDecisionSettings()
        self._state = _RuleState()

    @property
    def mode(self) -> str:
        return self._state.mode

    def reset(self) -> None:
        self._state = _RuleState()

    # ---- helpers --------------------------------------------------------------------------
    def _bounds(self, s: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Lateral range (lo, hi) [m] of the car's centre at s: edges less w/2 + margin."""
        q = self.track.interp(s)
        half = 0.5 * self.settings.w_car + self.settings.edge_margin
        return -q.w_right + half, q.w_left - half

    def _side_room(
        self, j: int, ds: FloatArray, opp: FloatArray, s0: float
    ) -> tuple[float, float, float, float]:
        """(room_left, room_right, l_left, l_right) [m] beside opponent j."""
        st = self.settings
        s_j, l_j = float(opp[j, 0]), float(opp[j, 1])
        s_win = s_j + np.linspace(-0.5 * st.l_car, st.window_m, 7)
        lo, hi = self._bounds(s_win)
        lo_w, hi_w = float(np.max(lo)), float(np.min(hi))
        pitch = st.w_car + st.lateral_clearance  # centre-to-centre when side by side
        l_left, l_right = l_j + pitch, l_j - pitch
        room_left, room_right = hi_w - l_left, l_right - lo_w
        # another car in that lane, near the one being passed, blocks the side
        for k in range(opp.shape[0]):
            if k == j or not (-st.l_car < ds[k] - ds[j] < st.window_m):
                continue
            if abs(opp[k, 1] - l_left) < pitch:
                room_left = min(room_left, -1.0)
            if abs(opp[k, 1] - l_right) < pitch:
                room_right = min(room_right, -1.0)
        # track context: the inside of the next corner
        s_ahead = s0 + np.linspace(0.0, st.corner_lookahead_m, 16)
        turn = float(np.mean(self.track.interp(s_ahead).kappa))
        if turn > 1e-3:
            room_left += st.inside_bonus_m
        elif turn < -1e-3:
            room_right += st.inside_bonus_m
        return room_left, room_right, min(l_left, hi_w), max(l_right, lo_w)

    def _switch(self, mode: str, target: int) -> None:
        if mode != self._state.mode or target != self._state.target_id:
            self._state.mode, self._state.target_id, self._state.calls_in_mode = mode, target, 0
        else:
            self._state.calls_in_mode += 1

    # ---- the state machine ----------------------------------------------------------------
    def decide(self, w: WorldState, context: DecisionContext | None = None) -> Decision:
        """ξ_d for w_t (see the class docstring; the context is not used)."""
        st, state = self.settings, self._state
        s0, l0 = float(w.ego_frenet[0]), float(w.ego_frenet[1])
        v0 = float(w.x[3])
        opp = np.asarray(w.opponents, dtype=np.float64).reshape(-1, 4)
        ids = np.asarray(w.ids, dtype=np.int64).reshape(-1)
        ds = np.asarray(self.track.delta_s(opp[:, 0], s0), dtype=np.float64).reshape(-1)
        l_line0 = float(self.ref.l(s0))

        # the car ahead: nearest in range that is slower (or the one already being handled)
        ahead = [
            j
            for j in range(opp.shape[0])
            if 0.0 < ds[j] < st.range_ahead_m and abs(opp[j, 1] - l0) < 3.0 * st.w_car + 6.0
        ]
        target = -1
        for j in sorted(ahead, key=lambda j: ds[j]):
            slower = (v0 - opp[j, 2] > st.closing_min_mps) or (
                float(self.ref.v(opp[j, 0])) - opp[j, 2] > st.slower_margin_mps
            )
            if slower or ids[j] == state.target_id:
                target = j
                break
        held = state.calls_in_mode < st.dwell_calls

        if target >= 0:
            j = target
            tid = int(ids[j])
            room_l, room_r, l_left, l_right = self._side_room(j, ds, opp, s0)
            mode = state.mode if state.target_id == tid else RACE
            if mode == OVERTAKE_LEFT and room_l >= st.room_exit_m:
                if room_r > room_l + st.side_switch_m and room_r >= st.room_enter_m and not held:
                    mode = OVERTAKE_RIGHT
            elif mode == OVERTAKE_RIGHT and room_r >= st.room_exit_m:
                if room_l > room_r + st.side_switch_m and room_l >= st.room_enter_m and not held:
                    mode = OVERTAKE_LEFT
            elif max(room_l, room_r) >= st.room_enter_m:
                mode = OVERTAKE_LEFT if room_l >= room_r else OVERTAKE_RIGHT
            else:
                mode = FOLLOW
            self._switch(mode, tid)
            if mode == FOLLOW:
                gap_des = max(st.gap_min_m, v0 * st.time_gap_s)
                gap = float(ds[j]) - st.l_car
                v_d = max(0.0, float(opp[j, 2]) + st.k_gap * (gap - gap_des))
                return Decision(v_d=v_d, l_d=float(opp[j, 1]), mode=FOLLOW, target_id=tid)
            l_d = l_left if mode == OVERTAKE_LEFT else l_right
            return Decision(v_d=st.v_max, l_d=float(l_d), mode=mode, target_id=tid)

        # a faster car close behind
        behind = [
            j
            for j in range(opp.shape[0])
            if -st.range_behind_m < ds[j] < 0.0
            and (opp[j, 2] - v0 > st.defend_closing_mps or ids[j] == state.target_id)
        ]
        if behind:
            j = max(behind, key=lambda j: ds[j])
            tid = int(ids[j])
            if not (state.mode == DEFEND and state.target_id == tid):
                lo, hi = self._bounds(s0)
                shift = float(
                    np.clip(opp[j, 1] - l_line0, -st.defend_shift_max, st.defend_shift_max)
                )
                state.defend_l = float(np.clip(l_line0 + shift, lo, hi))
            self._switch(DEFEND, tid)
            return Decision(v_d=st.v_max, l_d=state.defend_l, mode=DEFEND, target_id=tid)

        self._switch(RACE, -1)
        return Decision(v_d=st.v_max, l_d=l_line0, mode=RACE, on_line=True)


#: decision policies by name: ``factory(track, reference) -> DecisionPolicy``
DECISION_POLICIES: dict[str, Callable[[Track, ReferenceLine], DecisionPolicy]] = {
    "rule": RuleDecisionPolicy,
}


def make_decision_policy(name: str, track: Track, reference: ReferenceLine) -> DecisionPolicy:
    """The decision policy called ``name``; ValueError listing the known names otherwise."""
    try:
        factory = DECISION_POLICIES[name]
    except KeyError:
        known = ", ".join(sorted(DECISION_POLICIES))
        raise ValueError(f"unknown decision policy {name!r}; known: {known}") from None
    return factory(track, reference)


# --------------------------------------------------------------------------- f_tran
@dataclass(frozen=True)
class TransitionSettings:
    """f_tran of eq. supp_ref_traj: horizon and the blend times (engineering choices)."""

    H: int = 30  # [steps] horizon H (3 s of 0.1 s)
    dt: float = 0.1  # [s] step
    T_l: float = 2.0  # [s] time to reach l_d (at the current speed)
    D_l_min: float = 20.0  # [m] shortest lateral transition distance
    T_v: float = 1.5  # [s] time to reach v_d
    v_max: float = 90.0  # [m/s] speed cap of the reference
    v_min_progress: float = 0.5  # [m/s] speed used for the transition distance at standstill
    fixed_point_iterations: int = 3  # [-] passes of the s(t) integration
    slope_max: float = 0.1  # [-] largest initial dl/ds mismatch carried into τ_ref
    slope_deadband: float = 0.02  # [-] smaller mismatches (heading noise) are ignored
    w_car: float = 1.9  # [m] car width
    edge_margin: float = 0.5  # [m] room to the edges beyond half the car width

    def __post_init__(self) -> None:
        if self.H < 1:
            raise ValueError("TransitionSettings.H must be >= 1")
        for name in ("dt", "T_l", "D_l_min", "T_v", "v_max", "w_car"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"TransitionSettings.{name} must be > 0")


@dataclass(frozen=True)
class Reference:
    """τ_t^ref (eq. supp_ref_traj): the decision branch, in time and in space.

    Time samples (H+1,) at t = 0, dt, ..., H dt: ``t``, ``s`` (unwrapped from the ego's s),
    ``l``, ``v``. Beyond them :meth:`l_at` / :meth:`v_at` continue the blend (the lateral
    one is a function of s; the speed, past the transition, is min(v_d, v_ref(s; E0))).
    """

    t: FloatArray  # (H+1,) [s]
    s: FloatArray  # (H+1,) [m], unwrapped, s[0] = the ego's s
    l: FloatArray  # (H+1,) [m]  # noqa: E741
    v: FloatArray  # (H+1,) [m/s]
    decision: Decision
    _l_fn: Callable[[FloatArray], FloatArray] = field(repr=False, compare=False)
    _v_fn: Callable[[FloatArray], FloatArray] = field(repr=False, compare=False)

    @property
    def H(self) -> int:
        return int(self.t.size - 1)

    def l_at(self, s: npt.ArrayLike) -> FloatArray:
        """l_ref [m] at unwrapped s [m] (any shape)."""
        return self._l_fn(np.asarray(s, dtype=np.float64))

    def v_at(self, s: npt.ArrayLike) -> FloatArray:
        """v_ref [m/s] of the reference at unwrapped s [m] (any shape)."""
        sa = np.asarray(s, dtype=np.float64)
        inside = np.interp(sa, self.s, self.v)
        return np.asarray(np.where(sa <= self.s[-1], inside, self._v_fn(sa)), dtype=np.float64)


def transition(
    w: WorldState,
    decision: Decision,
    track: Track,
    reference: ReferenceLine,
    settings: TransitionSettings | None = None,
) -> Reference:
    """τ_ref = f_tran(x_t, ξ_d, H) (eq. supp_ref_traj).

    Lateral: l(s) = l_tgt(s) + (e_0 + e_0' Δs)(1 − b(Δs / D_l)), Δs = s − s_0, with l_tgt the
    racing line (``on_line``) or the constant l_d, e_0 = l_0 − l_tgt(s_0) the current offset
    from it, e_0' its current slope dl/ds (from the heading relative to the track) so the
    path leaves in the car's direction, b the quintic step and D_l = max(v_0 T_l, D_l_min).
    Speed: v(t) = v_tgt(s(t)) + (v_0 − v_tgt(s_0))(1 − b(t / T_v)), v_tgt(s) =
    min(v_d, v_ref(s; E0), v_max); s integrates ds/dt = v / (1 − κ l). Clipped into the track
    less half a car and the margin (the racing line already is: it keeps the same room).
    """
    st = settings or TransitionSettings()
    x = np.asarray(w.x, dtype=np.float64)
    s0, l0 = float(w.ego_frenet[0]), float(w.ego_frenet[1])
    v0 = max(float(x[3]), 0.0)
    half = 0.5 * st.w_car + st.edge_margin

    def bounds(s: FloatArray) -> tuple[FloatArray, FloatArray]:
        q = track.interp(s)
        return -q.w_right + half, q.w_left - half

    if decision.on_line:

        def l_tgt(s: FloatArray) -> FloatArray:
            return reference.l(s)

    else:
        l_d = float(decision.l_d)

        def l_tgt(s: FloatArray) -> FloatArray:
            return np.full(np.shape(s), l_d)

    q0 = track.interp(s0)
    dpsi = wrap_angle(float(x[2]) - float(q0.psi))
    dpsi = max(-0.5, min(0.5, dpsi))
    slope0 = math.tan(dpsi) * (1.0 - float(q0.kappa) * l0)
    lt0 = float(l_tgt(np.array([s0]))[0])
    lt1 = float(l_tgt(np.array([s0 + 1.0]))[0])
    e0, de0 = l0 - lt0, slope0 - (lt1 - lt0)
    D_l = max(max(v0, st.v_min_progress) * st.T_l, st.D_l_min)
    de0 = 0.0 if abs(de0) < st.slope_deadband else max(-st.slope_max, min(st.slope_max, de0))

    def l_fn(s: FloatArray) -> FloatArray:
        d = np.maximum(s - s0, 0.0)
        raw = l_tgt(s) + (e0 + de0 * np.minimum(d, D_l)) * (1.0 - quintic_step(d / D_l))
        lo, hi = bounds(s)
        return np.asarray(np.clip(raw, lo, hi), dtype=np.float64)

    v_cap = min(float(decision.v_d), st.v_max)

    def v_fn(s: FloatArray) -> FloatArray:
        return np.minimum(reference.v(s), v_cap)

    H, dt = st.H, st.dt
    t = np.arange(H + 1, dtype=np.float64) * dt
    vt0 = float(v_fn(np.array([s0]))[0])
    dv0 = v0 - vt0
    fade = 1.0 - quintic_step(t / st.T_v)
    # s(t) by a fixed-point iteration over the whole horizon (v_tgt depends on s):
    # s_k+1 = s_k + ½ (v_k + v_k+1) dt, v_k = max(v_tgt(s_k) + (v_0 − v_tgt(s_0)) fade_k, 0)
    s = s0 + v0 * t
    for _ in range(st.fixed_point_iterations):
        v = np.maximum(v_fn(s) + dv0 * fade, 0.0)
        v[0] = v0
        s = s0 + np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)))
    v = np.maximum(v_fn(s) + dv0 * fade, 0.0)
    v[0] = v0
    l_samples = l_fn(s)
    # ds/dt = v / (1 − κ l): rescale the progress by the path's offset from the centerline
    kap = track.interp(s).kappa
    scale = 1.0 / np.clip(1.0 - kap * l_samples, 0.5, 2.0)
    s = s0 + np.concatenate(([0.0], np.cumsum(0.5 * (scale[1:] + scale[:-1]) * np.diff(s))))
    l_samples = l_fn(s)
    v = np.maximum(v_fn(s) + dv0 * fade, 0.0)
    v[0] = v0
    return Reference(
        t=t,
        s=s,
        l=l_samples,
        v=v,
        decision=decision,
        _l_fn=l_fn,
        _v_fn=v_fn,
    )


def with_speed_cap(decision: Decision, v_cap: float) -> Decision:
    """ξ_d with v_d ≤ v_cap [m/s] (the Degradation speed limit, S9.4)."""
    return replace(decision, v_d=min(decision.v_d, v_cap))


@dataclass(frozen=True)
class YieldSettings:
    """When ξ_d keeps clear of the lane of a car closing from behind (engineering choices)."""

    enabled: bool = True
    t_reach_s: float = 2.0  # [s] a car that reaches the ego's s within this time counts
    dv_min: float = 2.0  # [m/s] ... if it closes at least this fast
    behind_max_m: float = 60.0  # [m] ... and is at most this far behind
    w_car: float = 1.9  # [m] car width
    margin_m: float = 0.6  # [m] room left beyond a car's width each side

    def __post_init__(self) -> None:
        for name in ("t_reach_s", "behind_max_m", "w_car"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"YieldSettings.{name} must be > 0")
        if self.dv_min < 0.0 or self.margin_m < 0.0:
            raise ValueError("YieldSettings.dv_min and margin_m must be >= 0")


def yield_lane(
    decision: Decision,
    w: WorldState,
    track: Track,
    reference: ReferenceLine,
    settings: YieldSettings | None = None,
) -> Decision:
    """ξ_d whose lateral target l_d stays out of the lane of every car closing from behind.

    A car behind that reaches the ego's s within ``t_reach_s`` at its present closing speed
    owns the band l_j ± (w_car + margin) of its present lateral place: the faster car
    brakes later than the ego can (its line into the corner is not the ego's), and a turn-in
    across its nose leaves it no room, whatever the world model predicts of its braking. The
    target is kept on the ego's side of that band (moved out of it, to the ego's side, when
    the ego is inside). An on-line decision stays on the line unless the line enters such a
    band within ``t_reach_s`` at the ego's speed; it then holds the line's present offset,
    so clamped. Between two such cars (no side left) the target stays as it is, and the
    candidates' futures decide. Without such a car ξ_d is returned as it is.
    """
    st = settings or YieldSettings()
    opp = np.asarray(w.opponents, dtype=np.float64).reshape(-1, 4)
    if not st.enabled or opp.shape[0] == 0:
        return decision
    s0, l0 = float(w.ego_frenet[0]), float(w.ego_frenet[1])
    v0 = float(w.x[3])
    behind = -np.asarray(track.delta_s(opp[:, 0], s0), dtype=np.float64)  # > 0: behind
    closing = opp[:, 2] - v0
    near = (behind > 0.0) & (behind < st.behind_max_m) & (closing > st.dv_min)
    near &= behind < st.t_reach_s * closing
    if not np.any(near):
        return decision
    half = st.w_car + st.margin_m
    lo, hi = -math.inf, math.inf
    for l_j in opp[near, 1]:
        if l0 <= l_j:
            hi = min(hi, float(l_j) - half)
        else:
            lo = max(lo, float(l_j) + half)
    if decision.on_line:
        ahead = s0 + np.linspace(0.0, max(v0, 1.0) * st.t_reach_s, 16)
        line = np.asarray(reference.l(ahead), dtype=np.float64)
        if np.all((line >= lo) & (line <= hi)):
            return decision
    l_d = float(np.clip(decision.l_d, lo, hi)) if lo <= hi else float(decision.l_d)
    if not decision.on_line and l_d == decision.l_d:
        return decision
    return replace(decision, l_d=l_d, on_line=False)
