"""The policy state s_t (S5.1): a structured slot encoding of the world state w_t.

s_t = [ego | four opponent slots | track ahead | E_t], :data:`STATE_DIM` floats, each scaled
to O(1) (the scales are part of the format, :data:`STATE_FORMAT`):

* **ego** (7): v_x / 50, v_y / 5, r, l / 10, Δψ (heading relative to the track tangent),
  a_x / g, a_y / g — the Frenet state and the dynamics;
* **opponent slots** (4 × 6): *ahead* (the nearest with 0 < Δs < 100 m), *behind* (the
  nearest with −40 m < Δs < 0), *left* and *right* (the nearest with |Δs| ≤ 15 m on that side
  of the ego, not already in a slot). A slot holds [present, Δs / 50, Δl / 5, Δv_s / 10,
  ι_s / 10, ι_l / 5]: the relative position and speed, and the world model's intention ι:
  how far the predicted opponent at +1 s departs from a constant-velocity guess (the previous
  cycle's futures of τ*, (0, 0) when none). An empty slot is all zeros;
* **track ahead** (11): κ at +0, 25, 50, 100, 150 m (× 50), w_left and w_right at +0 and
  +50 m (/ 10), v_ref(s; E0) at +0 and +100 m (/ 50);
* **E_t** (4): a_x,acc, a_x,dec and a_y,max at the ego's speed (/ g), and the Degradation
  contraction.

Action ξ_d (eq. supp_decision_command), the actor's a ∈ [−1, 1]² (:func:`decision_from_action`,
:func:`action_from_decision`): v_d = (a_0 + 1)/2 · v_max, l_d = l_line(s + D) + a_1 A, clipped
into the track less half a car and the margin (D the lateral transition distance, A
``lateral_span_m``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from racing.geometry import wrap_angle, wrap_progress
from racing.planning.decision import Decision, ReferenceLine
from racing.track import Track
from racing.vehicle.envelope import Envelope
from racing.world_model.rollout import WorldState

__all__ = [
    "ACTION_DIM",
    "SLOTS",
    "STATE_DIM",
    "STATE_FORMAT",
    "PolicyStateSettings",
    "action_from_decision",
    "decision_from_action",
    "intentions",
    "policy_state",
]

FloatArray = npt.NDArray[np.float64]
G = 9.81  # [m/s²]
SLOTS = ("ahead", "behind", "left", "right")
_EGO, _SLOT, _TRACK, _ENV = 7, 6, 11, 4
STATE_DIM = _EGO + len(SLOTS) * _SLOT + _TRACK + _ENV
ACTION_DIM = 2
STATE_FORMAT = "limitrace.policy_state/1"
_KAPPA_AT = (0.0, 25.0, 50.0, 100.0, 150.0)  # [m] ahead


@dataclass(frozen=True)
class PolicyStateSettings:
    """Slot ranges and the action's scales (engineering choices)."""

    ahead_m: float = 100.0  # [m] a car ahead closer than this fills the "ahead" slot
    behind_m: float = 40.0  # [m] a car behind closer than this fills "behind"
    side_m: float = 15.0  # [m] |Δs| of a car beside the ego ("left", "right")
    v_max: float = 90.0  # [m/s] v_d at a_0 = 1 ("race": the line's profile sets the speed)
    lateral_span_m: float = 6.0  # [m] A: l_d at a_1 = ±1 is the line ± A
    lookahead_s: float = 2.0  # [s] D = max(v lookahead_s, lookahead_min_m) ahead of the ego
    lookahead_min_m: float = 20.0  # [m]
    w_car: float = 1.9  # [m] car width
    edge_margin: float = 0.5  # [m] room kept to each edge beyond half the car


