"""Physical-limit exploration (S4.4): a safe-RL policy that widens ρ_e step by step, and the
reachable coverage of the a_x–a_y–v_x region (Fig. 5b).

The exploration factor ρ_e = (ρ_e,x^dec, ρ_e,x^acc, ρ_e,y) scales E0 (eq. supp_online_envelope).
Update step k looks at the lap's segments Γ_{k−1} (the one just driven) and Γ_k (the one
ahead) and the limit use of the last one (eq. supp_exploration_state)::

    s_k   = [Γ_{k−1}, Γ_k, η_lim,k−1]                         (7,) three features a segment
    a_k   ∈ [0, Δρ_max]³  ~ π(· | s_k)                         eq. supp_exploration_action
    ρ̃     = ρ_e,k + a_k,   Ẽ = ρ̃ ⊙ E0
    r̄_k   = −T_k / T_k(Γ*_E0) − β ‖a_k‖² − λ c_k,   c_k = max(η_lim,k − 1, 0)²
                                                  eqs. supp_safe_rl_reward, supp_safe_rl_terms
    ρ_e,k+1 = ρ̃ if η_lim^max(Ẽ) ≤ 1 else ρ_e,k               eq. supp_envelope_acceptance

T_k is segment k's time on the racing line under Ẽ, T_k(Γ*_E0) the same under E0 (ρ_e = 1);
η_lim,k is segment k's largest limit use, η_lim^max the largest over the whole lap (ρ_e is
one vector for the lap, so an expansion must hold in every segment, not only in the one that
proposed it). What evaluates them is passed in (:class:`Evaluation`): the refinement loop
gives world-model rollouts (:class:`SegmentProbe`) and then checks the accepted factor on the
deployed car.

π is a Gaussian over a linear function of s_k, squashed to [0, Δρ_max]³ by a logistic, and
learns by REINFORCE with a running baseline (:class:`ExplorationPolicy`). Seeded; numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from racing.vehicle.envelope import Envelope

__all__ = [
    "Evaluation",
    "ExplorationPolicy",
    "ExplorationResult",
    "ExplorationSettings",
    "ExplorationStep",
    "SegmentProbe",
    "coverage",
    "explore",
    "safe_rl_reward",
    "segment_features",
    "segment_index",
]

FloatArray = npt.NDArray[np.float64]
STATE_DIM = 7  # two segments of three features and η_lim,k−1
#: what a world-model rollout can report as η_lim,k (SegmentProbe)
INDICATORS = (
    "alpha",
    "alpha_rear",
    "alpha_stability",
    "eta_tire",
    "eta_stability",
    "eta_control",
    "eta_lim",
)


@dataclass(frozen=True)
class ExplorationSettings:
    """S4.4's constants (the paper gives their roles, not their values)."""

    segments: int = 12  # [-] K segments of equal length along the racing line
    d_rho_max: float = 0.06  # [-] Δρ_max of eq. supp_exploration_action
    beta: float = 5.0  # [-] β: cost of the expansion's size
    lam: float = 20.0  # [-] λ: cost of a limit violation
    sigma: float = 0.5  # [-] policy noise, before the logistic
    lr: float = 0.05  # [-] REINFORCE step
    passes: int = 4  # [-] passes over the K segments per call of explore
    rho_max: float = 2.0  # [-] no factor grows beyond this
    eta_accept: float = 1.0  # [-] the prescribed criterion η_lim^max ≤ this

    def __post_init__(self) -> None:
        if self.segments < 2 or self.passes < 1:
            raise ValueError("need at least 2 segments and 1 pass")
        for name in ("d_rho_max", "sigma", "lr", "rho_max", "eta_accept"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ExplorationSettings.{name} must be > 0")
        if self.beta < 0 or self.lam < 0:
            raise ValueError("beta and lam must be >= 0")


def _rho3(x: npt.ArrayLike) -> tuple[float, float, float]:
    a = np.asarray(x, dtype=np.float64).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def segment_index(n_points: int, segments: int) -> npt.NDArray[np.int64]:
    """(n_points,) the segment 0..K−1 of every point of a closed line, K equal spans."""
    return np.minimum((np.arange(n_points) * segments) // n_points, segments - 1)


def segment_features(kappa: npt.ArrayLike, segments: int) -> FloatArray:
    """Γ_k (K, 3): the largest and the mean |κ| [1/m] × 100 (so a 50 m corner is 2) and the
    share of the segment that is a corner (|κ| ≥ 1/400 m, racing.track's threshold)."""
    k = np.abs(np.asarray(kappa, dtype=np.float64))
    seg = segment_index(k.size, segments)
    out = np.zeros((segments, 3))
    for j in range(segments):
        kj = k[seg == j]
        out[j] = (100.0 * kj.max(), 100.0 * kj.mean(), float(np.mean(kj >= 1.0 / 400.0)))
    return out


def safe_rl_reward(
    T_k: float, T_ref: float, a_k: npt.ArrayLike, eta_k: float, st: ExplorationSettings
) -> float:
    """r̄_k of eqs. supp_safe_rl_reward and supp_safe_rl_terms."""
    a = np.asarray(a_k, dtype=np.float64)
    c_k = max(eta_k - 1.0, 0.0) ** 2
    return -T_k / T_ref - st.beta * float(a @ a) - st.lam * c_k


@dataclass
class ExplorationPolicy:
    """π(a | s): a = Δρ_max · logistic(W s + b + σ ε), ε ~ N(0, I) (3 outputs)."""

    W: FloatArray = field(default_factory=lambda: np.zeros((3, STATE_DIM)))
    b: FloatArray = field(default_factory=lambda: np.zeros(3))
    baseline: float = 0.0  # running mean of the returns
    updates: int = 0

    def mean(self, s: FloatArray) -> FloatArray:
        return self.W @ s + self.b

    def act(
        self, s: FloatArray, st: ExplorationSettings, rng: np.random.Generator | None
    ) -> tuple[FloatArray, FloatArray]:
        """(a_k (3,), the pre-logistic sample z (3,)); deterministic (z = mean) without rng."""
        m = self.mean(s)
        z = m + st.sigma * rng.standard_normal(3) if rng is not None else m
        return st.d_rho_max / (1.0 + np.exp(-z)), z

    def update(
        self,
        states: list[FloatArray],
        zs: list[FloatArray],
        rewards: list[float],
        st: ExplorationSettings,
    ) -> None:
        """One REINFORCE step on a pass: ∇ log π of each step times its reward-to-go less
        the baseline (the steps are one per segment: no discount)."""
        if not states:
            return
        G = np.cumsum(np.asarray(rewards)[::-1])[::-1]
        adv = G - self.baseline
        adv = adv / (np.std(adv) + 1e-6) if adv.size > 1 else adv
        gW, gb = np.zeros_like(self.W), np.zeros_like(self.b)
        for s, z, A in zip(states, zs, adv, strict=True):
            g = (z - self.mean(s)) / st.sigma**2 * A  # ∂ log N(z; m, σ²) / ∂m
            gW += np.outer(g, s)
            gb += g
        n = len(states)
        self.W += st.lr * gW / n
        self.b += st.lr * gb / n
        self.baseline = (
            0.9 * self.baseline + 0.1 * float(np.mean(G)) if self.updates else float(np.mean(G))
        )
        self.updates += 1

    def save(self, path: str | Path) -> None:
        np.savez(path, W=self.W, b=self.b, baseline=self.baseline, updates=self.updates)

    @classmethod
    def load(cls, path: str | Path) -> ExplorationPolicy:
        with np.load(path) as z:
            return cls(
                np.asarray(z["W"]), np.asarray(z["b"]), float(z["baseline"]), int(z["updates"])
            )


@dataclass(frozen=True)
class Evaluation:
    """What one candidate factor ρ̃ gives: per-segment time T (K,) [s] and largest limit use
    η (K,) [-] on the racing line under ρ̃ ⊙ E0."""

    T: FloatArray
    eta: FloatArray


@dataclass(frozen=True)
class ExplorationStep:
    k: int  # update step
    segment: int
    a: tuple[float, float, float]
    rho_tilde: tuple[float, float, float]
    T_k: float
    T_ref: float
    eta_k: float
    eta_max: float
    reward: float
    accepted: bool


@dataclass(frozen=True)
class ExplorationResult:
    rho_e: tuple[float, float, float]  # the factor after the last accepted step
    steps: tuple[ExplorationStep, ...]
    eta_max: float  # η_lim^max of the returned factor
    lap_time_s: float  # Σ T_k of the returned factor

    @property
    def accepted(self) -> int:
        return sum(s.accepted for s in self.steps)

    def rows(self) -> list[dict[str, Any]]:
        return [asdict(s) for s in self.steps]


def explore(
    rho_e: tuple[float, float, float],
    evaluate: Callable[[tuple[float, float, float]], Evaluation],
    features: FloatArray,
    policy: ExplorationPolicy,
    settings: ExplorationSettings | None = None,
    *,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> ExplorationResult:
    """``settings.passes`` passes over the K segments from ``rho_e`` (module docstring).

    Args:
        rho_e: the current factor (dec, acc, lateral); the reference E0 is ρ_e = 1.
        evaluate: ρ̃ ↦ :class:`Evaluation` (world-model rollouts in the refinement loop).
        features: Γ (K, 3) of :func:`segment_features`.
        policy: π, updated in place after every pass.
        seed: the policy noise's seed.
        progress: called with (steps done, steps in all).
    """
    st = settings or ExplorationSettings()
    K = features.shape[0]
    rng = np.random.default_rng([seed, 4453])
    ref = evaluate((1.0, 1.0, 1.0)).T  # T_k(Γ*_E0)
    rho = _rho3(rho_e)
    current = evaluate(rho)
    steps: list[ExplorationStep] = []
    eta_prev = float(current.eta[-1])
    total = st.passes * K
    for p in range(st.passes):
        states, zs, rewards = [], [], []
        for k in range(K):
            s = np.concatenate((features[k - 1], features[k], [eta_prev]))
            a, z = policy.act(s, st, rng)
            tilde = _rho3(np.minimum(np.asarray(rho) + a, st.rho_max))
            ev = evaluate(tilde)
            eta_k, eta_max = float(ev.eta[k]), float(ev.eta.max())
            r_k = safe_rl_reward(float(ev.T[k]), float(ref[k]), a, eta_k, st)
            ok = eta_max <= st.eta_accept
            if ok:
                rho, current = tilde, ev
            eta_prev = float(current.eta[k])
            steps.append(
                ExplorationStep(
                    k=p * K + k,
                    segment=k,
                    a=(float(a[0]), float(a[1]), float(a[2])),
                    rho_tilde=tilde,
                    T_k=float(ev.T[k]),
                    T_ref=float(ref[k]),
                    eta_k=eta_k,
                    eta_max=eta_max,
                    reward=r_k,
                    accepted=ok,
                )
            )
            states.append(s)
            zs.append(z)
            rewards.append(r_k)
            if progress is not None:
                progress(p * K + k + 1, total)
        policy.update(states, zs, rewards, st)
    return ExplorationResult(
        rho_e=rho,
        steps=tuple(steps),
        eta_max=float(current.eta.max()),
        lap_time_s=float(current.T.sum()),
    )


class SegmentProbe:
    """η_lim,k and T_k of a factor in world-model rollouts: the car on the racing line's
    geometry at the speed profile it would drive under ``line_rho`` ⊙ ρ̃ ⊙ E0 (the deployed
    controller's racing line keeps ρ_line = 0.85 of its envelope), in closed-loop
    rollouts of H_max steps that tile each segment (each started ``lead_s`` early so its
    synthetic history settles, and measured up to the tracking law's preview before its end),
    η_lim,k the largest over the segment's steps.

    Args:
        model: the world model W (``WorldModel``: its dynamics and tracking law).
        geometry: the racing line's geometry (``LineGeometry``).
        E0: the nominal envelope (ρ_e = 1).
        indicator: what the rollout reports as η_lim,k (:data:`INDICATORS`). The default,
            ``alpha_rear``, is the rear axle's slip angle over s_y^th (the tire's peak): the
            rear passing its peak is the loss of control the acceptance rule guards against.
            The rollout's other indicators measure its own tracking law rather than the car:
            the front slip angle and η_stability need the road-wheel angle, which the rollout
            has only as the command (ahead of the model's lagging actuator); η_control is the
            pure-pursuit law's error, not the deployed controller's; η_tire's slip ratio is
            a proxy normalised by the very envelope under test.
    """

    def __init__(
        self,
        model: Any,
        geometry: Any,
        E0: Envelope,
        settings: ExplorationSettings,
        *,
        line_rho: float = 0.85,
        lead_s: float = 1.0,
        indicator: str = "alpha_rear",
        dt: float = 0.1,
    ) -> None:
        from racing.world_model.rollout import WorldState

        if indicator not in INDICATORS:
            raise ValueError(f"indicator must be one of {', '.join(INDICATORS)}, not {indicator!r}")
        self.model, self.geo, self.E0 = model, geometry, E0
        self.st, self.line_rho, self.lead_s = settings, line_rho, lead_s
        self.indicator, self.dt = indicator, dt
        self.seg = segment_index(geometry.N, settings.segments)
        self._WorldState = WorldState
        self._cache: dict[tuple[float, ...], Evaluation] = {}

    def envelope(self, rho: tuple[float, float, float]) -> Envelope:
        return self.E0.scaled(rho_e=rho)

    def __call__(self, rho: tuple[float, float, float]) -> Evaluation:
        key = tuple(round(r, 6) for r in rho)
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache[key] = self._evaluate(rho)
        return hit

    def profile(self, rho: tuple[float, float, float]) -> Any:
        """The racing line's speed profile the car drives under ρ̃ (at ``line_rho`` of
        ρ̃ ⊙ E0; ``racing.planning.raceline.SpeedProfile``, its ``lap_time`` in s)."""
        from racing.planning.raceline import speed_profile

        return speed_profile(self.geo, self.E0.scaled(rho_e=_rho3(self.line_rho * np.asarray(rho))))

    def _evaluate(self, rho: tuple[float, float, float]) -> Evaluation:
        g, K = self.geo, self.st.segments
        E = self.envelope(rho)
        prof = self.profile(rho)
        v = prof.v
        N = v.size
        ds = g.length / N
        dt_pt = 2.0 * ds / (v + np.roll(v, -1))  # time from point i to i+1
        T = np.asarray(np.bincount(self.seg, weights=dt_pt, minlength=K), dtype=np.float64)
        t_cum = np.concatenate(([0.0], np.cumsum(dt_pt)))  # (N+1,)
        lap = t_cum[-1]
        eta = np.zeros(K)
        H = self.model.settings.H_max
        # a window's steps are measured from lead_s on (the synthetic history has settled) to
        # preview_s before its end (beyond, the tracking law previews past the candidate)
        reliable = H * self.dt - self.lead_s - self.model.settings.preview_s
        for k in range(K):
            idx = np.flatnonzero(self.seg == k)
            t_a, t_b = t_cum[idx[0]], t_cum[idx[-1] + 1]
            best = 0.0
            t_w = t_a
            while t_w < t_b - 1e-9:
                t0 = t_w - self.lead_s
                times = t0 + np.arange(0, H + 1) * self.dt
                pts = np.interp(np.mod(times, lap), t_cum, np.arange(N + 1)) % N
                j = np.floor(pts).astype(int) % N
                f = pts - np.floor(pts)
                jn = (j + 1) % N
                L = g.track_length
                ds_c = np.mod(g.s_center[jn] - g.s_center[j] + 0.5 * L, L) - 0.5 * L
                s_c = np.mod(g.s_center[j] + f * ds_c, L)
                lat = (1 - f) * g.l[j] + f * g.l[jn]
                vel = (1 - f) * v[j] + f * v[jn]
                w = self._start(int(j[0]), float(vel[0]), float(prof.a_x[j[0]]))
                cand = np.stack((s_c[1:], lat[1:], vel[1:]), axis=-1)[None]
                F = self.model.rollout(w, cand, E, self.dt)
                t_end = times[1:]
                inside = (t_end >= t_w - 1e-9) & (t_end <= min(t_w + reliable, t_b) + 1e-9)
                series = self._indicator(F)
                if inside.any():
                    best = max(best, float(series[inside].max()))
                t_w += reliable
            eta[k] = best
        return Evaluation(T=T, eta=eta)

    def _indicator(self, F: Any) -> FloatArray:
        """(H,) η_lim,k's series of candidate 0: the named indicator of the futures, or for
        ``alpha`` the slip-angle part of η_tire (the mean |α| of the four tires over s_y^th)
        and for ``alpha_stability`` the larger of that and η_stability."""
        if self.indicator in ("eta_tire", "eta_lim", "eta_stability", "eta_control"):
            return np.asarray(getattr(F, self.indicator)[0])
        lim = self.model.settings.limits
        end = F.ego[0, 1:]
        vx = np.maximum(end[:, 3], 1.0)
        a_f = F.u[0, :, 1] - np.arctan2(end[:, 4] + self.model.l_f * end[:, 5], vx)
        a_r = -np.arctan2(end[:, 4] - self.model.l_r * end[:, 5], vx)
        fade = np.clip(end[:, 3] / lim.v_active, 0.0, 1.0)
        alpha = np.minimum(0.5 * (np.abs(a_f) + np.abs(a_r)) / lim.s_y_th * fade, lim.eta_clip)
        if self.indicator == "alpha":
            return alpha
        if self.indicator == "alpha_rear":
            return np.minimum(np.abs(a_r) / lim.s_y_th * fade, lim.eta_clip)
        return np.maximum(alpha, np.asarray(F.eta_stability[0]))

    def _start(self, i: int, v: float, a_x: float) -> Any:
        """w_t of the car on the line at point i at speed v, steady: its history the same
        state back-propagated, the inputs held (a_x, the geometric steering of κ)."""
        g, dyn = self.geo, self.model.dynamics
        x0 = np.array([g.x[i], g.y[i], g.psi[i], v, 0.0, v * g.kappa[i]])
        k = np.arange(dyn.h - 1, -1, -1, dtype=np.float64) * dyn.dt
        psi = x0[2] - x0[5] * k
        xh = np.tile(x0, (dyn.h, 1))
        xh[:, 0] = x0[0] - v * np.cos(psi) * k
        xh[:, 1] = x0[1] - v * np.sin(psi) * k
        xh[:, 2] = psi
        u = (a_x, math.atan(self.model.settings.wheelbase * g.kappa[i]))
        uh = np.tile(np.asarray(u, dtype=np.float64), (dyn.h, 1))
        return self._WorldState(
            xh, uh, (float(g.s_center[i]), float(g.l[i])), np.zeros((0, 4)), np.zeros(0, np.int64)
        )


def coverage(
    a_x: npt.ArrayLike,
    a_y: npt.ArrayLike,
    v_x: npt.ArrayLike,
    limit: Envelope,
    *,
    speeds: tuple[float, float, float] = (20.0, 70.0, 5.0),
    directions: int = 24,
) -> float:
    """Reachable coverage (Fig. 5b): the share of the true limit's a_x–a_y–v_x region that
    driven samples reach, in [0, 1].

    Speeds are binned from ``speeds[0]`` to ``speeds[1]`` [m/s] in steps of ``speeds[2]``,
    the a_x–a_y plane into ``directions`` sectors; in every (bin, sector) the farthest sample
    is measured as a fraction of the limit's radius in that direction at the bin's centre
    (η_env = 1 of ``limit``), capped at 1; empty cells count 0. The result is the mean over
    the cells, so a car that drives all of its limit in every direction at every speed
    scores 1.
    """
    ax, ay, v = (np.asarray(x, dtype=np.float64).ravel() for x in (a_x, a_y, v_x))
    lo, hi, dv = speeds
    edges = np.arange(lo, hi + 1e-9, dv)
    centres = 0.5 * (edges[:-1] + edges[1:])
    theta = np.arctan2(ay, ax)
    sector = np.floor((theta + math.pi) / (2 * math.pi) * directions).astype(int) % directions
    vbin = np.digitize(v, edges) - 1
    ok = (vbin >= 0) & (vbin < centres.size)
    # the limit's radius along each sector's centre direction at each speed bin
    phi = -math.pi + (np.arange(directions) + 0.5) * 2 * math.pi / directions
    cx, cy = np.cos(phi), np.sin(phi)
    radius = np.zeros((centres.size, directions))
    for b, vc in enumerate(centres):
        # η_env is homogeneous of degree c in the acceleration: the limit's radius along a
        # unit vector u is η(u)^(−1/c)
        vb = np.full(directions, vc)
        eta_unit = limit.eta(cx, cy, vb)
        radius[b] = np.maximum(eta_unit, 1e-12) ** (-1.0 / limit.limits(vb).c)
    reach = np.zeros_like(radius)
    r = np.hypot(ax, ay)
    for b, s, rr in zip(vbin[ok], sector[ok], r[ok], strict=True):
        reach[b, s] = max(reach[b, s], rr)
    return float(np.mean(np.minimum(reach / radius, 1.0)))
