"""Virtual opponents (S8.3): vectorised racing agents that follow a line with an offset and
react to the ego car with the behaviours hold line, defend, yield and compete.

Each opponent is a point-mass racer in track coordinates, state per agent j::

    s_j      progress along the centerline, counting over laps [m]
    l_j      lateral offset, left positive [m]
    v_j      speed along its path [m/s]
    ldot_j   lateral rate [m/s]

advanced at ``dt`` with ``ṡ = v cos(χ) / (1 − κ l)``, ``χ = atan2(l̇, v)`` the heading
relative to the centerline, speed towards ``v_ref`` within ``[−a_brake, a_acc]``, and ``l``
towards ``l_ref`` as a critically damped second-order system with a lateral-rate limit.
What the agents aim for (``l_ref``, ``v_ref``) comes from a pluggable :class:`OpponentPolicy`
chosen by name (:data:`POLICIES`), so a learned opponent can replace the rule-based one.
Opponents do not avoid each other perfectly: they can collide, with the ego car too.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt
from numpy.typing import NDArray

from racing.track import Track

__all__ = [
    "BEHAVIOURS",
    "POLICIES",
    "OpponentObservation",
    "OpponentPolicy",
    "OpponentSettings",
    "Opponents",
    "RuleOpponentPolicy",
    "make_policy",
    "speed_profile",
]

BEHAVIOURS = ("hold_line", "defend", "yield", "compete")
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class OpponentSettings:
    a_lat: float = 22.0  # [m/s²] lateral acceleration of their speed profile
    a_acc: float = 8.0  # [m/s²] acceleration limit
    a_brake: float = 25.0  # [m/s²] braking limit
    v_max: float = 68.0  # [m/s] top speed at pace 1
    omega_l: float = 1.2  # [rad/s] natural frequency of the lateral response
    ldot_max: float = 3.5  # [m/s] lateral rate limit
    edge_margin: float = 1.3  # [m] keep the car centre this far inside each edge
    length: float = 5.0  # [m] box
    width: float = 1.9  # [m]
    react_behind_m: float = 40.0  # [m] ego this close behind triggers defend / yield
    alongside_m: float = 1.0  # [m] defend moves across only while the ego's nose is this far
    # behind its tail; once alongside, it holds its lateral place (the FIA rule: no move on
    # a car alongside)
    follow_gap_s: float = 0.6  # [s] time gap they keep to a car ahead in their lane
    pass_range_m: float = 35.0  # [m] compete: pass a slower car ahead within this range


_PROFILES: weakref.WeakKeyDictionary[Track, dict[OpponentSettings, FloatArray]] = (
    weakref.WeakKeyDictionary()
)


def speed_profile(track: Track, s: OpponentSettings) -> FloatArray:
    """Speed along the centerline (N_s,) [m/s]: ``√(a_lat/|κ|)`` capped at ``v_max``, then
    forward (``a_acc``) and backward (``a_brake``) passes around the closed lap. Cached per
    track and settings; the result is read-only."""
    per_track = _PROFILES.setdefault(track, {})
    if s not in per_track:
        v = _speed_profile(track, s)
        v.setflags(write=False)
        per_track[s] = v
    return per_track[s]


def _speed_profile(track: Track, s: OpponentSettings) -> FloatArray:
    kappa = np.abs(track.kappa)
    v = np.minimum(np.sqrt(s.a_lat / np.maximum(kappa, 1e-6)), s.v_max)
    ds = track.ds
    n = v.size
    for _ in range(2):  # twice round, so the wrap at the start line settles
        for i in range(1, n + 1):
            k, j = i % n, i - 1
            v[k] = min(v[k], math.sqrt(v[j] ** 2 + 2.0 * s.a_acc * ds))
        for i in range(n - 2, -2, -1):
            k, j = i % n, (i + 1) % n
            v[k] = min(v[k], math.sqrt(v[j] ** 2 + 2.0 * s.a_brake * ds))
    return v


@dataclass(frozen=True)
class OpponentObservation:
    """What a policy sees: every agent's state and the ego's, in track coordinates.
    Per-agent fields are tuples of floats of length J (J ≤ 4: numpy costs more than it saves)."""

    s: tuple[float, ...]  # (J,) [m] progress, counting over laps
    l: tuple[float, ...]  # (J,) [m]  # noqa: E741
    v: tuple[float, ...]  # (J,) [m/s]
    ego_s: float  # [m] counting over laps
    ego_l: float  # [m]
    ego_v: float  # [m/s]
    line_l: tuple[float, ...]  # (J,) [m] each agent's own line offset
    v_line: tuple[float, ...]  # (J,) [m/s] pace × speed profile at each agent's s
    behaviour: tuple[str, ...]  # (J,)
    w_left: tuple[float, ...]  # (J,) [m] at each agent's s
    w_right: tuple[float, ...]  # (J,) [m]
    length: float  # [m] car length


class OpponentPolicy(Protocol):
    """Maps an observation to targets ``(l_ref, v_ref)``, each a length-J sequence [m, m/s]."""

    def __call__(self, obs: OpponentObservation) -> tuple[list[float], list[float]]: ...


class RuleOpponentPolicy:
    """Hand-written racing behaviours (S8.3):

    - ``hold_line``: keep its line and pace; brake for a car ahead in its lane.
    - ``defend``: with the ego within ``react_behind_m`` behind, move towards the ego's
      lateral position (0.6 car widths short of it) to cover that side; once the ego is
      alongside (its nose less than ``alongside_m`` behind the defender's tail), hold the
      lateral place and leave it a car's width.
    - ``yield``: with the ego close behind, move to the side away from the ego and lift
      by 6 %.
    - ``compete``: a car (ego or opponent) slower and within ``pass_range_m`` ahead is
      passed on the side with more room, at pace + 4 %.
    """

    def __init__(self, settings: OpponentSettings) -> None:
        self.s = settings

    def __call__(self, obs: OpponentObservation) -> tuple[list[float], list[float]]:
        st = self.s
        l_ref = list(obs.line_l)
        v_ref = list(obs.v_line)
        # every car, the ego last, for following and passing
        cars_s = [*obs.s, obs.ego_s]
        cars_l = [*obs.l, obs.ego_l]
        cars_v = [*obs.v, obs.ego_v]
        for j, beh in enumerate(obs.behaviour):
            s_j, l_j, v_j = cars_s[j], cars_l[j], cars_v[j]
            ego_behind = 0.0 < s_j - obs.ego_s < st.react_behind_m
            if beh == "defend" and ego_behind:
                if s_j - obs.ego_s > st.length + st.alongside_m:
                    side = 1.0 if obs.ego_l > l_j else -1.0
                    l_ref[j] = obs.ego_l - side * 0.6 * st.width
                else:  # the ego is alongside: leave it its car's width, hold the lateral place
                    l_ref[j] = l_j
            elif beh == "yield" and ego_behind:
                side = -1.0 if obs.ego_l > l_j else 1.0
                l_ref[j] = side * 0.7 * min(obs.w_left[j], obs.w_right[j])
                v_ref[j] *= 0.94
            nearest_pass = nearest_lane = math.inf
            k_pass = k_lane = -1
            for k in range(len(cars_s)):
                ahead = cars_s[k] - s_j
                if k == j or ahead <= 0.0:
                    continue
                if ahead < st.pass_range_m and cars_v[k] < v_j + 2.0 and ahead < nearest_pass:
                    nearest_pass, k_pass = ahead, k
                if abs(cars_l[k] - l_j) < st.width + 0.4 and ahead < nearest_lane:
                    nearest_lane, k_lane = ahead, k
            if beh == "compete" and k_pass >= 0:
                room_left = obs.w_left[j] - cars_l[k_pass]
                room_right = obs.w_right[j] + cars_l[k_pass]
                side = 1.0 if room_left > room_right else -1.0
                l_ref[j] = cars_l[k_pass] + side * (st.width + 1.0)
                v_ref[j] *= 1.04
            if k_lane >= 0:
                gap = nearest_lane - st.length
                # keep a time gap: never close faster than the gap allows (1 s to close it)
                v_safe = cars_v[k_lane] + (gap - st.follow_gap_s * v_j) / 1.0
                v_ref[j] = min(v_ref[j], max(v_safe, 0.0))
        return l_ref, v_ref


POLICIES: dict[str, Callable[[OpponentSettings], OpponentPolicy]] = {"rule": RuleOpponentPolicy}


def make_policy(name: str, settings: OpponentSettings) -> OpponentPolicy:
    """The opponent policy registered under ``name``; unknown names list the known ones."""
    try:
        return POLICIES[name](settings)
    except KeyError:
        raise ValueError(f"unknown opponent policy {name!r}; known: {sorted(POLICIES)}") from None


class Opponents:
    """J opponents on one track, advanced together.

    Args:
        track: the circuit.
        s0, l0, v0: (J,) initial progress [m] (may exceed L), offset [m], speed [m/s].
        pace: (J,) [-] fraction of the speed profile each one drives at.
        line_l: (J,) [m] each one's preferred offset from the centerline.
        behaviour: (J,) names from :data:`BEHAVIOURS`.
    """

    def __init__(
        self,
        track: Track,
        *,
        s0: npt.ArrayLike,
        l0: npt.ArrayLike,
        v0: npt.ArrayLike,
        pace: npt.ArrayLike,
        line_l: npt.ArrayLike,
        behaviour: tuple[str, ...],
        settings: OpponentSettings | None = None,
        policy: str = "rule",
        v_profile: FloatArray | None = None,
    ) -> None:
        self.settings = st = settings or OpponentSettings()
        for b in behaviour:
            if b not in BEHAVIOURS:
                raise ValueError(f"unknown behaviour {b!r}; known: {BEHAVIOURS}")
        self.track = track
        self._s = [float(v) for v in np.atleast_1d(s0)]
        self._l = [float(v) for v in np.atleast_1d(l0)]
        self._v = [float(v) for v in np.atleast_1d(v0)]
        self._ldot = [0.0] * len(self._s)
        self.pace = tuple(float(v) for v in np.atleast_1d(pace))
        self.line_l = tuple(float(v) for v in np.atleast_1d(line_l))
        self.behaviour = tuple(behaviour)
        if (
            not len(self._l)
            == len(self._v)
            == len(self.pace)
            == len(self.line_l)
            == len(behaviour)
            == len(self._s)
        ):
            raise ValueError("s0, l0, v0, pace, line_l and behaviour must have one entry per agent")
        self.policy = make_policy(policy, st)
        profile = speed_profile(track, st) if v_profile is None else v_profile
        self._profile = profile.tolist()
        self.ids = np.arange(1, len(self._s) + 1)
        # the centerline at each agent's current s: used by step(), refreshed after it
        self._pts = [track.sample_point(s) for s in self._s]

    @property
    def n(self) -> int:
        return len(self._s)

    @property
    def s(self) -> FloatArray:
        """(J,) [m] progress, counting over laps."""
        return np.array(self._s)

    @property
    def l(self) -> FloatArray:  # noqa: E743
        """(J,) [m] lateral offsets."""
        return np.array(self._l)

    @property
    def v(self) -> FloatArray:
        """(J,) [m/s] speeds along their paths."""
        return np.array(self._v)

    @property
    def ldot(self) -> FloatArray:
        """(J,) [m/s] lateral rates."""
        return np.array(self._ldot)

    def step(self, dt: float, ego_s: float, ego_l: float, ego_v: float) -> None:
        """Advance every agent by ``dt`` [s] given the ego's progress (over laps), offset, speed."""
        if not self._s:
            return
        st, tr = self.settings, self.track
        pts, prof = self._pts, self._profile
        last = len(prof) - 1
        obs = OpponentObservation(
            s=tuple(self._s),
            l=tuple(self._l),
            v=tuple(self._v),
            ego_s=ego_s,
            ego_l=ego_l,
            ego_v=ego_v,
            line_l=self.line_l,
            v_line=tuple(
                pc * prof[min(int(p.s / tr.ds), last)] for pc, p in zip(self.pace, pts, strict=True)
            ),
            behaviour=self.behaviour,
            w_left=tuple(p.w_left for p in pts),
            w_right=tuple(p.w_right for p in pts),
            length=st.length,
        )
        l_ref, v_ref = self.policy(obs)
        w = st.omega_l
        for j, p in enumerate(pts):
            lr = min(max(float(l_ref[j]), -p.w_right + st.edge_margin), p.w_left - st.edge_margin)
            v, l, ld = self._v[j], self._l[j], self._ldot[j]  # noqa: E741
            a = min(max((float(v_ref[j]) - v) / 0.5, -st.a_brake), st.a_acc)
            ld += (w * w * (lr - l) - 2.0 * w * ld) * dt
            ld = min(max(ld, -st.ldot_max), st.ldot_max)
            v = max(v + a * dt, 0.0)
            chi = math.atan2(ld, max(v, 0.1))
            self._s[j] += v * math.cos(chi) / max(1.0 - p.kappa * l, 0.2) * dt
            self._l[j] = l + ld * dt
            self._v[j], self._ldot[j] = v, ld
        self._pts = [tr.sample_point(s) for s in self._s]

    def track_positions(self) -> list[tuple[float, float]]:
        """Per agent (s, l): progress counting over laps and lateral offset [m]."""
        return list(zip(self._s, self._l, strict=True))

    def world_states(self) -> list[tuple[float, float, float, float, float]]:
        """Per agent (x, y, psi, vx_w, vy_w): pose [m, m, rad] and world velocity [m/s]."""
        out = []
        for p, l, v, ld in zip(self._pts, self._l, self._v, self._ldot, strict=True):  # noqa: E741
            x, y = p.cartesian(l)
            psi = p.psi + math.atan2(ld, max(v, 0.1))
            speed = math.hypot(v, ld)
            out.append((x, y, psi, speed * math.cos(psi), speed * math.sin(psi)))
        return out
