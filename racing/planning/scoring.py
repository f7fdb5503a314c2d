"""Safety, feasibility and speed scoring of predicted futures (S5.5), and the S10.1 field.

For K candidates with predicted futures F_t (S5.4):

* ρ_track (eq. supp_track_risk) [m]: max over h = 1..H of how far the predicted ego l lies
  beyond the safe boundaries l_L(s) = w_left(s) − w_car/2, l_R(s) = −w_right(s) + w_car/2;
* ρ_opponent (eq. supp_opponent_risk) [m²]: max over opponents j and h of
  (d_s^th − |Δs|)_+ (d_l^th − |Δl|)_+;
* S_safety = exp(−λ_o ρ_opponent − λ_t ρ_track − λ_r max_h |r|) (eq. supp_safety_score;
  λ_o = λ_t = 1 is the paper's form);
* η_lim,t:t+H = max_h η_lim (eq. supp_future_limit_utilization);
  S_violation = λ_η (η_lim,max − η_th)_+² (eq. supp_limit_violation_penalty);
* S_speed = v_x,t+H / v_ref(s_t+H; E0) (eq. supp_score_speed);
* S = S_safety + S_speed − S_violation (eq. supp_score_total), argmax (eq.
  supp_selected_candidate) over the candidates not rejected for a predicted collision (the
  cars' boxes overlap: |Δs| < l_car + margin and |Δl| < w_car + margin at some step), a
  boundary violation (ρ_track > tolerance) or a loss of control (η_lim or η_stability over
  a threshold, sideslip, or yaw rate far from v_x κ of the path). If all are rejected, the
  braking candidate with the highest S_safety − S_violation is taken, ``fallback = True``.

:func:`score_current` is the S10.1 ablation: the same candidates scored on the *current*
world state only, S_current = S_field + S_speed, with a driving-safety potential field of
the opponents at their present positions and of the track edges along each planned path.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from racing.track import Track

if TYPE_CHECKING:
    from racing.world_model.rollout import Futures
    from schemas.world_model import RolloutReply

__all__ = [
    "FieldSettings",
    "PredictedFutures",
    "ScoreSettings",
    "Scores",
    "score_current",
    "score_futures",
    "select",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class PredictedFutures:
    """F_t as arrays (from a `Futures` or a ``wm/rollout`` `RolloutReply`).

    K candidates, H steps of ``dt``, J opponents; rows 0 of the (H+1) axes are now.
    """

    dt: float  # [s]
    ego: FloatArray  # (K, H+1, 6) x, y, ψ, vx, vy, r
    ego_frenet: FloatArray  # (K, H+1, 2) s (unwrapped), l
    opponent_ids: npt.NDArray[np.int64]  # (J,)
    opponents: FloatArray  # (K, J, H+1, 4) s (unwrapped), l, v_s, v_l
    a: FloatArray  # (K, H, 2) body a_x, a_y [m/s²]
    eta_env: FloatArray  # (K, H) [-]
    eta_lim: FloatArray  # (K, H) [-]
    eta_stability: FloatArray | None = None  # (K, H) [-], when the source has it

    @property
    def K(self) -> int:
        return int(self.ego.shape[0])

    @property
    def H(self) -> int:
        return int(self.ego.shape[1] - 1)

    @classmethod
    def from_futures(cls, f: Futures) -> PredictedFutures:
        return cls(
            dt=float(f.dt),
            ego=f.ego,
            ego_frenet=f.ego_frenet,
            opponent_ids=np.asarray(f.opponent_ids, dtype=np.int64),
            opponents=f.opponents,
            a=f.a,
            eta_env=f.eta_env,
            eta_lim=f.eta_lim,
            eta_stability=f.eta_stability,
        )

    @classmethod
    def from_reply(cls, msg: RolloutReply) -> PredictedFutures:
        ego = np.asarray(msg.ego, dtype=np.float64)
        K, H1 = ego.shape[0], ego.shape[1]
        opp = np.asarray(msg.opponents, dtype=np.float64).reshape(K, -1, H1, 4)
        return cls(
            dt=float(msg.dt),
            ego=ego,
            ego_frenet=np.asarray(msg.ego_frenet, dtype=np.float64),
            opponent_ids=np.asarray(msg.opponent_ids, dtype=np.int64).reshape(-1),
            opponents=opp,
            a=np.asarray(msg.a, dtype=np.float64),
            eta_env=np.asarray(msg.eta_env, dtype=np.float64),
            eta_lim=np.asarray(msg.eta_lim, dtype=np.float64),
        )


@dataclass(frozen=True)
class ScoreSettings:
    """Weights and thresholds of S5.5 (the paper gives the form, not the numbers)."""

    w_car: float = 1.9  # [m] car width (ego and opponents)
    l_car: float = 5.0  # [m] car length (ego and opponents)
    d_s_th: float = 10.0  # [m] d_s^th, longitudinal safety threshold of ρ_opponent
    d_l_th: float = 3.0  # [m] d_l^th, lateral safety threshold of ρ_opponent
    lambda_opponent: float = 1.0  # [1/m²] weight of ρ_opponent in S_safety (1: the paper)
    lambda_track: float = 1.0  # [1/m] weight of ρ_track in S_safety (1: the paper)
    lambda_r: float = 0.1  # [s/rad] λ_r, weight of max |r| in S_safety
    eta_th: float = 1.0  # [-] η_th of S_violation
    lambda_eta: float = 5.0  # [-] λ_η of S_violation
    v_ref_min: float = 5.0  # [m/s] floor of v_ref(s; E0) in S_speed
    collision_margin_s: float = 0.5  # [m] added to l_car for the collision test
    collision_margin_l: float = 0.2  # [m] added to w_car for the collision test
    boundary_tol: float = 0.05  # [m] ρ_track above this rejects (body over the edge)
    eta_lim_reject: float = 1.8  # [-] max η_lim above this rejects (loss of control)
    eta_stability_reject: float = 1.5  # [-] max η_stability above this rejects
    beta_reject: float = 0.15  # [rad] |sideslip| atan(vy / vx) above this rejects
    yaw_mismatch_reject: float = 0.6  # [rad/s] |r − v_x κ_path| above this rejects
    reject_hold_s: float = 0.2  # [s] a loss-of-control test must fail this long to reject
    control_v_min: float = 8.0  # [m/s] below this speed no loss-of-control rejection
    launch_v_max: float = 5.0  # [m/s] below this speed no S_violation (a launch); it fades
    # in linearly from here to control_v_min
    tie_tol: float = 0.02  # [-] scores this close to the best tie; the one nearest τ_ref wins
    impact_tie: float = 0.5  # [m/s] fallback impact speeds this close tie (the later wins)

    def __post_init__(self) -> None:
        for name in ("w_car", "l_car", "d_s_th", "d_l_th", "v_ref_min", "eta_lim_reject"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"ScoreSettings.{name} must be > 0")
        if not 0.0 <= self.launch_v_max < self.control_v_min:
            raise ValueError("ScoreSettings needs 0 <= launch_v_max < control_v_min")
        for name in ("lambda_opponent", "lambda_track", "lambda_r", "lambda_eta", "tie_tol"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"ScoreSettings.{name} must be >= 0")


@dataclass(frozen=True)
class Scores:
    """Per-candidate score parts (K,) and the selection (what the Candidates message holds)."""

    score: FloatArray  # S
    s_safety: FloatArray
    s_speed: FloatArray
    s_violation: FloatArray
    rho_track: FloatArray  # [m]
    rho_opponent: FloatArray  # [m²]
    eta_lim_max: FloatArray  # [-]
    rejected: BoolArray
    reasons: tuple[str, ...]  # "" or why
    selected: int
    fallback: bool
    fallback_reason: str = ""
    t_collision: FloatArray | None = None  # (K,) [s] first predicted contact (inf: none)
    impact_speed: FloatArray | None = None  # (K,) [m/s] closing speed at that contact (0: none)


def _safe_bounds(track: Track, s: FloatArray, w_car: float) -> tuple[FloatArray, FloatArray]:
    """l_L(s), l_R(s) [m]: the edges less half a car."""
    q = track.interp(s)
    return q.w_left - 0.5 * w_car, -q.w_right + 0.5 * w_car


def _rho_opponent(
    ego_s: FloatArray, ego_l: FloatArray, opp_s: FloatArray, opp_l: FloatArray, st: ScoreSettings
) -> tuple[FloatArray, BoolArray, FloatArray, FloatArray]:
    """ρ_opponent (K,), collision (K, J, H), |Δs| and |Δl| (K, J, H).

    Ego s, l (K, H); opponents s, l (K, J, H)."""
    if opp_s.shape[1] == 0:
        K = ego_s.shape[0]
        empty = np.zeros((K, 0, ego_s.shape[1]))
        return np.zeros(K), empty.astype(bool), empty, empty
    d_s = np.abs(ego_s[:, None, :] - opp_s)
    d_l = np.abs(ego_l[:, None, :] - opp_l)
    risk = np.maximum(st.d_s_th - d_s, 0.0) * np.maximum(st.d_l_th - d_l, 0.0)
    hit = (d_s < st.l_car + st.collision_margin_s) & (d_l < st.w_car + st.collision_margin_l)
    return np.max(risk.reshape(risk.shape[0], -1), axis=1), hit, d_s, d_l


def _held(x: FloatArray, n: int) -> FloatArray:
    """(K,) max over h of min(x[h : h + n]) for x (K, H): the worst value x keeps for n
    consecutive steps (the plain max for n = 1; the last steps count with what is left)."""
    if n <= 1:
        return np.asarray(np.max(x, axis=1), dtype=np.float64)
    H = x.shape[1]
    pad = np.concatenate((x, np.repeat(x[:, -1:], n - 1, axis=1)), axis=1)
    win = np.lib.stride_tricks.sliding_window_view(pad, n, axis=1)[:, :H]
    return np.asarray(np.max(np.min(win, axis=2), axis=1), dtype=np.float64)


def score_futures(
    futures: PredictedFutures,
    track: Track,
    v_ref: FloatArray,
    *,
    kappa_path: npt.ArrayLike | None = None,
    settings: ScoreSettings | None = None,
) -> Scores:
    """S5.5 on predicted futures; selection with :func:`select` (no fallback index given:
    call :func:`select` yourself to name the braking candidates).

    Args:
        futures: F_t of K candidates.
        v_ref: (K,) v_ref(s_t+H; E0) [m/s] at each candidate's predicted terminal s.
        kappa_path: (K, H) the candidates' planned path curvature [1/m] at t + (k+1) Δt
            (for the yaw-mismatch test; skipped when None).
    """
    st = settings or ScoreSettings()
    ego, fr = futures.ego[:, 1:], futures.ego_frenet[:, 1:]  # h = 1..H
    K, H = ego.shape[0], ego.shape[1]
    s, l = fr[..., 0], fr[..., 1]  # noqa: E741
    l_L, l_R = _safe_bounds(track, s, st.w_car)
    over = np.maximum(np.maximum(l - l_L, 0.0), np.maximum(l_R - l, 0.0))  # (K, H)
    rho_track = np.max(over, axis=1)
    opp = futures.opponents[:, :, 1:]
    rho_opp, hit, _, _ = _rho_opponent(s, l, opp[..., 0], opp[..., 1], st)
    r_max = np.max(np.abs(ego[..., 5]), axis=1)
    s_safety = np.exp(
        -st.lambda_opponent * rho_opp - st.lambda_track * rho_track - st.lambda_r * r_max
    )
    eta_max = np.max(futures.eta_lim, axis=1)
    # a car slower than control_v_min cannot lose control: there the η tests do not reject.
    # Their penalty is off below launch_v_max and fades in linearly up to control_v_min: the
    # model predicts a launch poorly (it has seen none), and any penalty at a crawl outweighs
    # S_speed's small gain, so a stopped or crawling car would brake for ever
    v_now = float(futures.ego[0, 0, 3])
    control = v_now >= st.control_v_min
    fade = min(max((v_now - st.launch_v_max) / (st.control_v_min - st.launch_v_max), 0.0), 1.0)
    s_violation = fade * st.lambda_eta * np.maximum(eta_max - st.eta_th, 0.0) ** 2
    s_speed = ego[:, -1, 3] / np.maximum(np.asarray(v_ref, dtype=np.float64), st.v_ref_min)
    score = s_safety + s_speed - s_violation

    # rejections
    reasons = [""] * K
    dt = futures.dt
    ids = futures.opponent_ids
    # loss of control is a state that lasts: each test takes the worst value held for
    # reject_hold_s (a spike of one step in a predicted transient is not a spin)
    n_hold = max(1, round(st.reject_hold_s / dt))
    eta_held = _held(futures.eta_lim, n_hold)
    beta = _held(np.arctan2(np.abs(ego[..., 4]), np.maximum(ego[..., 3], 1.0)), n_hold)
    eta_stab = _held(futures.eta_stability, n_hold) if futures.eta_stability is not None else None
    yaw_err: FloatArray | None = None
    if kappa_path is not None:
        kp = np.asarray(kappa_path, dtype=np.float64).reshape(K, H)
        yaw_err = _held(np.abs(ego[..., 5] - ego[..., 3] * kp), n_hold)
    t_collision, impact = np.full(K, np.inf), np.zeros(K)
    if hit.shape[1] and np.any(hit):
        # the first predicted contact, and how fast the two cars close there (their
        # relative Frenet velocity, the ego's from its path, the opponent's as predicted)
        any_hit = np.any(hit, axis=1)  # (K, H)
        k_hit = np.nonzero(np.any(any_hit, axis=1))[0]
        h_hit = np.argmax(any_hit[k_hit], axis=1)
        j_hit = np.argmax(hit[k_hit, :, h_hit], axis=1)
        t_collision[k_hit] = (h_hit + 1) * dt
        ego_v = np.diff(futures.ego_frenet[k_hit], axis=1)[np.arange(k_hit.size), h_hit] / dt
        opp_v = opp[k_hit, j_hit, h_hit, 2:4]
        impact[k_hit] = np.hypot(*(ego_v - opp_v).T)
    for k in range(K):
        if hit.shape[1] and np.any(hit[k]):
            j, h = np.argwhere(hit[k])[0]
            reasons[k] = f"collision: opponent {int(ids[j])} at {(h + 1) * dt:.1f} s"
        elif rho_track[k] > st.boundary_tol:
            h = int(np.argmax(over[k]))
            reasons[k] = f"boundary: {rho_track[k]:.2f} m over at {(h + 1) * dt:.1f} s"
        elif not control:
            continue
        elif eta_held[k] > st.eta_lim_reject:
            reasons[k] = f"loss of control: eta_lim {eta_held[k]:.2f}"
        elif eta_stab is not None and eta_stab[k] > st.eta_stability_reject:
            reasons[k] = f"loss of control: eta_stability {eta_stab[k]:.2f}"
        elif beta[k] > st.beta_reject:
            reasons[k] = f"loss of control: sideslip {beta[k]:.2f} rad"
        elif yaw_err is not None and yaw_err[k] > st.yaw_mismatch_reject:
            reasons[k] = f"loss of control: yaw-rate mismatch {yaw_err[k]:.2f} rad/s"
    rejected = np.array([bool(r) for r in reasons])
    return Scores(
        score=score,
        s_safety=s_safety,
        s_speed=s_speed,
        s_violation=s_violation,
        rho_track=rho_track,
        rho_opponent=rho_opp,
        eta_lim_max=eta_max,
        rejected=rejected,
        reasons=tuple(reasons),
        selected=-1,
        fallback=False,
        t_collision=t_collision,
        impact_speed=impact,
    )


def select(
    scores: Scores,
    braking: npt.ArrayLike,
    *,
    hold_brake: int = -1,
    deviation: npt.ArrayLike | None = None,
    tie_tol: float = 0.0,
    impact_tie: float = 0.5,
) -> Scores:
    """τ* = argmax S over the candidates not rejected (eq. supp_selected_candidate); if all
    are rejected, the braking candidate (indices ``braking``) with the largest
    S_safety − S_violation (ties: ``hold_brake``), flagged ``fallback``. When every braking
    candidate runs into a predicted contact (``t_collision``), braking is no escape (a car
    closing from behind, one moving across): the fallback is then the candidate, of any
    speed row, whose first contact is the softest (``impact_speed``, the two cars' closing
    speed there; within ``impact_tie`` [m/s] the later contact, then a braking one).

    Scores within ``tie_tol`` of the best are a tie, broken by the smallest ``deviation``
    (K,) from the decision's τ_ref: the argmax alone would pick among near-equal futures by
    their rounding, and the decision (S5.1) would steer nothing.
    """
    ok = ~scores.rejected
    if np.any(ok):
        masked = np.where(ok, scores.score, -np.inf)
        best = int(np.argmax(masked))
        if deviation is not None and tie_tol > 0.0:
            dev = np.asarray(deviation, dtype=np.float64).reshape(-1)
            tied = np.nonzero(masked >= masked[best] - tie_tol)[0]
            best = int(tied[np.argmin(dev[tied])])
        return replace(scores, selected=best, fallback=False)
    idx = np.asarray(braking, dtype=np.intp).reshape(-1)
    if idx.size == 0:
        idx = np.arange(scores.score.size)
    why = "; ".join(sorted({r.split(":")[0] for r in scores.reasons if r}))
    t_hit, impact = scores.t_collision, scores.impact_speed
    if t_hit is not None and impact is not None and np.all(np.isfinite(t_hit[idx])):
        # ranked by the impact speed (none: 0), within impact_tie by the later contact
        # (none: latest), then braking
        later = np.where(np.isfinite(t_hit), t_hit, 1e3)
        is_brake = np.isin(np.arange(impact.size), idx)
        key = np.round(impact / impact_tie) - 1e-4 * np.minimum(later, 1e3) - 1e-8 * is_brake
        best = int(np.argmin(key))
        return replace(
            scores,
            selected=best,
            fallback=True,
            fallback_reason=(
                f"all {scores.score.size} candidates rejected ({why}), braking collides too: "
                f"the softest predicted contact ({float(impact[best]):.1f} m/s at "
                f"{float(t_hit[best]):.1f} s)"
            ),
        )
    merit = scores.s_safety[idx] - scores.s_violation[idx]
    best = int(idx[int(np.argmax(merit))])
    at_hold = np.nonzero(idx == hold_brake)[0]
    if at_hold.size and merit.max() - merit[int(at_hold[0])] < 1e-9:
        best = hold_brake
    return replace(
        scores,
        selected=best,
        fallback=True,
        fallback_reason=f"all {scores.score.size} candidates rejected ({why}): braking",
    )


@dataclass(frozen=True)
class FieldSettings:
    """The driving-safety field of the S10.1 ablation (no world model)."""

    A_opponent: float = 2.0  # [-] peak of an opponent's potential
    sigma_s: float = 8.0  # [m] its longitudinal width
    sigma_l: float = 1.5  # [m] its lateral width
    A_edge: float = 0.5  # [-] an edge's potential at the safe boundary (half a car in)
    sigma_edge: float = 0.5  # [m] its decay length into the track
    weight: float = 1.0  # [-] S_field = exp(−weight · max_h U)


def score_current(
    points: FloatArray,
    opponents_now: FloatArray,
    track: Track,
    v_ref: FloatArray,
    *,
    s0: float,
    feasible: npt.ArrayLike | None = None,
    field: FieldSettings | None = None,
    settings: ScoreSettings | None = None,
) -> Scores:
    """S_current (S10.1) of planned candidates on the current world state only.

    U(s, l) = Σ_j A_o exp(−½ (Δs_j/σ_s)² − ½ (Δl_j/σ_l)²) over the opponents' *present*
    (s, l), plus A_e (exp(−d_L/σ_e) + exp(−d_R/σ_e)) of the distances to the safe
    boundaries; S_field = exp(−w max_h U) along each planned path (K, H, 9 columns), S =
    S_field + S_speed with S_speed = planned v_H / v_ref(s_H; E0). Candidates the speed
    replanning flags infeasible are rejected. ρ_track and ρ_opponent are reported for the
    planned path against the frozen opponents.
    """
    st = settings or ScoreSettings()
    fs = field or FieldSettings()
    K, H = points.shape[0], points.shape[1]
    s = s0 + np.asarray(track.delta_s(points[..., 7], s0), dtype=np.float64)
    l = points[..., 8]  # noqa: E741
    l_L, l_R = _safe_bounds(track, s, st.w_car)
    opp = np.asarray(opponents_now, dtype=np.float64).reshape(-1, 4)
    if opp.shape[0]:
        o_s = s0 + np.asarray(track.delta_s(opp[:, 0], s0), dtype=np.float64)
        ds = s[:, None, :] - o_s[None, :, None]
        dl = l[:, None, :] - opp[None, :, 1, None]
        U = fs.A_opponent * np.sum(
            np.exp(-0.5 * (ds / fs.sigma_s) ** 2 - 0.5 * (dl / fs.sigma_l) ** 2), axis=1
        )
        o_sb = np.broadcast_to(o_s[None, :, None], (K, opp.shape[0], H))
        o_lb = np.broadcast_to(opp[None, :, 1, None], (K, opp.shape[0], H))
        rho_opp, _, _, _ = _rho_opponent(s, l, o_sb, o_lb, st)
    else:
        U = np.zeros((K, H))
        rho_opp = np.zeros(K)
    d_L, d_R = l_L - l, l - l_R
    U = U + fs.A_edge * (np.exp(-np.maximum(d_L, 0.0) / fs.sigma_edge))
    U = U + fs.A_edge * (np.exp(-np.maximum(d_R, 0.0) / fs.sigma_edge))
    rho_track = np.max(np.maximum(np.maximum(-d_L, 0.0), np.maximum(-d_R, 0.0)), axis=1)
    s_field = np.exp(-fs.weight * np.max(U, axis=1))
    s_speed = points[:, -1, 4] / np.maximum(np.asarray(v_ref, dtype=np.float64), st.v_ref_min)
    ok = np.ones(K, dtype=bool) if feasible is None else np.asarray(feasible, dtype=bool)
    reasons = tuple("" if ok[k] else "infeasible under E_t" for k in range(K))
    return Scores(
        score=s_field + s_speed,
        s_safety=s_field,
        s_speed=s_speed,
        s_violation=np.zeros(K),
        rho_track=rho_track,
        rho_opponent=rho_opp,
        eta_lim_max=np.full(K, np.nan),
        rejected=~ok,
        reasons=reasons,
        selected=-1,
        fallback=False,
    )
