"""The multimodal delta planner (S5.2) and the executable candidate set T_t (S5.3).

Δτ^k = φ^k(w) (eq. supp_delta_traj), τ^k = τ_ref + Δτ^k (eq. supp_candidate_traj), each
scaled by a prescribed speed factor, then R(τ^k, E_t) (eq. supp_regularized_candidate_set).
Delta planners are chosen by name from :data:`DELTA_PLANNERS`: ``"learned"`` is the
transformer φ of :mod:`racing.planning.delta_net`, ``"geometric"`` the fixed manifold:

* K_l = 9 lateral modes: hold (Δl = 0) and smooth offsets to the left and to the right of
  1.5, 3, 5 and 8 m (the last one is "to the edge" once clipped into the track). An offset
  grows as a quintic step over D_m = max(v_0 T_mode, D_mode_min) of track and then holds;
  each mode aims at the *position* clip(l_ref + A) so the candidate, a convex blend of two
  in-track positions, stays inside the track less half a car and the margin.
* 4 longitudinal rows: speed factors 1.10, 1.00, 0.85 of the reference speed, and a
  strong-braking row (ceiling 0: the car brakes as hard as E_t allows along that path).
  9 × 4 = 36 = K. Nine lateral modes rather than twelve because the 15 m of track hold about
  four distinct lanes per side; four speed rows because the S5.5 fallback needs a braking
  candidate, and braking while moving aside is a useful evasive mode on every lateral path.

Paths are built in space, on N nodes along the centerline from the ego's s, so that the
speed replanning (S5.3) sees the geometry whatever the speed; :class:`CandidateSet` holds
them resampled at t + (k+1) Δt as (K, H, 9) rows of ``TRAJECTORY_COLUMNS``
(t, x, y, psi, v, a_x, kappa, s, l).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from racing.geometry import wrap_angle
from racing.planning.decision import Reference, quintic_step, soft_clip
from racing.planning.speed import SpeedPlan, SpeedSettings, replan_speed, resample_in_time
from racing.track import Track
from racing.vehicle.envelope import Envelope
from racing.world_model.rollout import WorldState

__all__ = [
    "DELTA_PLANNERS",
    "CandidateSet",
    "CandidateSettings",
    "DeltaModes",
    "DeltaPlanner",
    "GeometricDeltaPlanner",
    "build_candidates",
    "cross_speed_rows",
    "geometric_lateral",
    "lane_bounds",
    "make_delta_planner",
    "path_geometry",
    "speed_rows",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class CandidateSettings:
    """The geometric delta manifold and the node grid of the paths (S5.2)."""

    amplitudes_m: tuple[float, ...] = (1.5, 3.0, 5.0, 8.0)  # [m] lateral offsets, each side
    speed_factors: tuple[float, ...] = (1.10, 1.00, 0.85)  # [-] prescribed speed factors
    brake_row: bool = True  # [-] add a strong-braking row (ceiling 0) to every lateral mode
    T_mode: float = 1.5  # [s] time (at the current speed) for an offset to reach full size
    D_mode_min: float = 15.0  # [m] shortest distance for an offset to reach full size
    n_nodes: int = 60  # [-] N path nodes for the speed replanning
    reach_factor: float = 1.25  # [-] path length = reach × f_max × reference span + margin
    reach_margin_m: float = 10.0  # [m]
    reach_min_m: float = 30.0  # [m] shortest path
    w_car: float = 1.9  # [m] car width
    edge_margin: float = 0.5  # [m] room to each edge beyond half the car width
    soft_clip_m: float = 0.6  # [m] corner width of the smooth clip of the offset targets
    anchors_m: tuple[float, ...] = (3.0, 8.0)  # [m] fixed offsets beside φ's modes (learned)

    def __post_init__(self) -> None:
        if not self.amplitudes_m or any(a <= 0.0 for a in self.amplitudes_m):
            raise ValueError("CandidateSettings.amplitudes_m must be positive offsets")
        if not self.speed_factors or any(f <= 0.0 for f in self.speed_factors):
            raise ValueError("CandidateSettings.speed_factors must be positive")
        if self.n_nodes < 4:
            raise ValueError("CandidateSettings.n_nodes must be >= 4")
        for name in ("T_mode", "D_mode_min", "reach_factor", "reach_min_m", "w_car"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"CandidateSettings.{name} must be > 0")

    @property
    def K(self) -> int:
        """Candidates: (1 + 2 × amplitudes) × (speed factors + brake row)."""
        return (1 + 2 * len(self.amplitudes_m)) * (len(self.speed_factors) + int(self.brake_row))


@dataclass(frozen=True)
class DeltaModes:
    """Δτ^k of eq. supp_delta_traj on the node grid: lateral offsets and speed ceilings."""

    dl: FloatArray  # (K, N) [m] lateral deviation from τ_ref
    speed_factor: FloatArray  # (K,) [-] 0 for the braking row
    lateral_mode: FloatArray  # (K,) [m] signed nominal amplitude (0 = hold)
    names: tuple[str, ...]  # (K,) e.g. "L3.0x1.00", "hold-brake"
    hold_index: int  # the hold path at speed factor 1
    brake_index: int  # the strong-braking candidate along the hold path (-1: none)


class DeltaPlanner(Protocol):
    """φ(w; θ_φ) of eq. supp_delta_traj: K modes around τ_ref."""

    def modes(
        self, ref: Reference, s_nodes: FloatArray, track: Track, w: WorldState | None = None
    ) -> DeltaModes:
        """The K deviations on the nodes s (N,) [m, unwrapped] for w_t (called once per
        planning cycle: a planner with a history appends w_t to it)."""
        ...

    def reset(self) -> None:
        """Forget the history (a new episode)."""
        ...


def speed_rows(st: CandidateSettings) -> tuple[list[float], list[str]]:
    """The longitudinal rows every lateral mode is crossed with: the speed factors, then the
    strong-braking row (factor 0) if any, and their name suffixes."""
    rows: list[float] = [*st.speed_factors, *([0.0] if st.brake_row else [])]
    names = [f"x{f:.2f}" for f in st.speed_factors] + (["-brake"] if st.brake_row else [])
    return rows, names


class GeometricDeltaPlanner:
    """The fixed geometric manifold of the module docstring."""

    def __init__(self, settings: CandidateSettings | None = None) -> None:
        self.settings = settings or CandidateSettings()

    def reset(self) -> None:
        pass  # no history

    def modes(
        self, ref: Reference, s_nodes: FloatArray, track: Track, w: WorldState | None = None
    ) -> DeltaModes:
        lat, names, amps = geometric_lateral(ref, s_nodes, track, self.settings)
        return cross_speed_rows(lat, names, amps, self.settings)


def geometric_lateral(
    ref: Reference,
    s_nodes: FloatArray,
    track: Track,
    st: CandidateSettings,
    amplitudes_m: tuple[float, ...] | None = None,
) -> tuple[list[FloatArray], list[str], list[float]]:
    """The hold path and the smooth offsets ±a (``amplitudes_m``, default the settings') of
    the module docstring: the deviations (N,) [m], their names and signed amplitudes."""
    s0 = float(s_nodes[0])
    v0 = float(ref.v[0])
    D_m = max(v0 * st.T_mode, st.D_mode_min)
    ramp = quintic_step((s_nodes - s0) / D_m)  # (N,)
    l_ref = ref.l_at(s_nodes)
    lo, hi = lane_bounds(track, s_nodes, st)
    lat, names, amps = [np.zeros_like(l_ref)], ["hold"], [0.0]
    for a in st.amplitudes_m if amplitudes_m is None else amplitudes_m:
        for sa, side in ((a, "L"), (-a, "R")):
            target = soft_clip(l_ref + sa, lo, hi, st.soft_clip_m)
            lat.append(ramp * (target - l_ref))
            names.append(f"{side}{a:g}")
            amps.append(sa)
    return lat, names, amps


def lane_bounds(track: Track, s_nodes: FloatArray, st: CandidateSettings) -> tuple[Any, Any]:
    """(lo, hi) [m]: the lateral positions a path may use at s, inside the edges less half
    the car and the margin."""
    q = track.interp(s_nodes)
    half = 0.5 * st.w_car + st.edge_margin
    return -q.w_right + half, q.w_left - half


def cross_speed_rows(
    lateral: list[FloatArray], names: list[str], modes: list[float], st: CandidateSettings
) -> DeltaModes:
    """Every lateral deviation (N,) [m] (the hold path, Δl = 0, first) crossed with the speed
    rows: (len(lateral) × rows) modes, named ``name + row`` and tagged with ``modes`` (the
    signed nominal offset [m] the selection's tie-break measures)."""
    rows, row_names = speed_rows(st)
    dl, fac, lm, out = [], [], [], []
    for d, n, a in zip(lateral, names, modes, strict=True):
        for f, fn in zip(rows, row_names, strict=True):
            dl.append(d)
            fac.append(f)
            lm.append(a)
            out.append(n + fn)
    i_one = int(np.argmin(np.abs(np.asarray(st.speed_factors) - 1.0)))
    return DeltaModes(
        dl=np.stack(dl),
        speed_factor=np.asarray(fac, dtype=np.float64),
        lateral_mode=np.asarray(lm, dtype=np.float64),
        names=tuple(out),
        hold_index=i_one,
        brake_index=len(rows) - 1 if st.brake_row else -1,
    )


#: delta planners by name: ``factory(settings) -> DeltaPlanner``
DELTA_PLANNERS: dict[str, Callable[[CandidateSettings], DeltaPlanner]] = {
    "geometric": GeometricDeltaPlanner,
}


def make_delta_planner(name: str, settings: CandidateSettings | None = None) -> DeltaPlanner:
    """The delta planner called ``name``; ValueError listing the known names otherwise."""
    import racing.planning.delta_net  # noqa: F401  (registers "learned"; imports us first)

    try:
        factory = DELTA_PLANNERS[name]
    except KeyError:
        known = ", ".join(sorted(DELTA_PLANNERS))
        raise ValueError(f"unknown delta planner {name!r}; known: {known}") from None
    return factory(settings or CandidateSettings())


def path_geometry(
    track: Track, s_nodes: FloatArray, l_nodes: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """World points, arc-length steps, heading and curvature of K Frenet paths.

    Args:
        s_nodes: (N,) centerline s [m]; l_nodes: (K, N) lateral offsets [m].

    Returns:
        x, y (K, N) [m]; ds (K, N−1) [m]; psi (K, N) [rad, unwrapped]; kappa (K, N) [1/m]
        (heading change over the mean of the adjacent steps; the end nodes copy their
        neighbours).
    """
    pose = track.to_cartesian(np.broadcast_to(s_nodes, l_nodes.shape), l_nodes)
    x, y = pose.x, pose.y
    dx, dy = np.diff(x, axis=1), np.diff(y, axis=1)
    ds = np.maximum(np.hypot(dx, dy), 1e-6)
    psi_seg = np.unwrap(np.arctan2(dy, dx), axis=1)  # (K, N-1)
    dpsi = np.diff(psi_seg, axis=1)  # (K, N-2)
    k_in = dpsi / (0.5 * (ds[:, 1:] + ds[:, :-1]))
    kappa = np.concatenate((k_in[:, :1], k_in, k_in[:, -1:]), axis=1)
    psi = np.concatenate(
        (psi_seg[:, :1], 0.5 * (psi_seg[:, 1:] + psi_seg[:, :-1]), psi_seg[:, -1:]), axis=1
    )
    return x, y, ds, psi, kappa


@dataclass(frozen=True)
class CandidateSet:
    """T_t (eq. supp_regularized_candidate_set): K executable candidates.

    ``points`` (K, H, 9) are ``TRAJECTORY_COLUMNS`` at t + (k+1) Δt: t [s], x, y [m], psi
    [rad], v [m/s], a_x [m/s²], kappa [1/m], s [m, wrapped to [0, L)], l [m]. The node-grid
    plan (``s_nodes`` (N,), ``l_nodes`` (K, N), ``speed``) is what the speed replanning saw.
    """

    points: FloatArray  # (K, H, 9)
    s_nodes: FloatArray  # (N,) [m] unwrapped from the ego's s
    l_nodes: FloatArray  # (K, N) [m]
    kappa_nodes: FloatArray  # (K, N) [1/m]
    ds_nodes: FloatArray  # (K, N−1) [m]
    speed: SpeedPlan
    modes: DeltaModes
    s_unwrapped: FloatArray  # (K, H) [m] the s column before wrapping
    dt: float  # [s]

    @property
    def K(self) -> int:
        return int(self.points.shape[0])

    @property
    def H(self) -> int:
        return int(self.points.shape[1])

    def rollout_request(self) -> FloatArray:
        """The (K, H, 3) [s, l, v_x] the world model takes (S5.4)."""
        return np.ascontiguousarray(self.points[..., [7, 8, 4]])

    def eta_env_max(self) -> FloatArray:
        """(K,) the largest η_env of the replanned profile on its nodes."""
        return np.asarray(np.max(self.speed.eta_env, axis=1), dtype=np.float64)


def _speed_ceilings(
    factors: FloatArray, v_ref: FloatArray, s_nodes: FloatArray, v0: float, st: CandidateSettings
) -> FloatArray:
    """(K, N) speed ceilings [m/s]: factor f of τ_ref's speed, reached over the distance
    D_m of the lateral modes (a quintic step from f = 1): every row starts at τ_ref's own
    speed, which starts at v0, so that a slower row does not brake by (1 − f) v0 at once
    and a faster one does not claim (f − 1) v0 it cannot have. The braking row (f = 0) has
    its ceiling 0 from the start (the hardest braking E_t allows)."""
    D_m = max(v0 * st.T_mode, st.D_mode_min)
    ramp = quintic_step((s_nodes - s_nodes[0]) / D_m)  # (N,)
    f = factors[:, None]
    scale = np.where(f == 0.0, 0.0, 1.0 + (f - 1.0) * ramp[None, :])
    return np.asarray(scale * v_ref[None, :], dtype=np.float64)


def build_candidates(
    ref: Reference,
    delta: DeltaPlanner,
    track: Track,
    envelope: Envelope,
    v0: float,
    *,
    settings: CandidateSettings | None = None,
    speed: SpeedSettings | None = None,
    only: npt.ArrayLike | None = None,
    w: WorldState | None = None,
) -> CandidateSet:
    """τ^k = τ_ref + Δτ^k (eq. supp_candidate_traj), replanned under E_t (S5.3).

    Args:
        ref: τ_ref from :func:`~racing.planning.decision.transition` (its H and Δt).
        delta: the delta planner.
        envelope: E_t (already contracted for the safety mode, if any).
        v0: the current speed v_x^0 [m/s].
        only: indices of the modes to keep (e.g. the hold path for the rule planner).
        w: w_t, for a delta planner that reads the world state (``"learned"``).
    """
    st = settings or CandidateSettings()
    dt = float(ref.t[1] - ref.t[0])
    H = ref.H
    s0 = float(ref.s[0])
    f_max = max(st.speed_factors)
    span = max(float(ref.s[-1] - s0), max(v0, 1.0) * H * dt)
    reach = max(st.reach_factor * f_max * span + st.reach_margin_m, st.reach_min_m)
    s_nodes = s0 + np.linspace(0.0, reach, st.n_nodes)
    m = delta.modes(ref, s_nodes, track, w)
    if only is not None:
        keep = np.asarray(only, dtype=np.intp).reshape(-1)
        hold = int(np.nonzero(keep == m.hold_index)[0][0]) if m.hold_index in keep else -1
        brake = int(np.nonzero(keep == m.brake_index)[0][0]) if m.brake_index in keep else -1
        m = DeltaModes(
            dl=m.dl[keep],
            speed_factor=m.speed_factor[keep],
            lateral_mode=m.lateral_mode[keep],
            names=tuple(m.names[i] for i in keep),
            hold_index=hold,
            brake_index=brake,
        )
    l_nodes = ref.l_at(s_nodes)[None, :] + m.dl
    l_nodes[:, 0] = ref.l[0]
    _, _, ds, psi, kappa = path_geometry(track, s_nodes, l_nodes)
    v_ref_nodes = ref.v_at(s_nodes)
    v_cap = _speed_ceilings(m.speed_factor, v_ref_nodes, s_nodes, v0, st)
    plan = replan_speed(ds, kappa, v_cap, v0, envelope, speed)
    t_out = np.arange(1, H + 1, dtype=np.float64) * dt
    ts = resample_in_time(plan, ds, t_out)
    K = l_nodes.shape[0]
    # centerline s at the samples: linear in arc length between nodes
    s_q = ts.interp(np.broadcast_to(s_nodes, (K, s_nodes.size)))
    l_q = ts.interp(l_nodes)
    pose = track.to_cartesian(s_q, l_q)
    psi_q = ts.interp(psi)
    psi_q = wrap_angle(psi_q)
    points = np.stack(
        (
            np.broadcast_to(t_out, (K, H)),
            pose.x,
            pose.y,
            psi_q,
            ts.v,
            ts.a_x,
            ts.interp(kappa),
            track.wrap_s(s_q),
            l_q,
        ),
        axis=-1,
    )
    return CandidateSet(
        points=np.ascontiguousarray(points),
        s_nodes=s_nodes,
        l_nodes=l_nodes,
        kappa_nodes=kappa,
        ds_nodes=ds,
        speed=plan,
        modes=m,
        s_unwrapped=s_q,
        dt=dt,
    )