def _slots(ds: FloatArray, dl: FloatArray, st: PolicyStateSettings) -> dict[str, int]:
    """Which opponent index fills each slot (absent slots are left out)."""
    out: dict[str, int] = {}
    ahead = np.nonzero((ds > 0.0) & (ds < st.ahead_m))[0]
    if ahead.size:
        out["ahead"] = int(ahead[np.argmin(ds[ahead])])
    behind = np.nonzero((ds < 0.0) & (ds > -st.behind_m))[0]
    if behind.size:
        out["behind"] = int(behind[np.argmax(ds[behind])])
    used = set(out.values())
    for name, side in (("left", 1.0), ("right", -1.0)):
        near = [
            j
            for j in np.nonzero((np.abs(ds) <= st.side_m) & (side * dl > 0.0))[0]
            if int(j) not in used
        ]
        if near:
            j = min(near, key=lambda j: abs(ds[j]))
            out[name] = int(j)
            used.add(int(j))
    return out


def intentions(
    ids: npt.ArrayLike,
    opponents: FloatArray,
    futures: FloatArray | None,
    future_ids: npt.ArrayLike | None,
    dt: float,
    horizon_s: float = 1.0,
    track_length: float | None = None,
) -> FloatArray:
    """ι (J, 2) [m]: per opponent (rows of ``opponents`` (J, 4) s, l, v_s, v_l), the world
    model's predicted (s, l) at +horizon_s less the constant-velocity guess, from futures
    (J', H+1, 2) of ids ``future_ids`` with step dt; zeros for an opponent not predicted.
    With ``track_length`` the s part is wrapped into ±L/2 (a car that crossed the line)."""
    ids_a = np.asarray(ids, dtype=np.int64).reshape(-1)
    out = np.zeros((ids_a.size, 2))
    if futures is None or future_ids is None or np.size(futures) == 0:
        return out
    f = np.asarray(futures, dtype=np.float64)
    fid = list(np.asarray(future_ids, dtype=np.int64).reshape(-1))
    h = min(round(horizon_s / dt), f.shape[1] - 1)
    for i, oid in enumerate(ids_a):
        if oid in fid:
            j = fid.index(oid)
            o = opponents[i]
            guess = np.array([o[0] + o[2] * h * dt, o[1] + o[3] * h * dt])
            out[i] = f[j, h] - guess
    if track_length:
        out[:, 0] = wrap_progress(out[:, 0], track_length)
    return out


def policy_state(
    w: WorldState,
    track: Track,
    reference: ReferenceLine,
    envelope: Envelope,
    *,
    intention: FloatArray | None = None,
    settings: PolicyStateSettings | None = None,
) -> FloatArray:
    """s_t (STATE_DIM,) of the module docstring.

    Args:
        w: w_t (the ego's last state and its Frenet (s, l), opponents (J, 4) s, l, v_s, v_l).
        intention: ι (J, 2) [m] from :func:`intentions` (zeros when None).
    """
    st = settings or PolicyStateSettings()
    x = np.asarray(w.x, dtype=np.float64)
    s0, l0 = float(w.ego_frenet[0]), float(w.ego_frenet[1])
    q0 = track.interp(s0)
    dpsi = float(wrap_angle(float(x[2]) - float(q0.psi)))
    a_x, a_y = _accelerations(w)
    ego = [x[3] / 50.0, x[4] / 5.0, x[5], l0 / 10.0, dpsi, a_x / G, a_y / G]

    opp = np.asarray(w.opponents, dtype=np.float64).reshape(-1, 4)
    J = opp.shape[0]
    iota = np.zeros((J, 2)) if intention is None else np.asarray(intention).reshape(J, 2)
    ds = track.delta_s(opp[:, 0], s0)
    dl = opp[:, 1] - l0 if J else np.zeros(0)
    v_s0 = float(x[3]) * math.cos(dpsi) - float(x[4]) * math.sin(dpsi)
    slots = np.zeros((len(SLOTS), _SLOT))
    for i, name in enumerate(SLOTS):
        j = _slots(ds, dl, st).get(name)
        if j is not None:
            slots[i] = [
                1.0,
                ds[j] / 50.0,
                dl[j] / 5.0,
                (opp[j, 2] - v_s0) / 10.0,
                iota[j, 0] / 10.0,
                iota[j, 1] / 5.0,
            ]

    s_k = s0 + np.asarray(_KAPPA_AT)
    q = track.interp(s_k)
    q50 = track.interp(np.array([s0, s0 + 50.0]))
    v_ref = reference.v(np.array([s0, s0 + 100.0]))
    ahead = [
        *(np.asarray(q.kappa) * 50.0),
        *(np.asarray(q50.w_left) / 10.0),
        *(np.asarray(q50.w_right) / 10.0),
        *(v_ref / 50.0),
    ]
    lim = envelope.limits(np.array([max(float(x[3]), 1.0)]))
    env = [
        float(lim.a_x_acc[0]) / G,
        float(lim.a_x_dec[0]) / G,
        float(lim.a_y[0]) / G,
        float(envelope.mode_scale),
    ]
    out = np.concatenate((ego, slots.reshape(-1), ahead, env)).astype(np.float64)
    if out.shape != (STATE_DIM,):  # a format change that forgot STATE_DIM
        raise AssertionError(f"policy state has {out.size} entries, not {STATE_DIM}")
    return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)


