"""Speed replanning under the feasible-motion envelope E_t (S5.3, Algorithm alg:speed_planning).

R(τ^k, E_t) of eq. supp_regularized_candidate_set, batched over K candidate paths. Each path
is given on N nodes (the same count for all candidates) by its arc-length increments Δs
(K, N−1) [m], its curvature κ (K, N) [1/m] and a speed ceiling v_cap (K, N) [m/s] (the
candidate's prescribed speed, factor × reference). Node 0 is the car now, at v_x^0.

1. lateral limit: the largest v ≤ min(v_cap, v_max) with v² max(|κ|, ε) ≤ a_y,max(v; E_t)
   (a fixed-point iteration from above: a_y,max grows with v through downforce);
2. forward (traction) pass, h = 0 … N−2: a_x^+ = E_t's a_x available at a_y = v_h² κ_h,
   v_{h+1} ← min(v_{h+1}, √(v_h² + 2 a_x^+ Δs_h));
3. backward (braking) pass, h = N−1 … 2: v_{h−1} ← min(v_{h−1}, v*) with v* the largest
   speed whose braking to v_h over Δs_{h−1} uses no more than the a_x^− available at node
   h−1 *at its own lateral demand* v*² κ_{h−1} — the implicit form of the paper's explicit
   update, solved by two fixed-point steps that bracket v* from below (so the braking point
   itself stays inside E_t, as in racing.planning.raceline);
4. a floor pass, h = 0 … N−2: v_{h+1} ≥ √(v_h² − 2 a_x^− Δs_h) — the car cannot brake
   harder than E_t allows from v_x^0 (the paper's algorithm leaves v_t ← v_x^0 implicit); a
   path whose ceiling lies below this floor is flagged ``feasible = False``;
5. a_x,h = (v_{h+1}² − v_h²) / (2 Δs_h + ε), constant over segment h, so
   η_env(a_x,h, v_h² κ_h, v_h) ≤ 1 at every node of a feasible path;
6. node times t_h from constant acceleration per segment, and :func:`resample_in_time` at a
   fixed Δt ("densify and resample").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from racing.vehicle.envelope import Envelope, EnvelopeTable

__all__ = ["SpeedPlan", "SpeedSettings", "TimeSamples", "replan_speed", "resample_in_time"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


@dataclass(frozen=True)
class SpeedSettings:
    """Settings of R(τ, E_t) (S5.3)."""

    v_max: float = (
        90.0  # [m/s] v_max of Algorithm alg:speed_planning (the Degradation cap lowers it)
    )
    eps_kappa: float = 1e-4  # [1/m] ε under |κ| in the lateral limit
    eps_ds: float = 1e-6  # [m] ε under 2Δs in a_x
    lateral_iterations: int = 6  # [-] fixed-point steps of the lateral limit
    feasible_tol: float = 1e-3  # [m/s] floor above the ceiling by more than this: infeasible
    t_cap: float = 1e3  # [s] node time where the car has stopped (beyond any horizon)
    compiled: bool = True  # [-] steps 2–4 in one compiled loop (planning._jit); False: numpy

    def __post_init__(self) -> None:
        for name in ("v_max", "eps_kappa", "eps_ds", "feasible_tol", "t_cap"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"SpeedSettings.{name} must be > 0")
        if self.lateral_iterations < 1:
            raise ValueError("SpeedSettings.lateral_iterations must be >= 1")


@dataclass(frozen=True)
class SpeedPlan:
    """The replanned speed on the nodes of K paths (S5.3)."""

    v: FloatArray  # (K, N) [m/s] node speeds, v[:, 0] = v_x^0
    a_x: FloatArray  # (K, N−1) [m/s²] constant acceleration over each segment
    a_y: FloatArray  # (K, N) [m/s²] v² κ
    v_lateral: FloatArray  # (K, N) [m/s] the lateral limit (step 1)
    t: FloatArray  # (K, N) [s] node times (t_cap once stopped)
    eta_env: FloatArray  # (K, N−1) [-] η_env(a_x,h, a_y,h, v_h) at the segment starts
    feasible: npt.NDArray[np.bool_]  # (K,) the braking floor never exceeded the lateral limit


def replan_speed(
    ds: npt.ArrayLike,
    kappa: npt.ArrayLike,
    v_cap: npt.ArrayLike,
    v0: float,
    envelope: Envelope,
    settings: SpeedSettings | None = None,
) -> SpeedPlan:
    """R(τ^k, E_t) of Algorithm alg:speed_planning for K paths at once.

    Args:
        ds: (K, N−1) arc-length increments along each path [m], > 0.
        kappa: (K, N) path curvature at the nodes [1/m].
        v_cap: (K, N) speed ceiling [m/s] (the candidate's prescribed speed; 0 = stop).
        v0: current longitudinal speed v_x^0 [m/s] (node 0 of every path).
        envelope: E_t.
        settings: v_max and the numerical constants.
    """
    st = settings or SpeedSettings()
    ds_a = np.maximum(np.asarray(ds, dtype=np.float64), 1e-6)
    kap = np.asarray(kappa, dtype=np.float64)
    cap = np.asarray(v_cap, dtype=np.float64)
    K, N = kap.shape
    if ds_a.shape != (K, N - 1) or cap.shape != (K, N):
        raise ValueError(f"need ds (K, N-1), kappa and v_cap (K, N); got {ds_a.shape}, {cap.shape}")
    env = EnvelopeTable(envelope)
    v0 = max(float(v0), 0.0)
    k_abs = np.maximum(np.abs(kap), st.eps_kappa)
    # the largest |κ| over each segment and around each node: the checks below then bound
    # a_y ≤ max(v_h, v_h+1)² max(|κ_h|, |κ_h+1|) over the whole segment, not only at a node
    k_seg = np.maximum(k_abs[:, 1:], k_abs[:, :-1])  # (K, N-1)
    k_lat = k_abs.copy()
    k_lat[:, 1:] = np.maximum(k_lat[:, 1:], k_seg)
    k_lat[:, :-1] = np.maximum(k_lat[:, :-1], k_seg)

    # 1. lateral limit, from above
    v_lat = np.full((K, N), st.v_max)
    for _ in range(st.lateral_iterations):
        v_lat = np.minimum(v_lat, np.sqrt(env.a_y(v_lat) / k_lat))
    v = np.minimum(np.clip(cap, 0.0, st.v_max), v_lat)
    v[:, 0] = v0
    if st.compiled:
        from racing.planning._jit import speed_passes

        speed_passes(v, np.ascontiguousarray(ds_a), k_seg, env.T, env.dT, env.grid)
    else:
        _speed_passes(v, ds_a, k_seg, env)
    feasible = np.all(v <= v_lat + st.feasible_tol, axis=1)

    # 5. accelerations, utilisation, node times
    a_x = (v[:, 1:] ** 2 - v[:, :-1] ** 2) / (2.0 * ds_a + st.eps_ds)
    a_y = v * v * kap
    eta = envelope.eta(a_x, a_y[:, :-1], v[:, :-1])
    dt_seg = 2.0 * ds_a / np.maximum(v[:, 1:] + v[:, :-1], 1e-9)
    t = np.concatenate((np.zeros((K, 1)), np.cumsum(np.minimum(dt_seg, st.t_cap), axis=1)), axis=1)
    return SpeedPlan(
        v=v,
        a_x=a_x,
        a_y=a_y,
        v_lateral=v_lat,
        t=np.minimum(t, st.t_cap),
        eta_env=eta,
        feasible=feasible,
    )


def _speed_passes(v: FloatArray, ds_a: FloatArray, k_seg: FloatArray, env: EnvelopeTable) -> None:
    """Steps 2–4 of :func:`replan_speed` on v (K, N) in place, batched over the paths."""
    N = v.shape[1]
    # 2. forward (traction) pass: v_h+1 ≤ √(v_h² + 2 Δs_h a_x^+(v_h+1² κ_seg)), implicit in v_h+1
    for h in range(N - 1):
        vh = v[:, h]
        vh2, two_ds, k_h = vh * vh, 2.0 * ds_a[:, h], k_seg[:, h]
        v_exp = np.sqrt(vh2 + two_ds * env.a_x(vh2 * k_h, vh, braking=False))
        cur = np.minimum(v[:, h + 1], v_exp)  # the paper's explicit step: an upper bracket
        up = cur > vh
        if not np.any(up):
            v[:, h + 1] = cur
            continue
        a_y = cur * cur * k_h  # the limits at both ends of the segment (they vary with v)
        a_g = np.minimum(env.a_x(a_y, cur, braking=False), env.a_x(a_y, vh, braking=False))
        g = np.sqrt(vh2 + two_ds * a_g)
        v[:, h + 1] = np.where(up & (cur > g), np.maximum(g, vh), cur)  # g ≤ v*: feasible

    # 3. backward (braking) pass: v_h-1 ≤ √(v_h² + 2 Δs a_x^-(v_h-1² κ_seg)), implicit in v_h-1
    for h in range(N - 1, 1, -1):
        i = h - 1
        vh2, two_ds, k_i = v[:, h] ** 2, 2.0 * ds_a[:, i], k_seg[:, i]
        cur = v[:, i]
        down = cur > v[:, h]
        if not np.any(down):
            continue
        vl = v[:, h]  # the braking limits at the slower end (they shrink with v)
        f_cur = np.sqrt(vh2 + two_ds * env.a_x(cur * cur * k_i, vl, braking=True))
        bad = down & (cur > f_cur)
        if not np.any(bad):
            continue
        u1 = np.minimum(np.sqrt(vh2 + two_ds * env.a_x(vh2 * k_i, vl, braking=True)), cur)
        f_u1 = np.sqrt(vh2 + two_ds * env.a_x(u1 * u1 * k_i, vl, braking=True))  # ≤ v*
        v[:, i] = np.where(bad, np.minimum(cur, f_u1), cur)

    # 4. floor: braking from v_x^0 is bounded too
    for h in range(N - 1):
        vh = v[:, h]
        if np.all(v[:, h + 1] >= vh):
            continue  # nobody brakes here
        a_y = vh * vh * k_seg[:, h]
        a_dec = env.a_x(a_y, vh, braking=True)
        floor = np.sqrt(np.maximum(vh * vh - 2.0 * a_dec * ds_a[:, h], 0.0))
        a_dec = np.minimum(a_dec, env.a_x(a_y, floor, braking=True))  # and at the slower end
        floor = np.sqrt(np.maximum(vh * vh - 2.0 * a_dec * ds_a[:, h], 0.0))
        v[:, h + 1] = np.maximum(v[:, h + 1], floor)


@dataclass(frozen=True)
class TimeSamples:
    """Paths resampled at fixed times (H,) — what :func:`resample_in_time` returns."""

    segment: IntArray  # (K, H) node index h of the segment each time falls in
    fraction: FloatArray  # (K, H) position along that segment by arc length, in [0, 1]
    v: FloatArray  # (K, H) [m/s]
    a_x: FloatArray  # (K, H) [m/s²] the segment's acceleration
    beyond: npt.NDArray[np.bool_]  # (K,) the horizon outran the path's last node

    def interp(self, node_values: npt.ArrayLike) -> FloatArray:
        """A node quantity (K, N) at the sample times, linear in arc length: (K, H)."""
        q = np.asarray(node_values, dtype=np.float64)
        lo = np.take_along_axis(q, self.segment, axis=1)
        hi = np.take_along_axis(q, self.segment + 1, axis=1)
        return np.asarray(lo + self.fraction * (hi - lo), dtype=np.float64)


def resample_in_time(plan: SpeedPlan, ds: npt.ArrayLike, times: npt.ArrayLike) -> TimeSamples:
    """Densify and resample the replanned paths at ``times`` (H,) [s] (Algorithm
    alg:speed_planning, last line), exactly for constant acceleration per segment:
    within segment h, Δs(τ) = v_h τ + ½ a_x,h τ² and v(τ) = v_h + a_x,h τ."""
    ds_a = np.maximum(np.asarray(ds, dtype=np.float64), 1e-6)
    tq = np.asarray(times, dtype=np.float64)
    K, N = plan.v.shape
    H = tq.size
    big = 10.0 * float(plan.t.max() + tq.max() + 1.0)
    rows = np.arange(K, dtype=np.float64)[:, None] * big
    flat = (plan.t + rows).ravel()
    q = (tq[None, :] + rows).ravel()
    idx = np.searchsorted(flat, q, side="right").reshape(K, H) - 1 - np.arange(K)[:, None] * N
    seg = np.clip(idx, 0, N - 2).astype(np.intp)
    t_h = np.take_along_axis(plan.t, seg, axis=1)
    v_h = np.take_along_axis(plan.v, seg, axis=1)
    a_h = np.take_along_axis(plan.a_x, seg, axis=1)
    d_h = np.take_along_axis(ds_a, seg, axis=1)
    tau = np.maximum(tq[None, :] - t_h, 0.0)
    # a decelerating segment ends at v = 0 at most: clamp τ there
    t_stop = np.where(a_h < 0.0, v_h / np.maximum(-a_h, 1e-9), np.inf)
    tau = np.minimum(tau, t_stop)
    frac = np.clip((v_h * tau + 0.5 * a_h * tau * tau) / d_h, 0.0, 1.0)
    v = np.maximum(v_h + a_h * tau, 0.0)
    past = idx > N - 2
    v = np.where(past, plan.v[:, -1:], v)
    beyond = np.any(past, axis=1)
    return TimeSamples(segment=seg, fraction=frac, v=v, a_x=a_h, beyond=beyond)