def _accelerations(w: WorldState) -> tuple[float, float]:
    """Body a_x, a_y [m/s²] from the last two states of the history (0 with one)."""
    xh = np.asarray(w.x_hist, dtype=np.float64)
    if xh.shape[0] < 2:
        return 0.0, 0.0
    u = np.asarray(w.u_hist, dtype=np.float64)
    a_x = float(u[-1, 0]) if u.size else 0.0
    a_y = float(xh[-1, 3] * xh[-1, 5])
    return a_x, a_y


def _lookahead(v0: float, st: PolicyStateSettings) -> float:
    return max(max(v0, 0.0) * st.lookahead_s, st.lookahead_min_m)


def decision_from_action(
    a: npt.ArrayLike,
    w: WorldState,
    track: Track,
    reference: ReferenceLine,
    settings: PolicyStateSettings | None = None,
) -> Decision:
    """ξ_d = [v_d, l_d] from the actor's a ∈ [−1, 1]² (module docstring)."""
    st = settings or PolicyStateSettings()
    a0, a1 = (float(v) for v in np.clip(np.asarray(a, dtype=np.float64).reshape(2), -1, 1))
    s0 = float(w.ego_frenet[0])
    s_d = s0 + _lookahead(float(w.x[3]), st)
    q = track.interp(s_d)
    half = 0.5 * st.w_car + st.edge_margin
    l_line = float(reference.l(np.array([s_d]))[0])
    l_d = float(np.clip(l_line + a1 * st.lateral_span_m, -q.w_right + half, q.w_left - half))
    return Decision(v_d=0.5 * (a0 + 1.0) * st.v_max, l_d=l_d, mode="learned")


def action_from_decision(
    d: Decision,
    w: WorldState,
    track: Track,
    reference: ReferenceLine,
    settings: PolicyStateSettings | None = None,
) -> FloatArray:
    """The a ∈ [−1, 1]² that :func:`decision_from_action` maps to ξ_d (a decision on the
    racing line maps to a_1 = 0; v_d above v_max to a_0 = 1)."""
    st = settings or PolicyStateSettings()
    a0 = 2.0 * min(max(float(d.v_d), 0.0), st.v_max) / st.v_max - 1.0
    if d.on_line:
        a1 = 0.0
    else:
        s_d = float(w.ego_frenet[0]) + _lookahead(float(w.x[3]), st)
        l_line = float(reference.l(np.array([s_d]))[0])
        a1 = (float(d.l_d) - l_line) / st.lateral_span_m
    return np.clip(np.array([a0, a1], dtype=np.float64), -1.0, 1.0)
