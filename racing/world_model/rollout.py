"""Parallel world-model futures F_t of K candidates (S5.4, eqs. supp_parallel_rollout and
supp_parallel_futures), batched over candidates, in numpy.

For every candidate τ^k (a behaviour: per step s, l, v_x) the world model predicts

* the ego's response: the car *tracking* τ^k — a preview (pure-pursuit) steering law and a
  speed law turn the candidate into inputs a_{t:t+H−1}^k = [a_x, δ] at every model step,
  which drive the learned ego dynamics x̂_{t+1} = f_dyn + f_res (S4.1, eq. supp_wm_dyn), so a
  candidate that asks for more than the car can give shows up as tracking error, slip and
  yaw-rate mismatch rather than being followed by fiat;
* the opponents' response, conditioned on that ego future: the interaction model rolled
  out recursively, ŵ_{t:t+H} = W^H(w_t, a_{t:t+H−1}) (S4.2, eq. supp_wm_rollout), or constant
  velocity in Frenet coordinates when no interaction model is loaded;
* per-step feasibility under E_t: η_env of the predicted body accelerations
  (eq. supp_eta_env_explicit) and the hybrid η_lim = max(η_tire, η_control, η_stability)
  (S3.2) of the predicted state.

Shapes: K candidates, H steps of ``dt`` (candidate index k ↔ time t + (k + 1) dt; outputs
have H + 1 rows, row 0 = now), J ≤ 4 opponents. Units SI; frames per docs/conventions.md.

The kernels are numpy snapshots of the torch models (``EgoDynamicsModel.kernel()``,
``InteractionModel.kernel()``): torch's per-operation cost (~5 µs here) is five times
numpy's, and a rollout is a few thousand tiny operations. With those kernels the two
recursive loops (closed-loop tracking through f_dyn + f_res, the interaction transition)
run compiled (``racing.world_model._jit``, numba), per candidate instead of one numpy
operation per equation; ``compiled=False`` keeps the numpy loops they are tested against.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from racing.track import Track
from racing.vehicle.envelope import Envelope
from racing.world_model.limits import LimitSettings, eta_control, eta_stability, eta_tire

__all__ = [
    "DynamicsStepper",
    "Futures",
    "InteractionPredictor",
    "RolloutSettings",
    "WorldModel",
    "WorldState",
    "frenet_velocity",
]

FloatArray = npt.NDArray[np.float64]


class DynamicsStepper(Protocol):
    """What the rollout needs of the ego-dynamics kernel (``EgoDynamicsModel.kernel()``)."""

    dt: float  # [s] model step
    h: int  # [steps] history length

    def start(self, x_hist: FloatArray, u_hist: FloatArray) -> Any:
        """Carry from histories x (B, h, 6) and u (B, h, 2)."""
        ...

    def step(self, carry: Any, u: FloatArray) -> tuple[Any, FloatArray]:
        """(carry, x_next (B, 6)) after holding u (B, 2) for ``dt``."""
        ...


class InteractionPredictor(Protocol):
    """What the rollout needs of the interaction kernel (``InteractionModel.kernel()``)."""

    dt: float  # [s] step

    def rollout(
        self,
        ego_future: FloatArray,
        opponents: FloatArray,
        present: npt.NDArray[np.bool_],
        track_length: float,
        accel: FloatArray | None = None,
    ) -> FloatArray:
        """(B, J, H+1, 4) from ego_future (B, H+1, 4), opponents (B, J, 4), present (B, J)
        and the opponents' observed accelerations accel (B, J) [m/s²]."""
        ...


def frenet_velocity(
    vx: npt.ArrayLike, vy: npt.ArrayLike, dpsi: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """(v_s, v_l): body velocity (vx, vy) [m/s] turned by the heading relative to the track
    tangent ``dpsi`` = ψ − ψ_track [rad] (speed along and across the centerline)."""
    c, s = np.cos(dpsi), np.sin(dpsi)
    vx_a, vy_a = np.asarray(vx, dtype=np.float64), np.asarray(vy, dtype=np.float64)
    return vx_a * c - vy_a * s, vx_a * s + vy_a * c


@dataclass(frozen=True)
class RolloutSettings:
    """Limits of a request and the tracking law that turns a candidate into inputs."""

    K_max: int = 64  # [-] most candidates in one request (the planner sends 36)
    H_max: int = 60  # [steps] longest horizon in one request (the planner: 30 of 0.1 s)
    J_max: int = 4  # [-] most opponents predicted (the nearest by |Δs| are kept)
    dt_min: float = 0.05  # [s] shortest candidate step
    dt_max: float = 0.5  # [s] longest candidate step
    preview_s: float = 0.5  # [s] pure-pursuit preview time T_p (look-ahead v T_p)
    preview_min_m: float = 8.0  # [m] shortest look-ahead distance
    k_v: float = 2.0  # [1/s] speed feedback gain of the speed law
    a_x_min: float = -40.0  # [m/s²] command bounds (the car's, not the envelope's)
    a_x_max: float = 15.0  # [m/s²]
    delta_max: float = 0.35  # [rad] road-wheel angle bound (the plant's)
    wheelbase: float = 3.0  # [m] L of the pure-pursuit law
    # the speed law's a_x stays inside E_t's friction ellipse at the car's a_y = v_x r, as
    # the deployed controller's does (it tracks under E_t, S6): a car cornering at the
    # limit gets little throttle, where an unlimited law spins the model (docs/world_model.md)
    friction_limited: bool = True
    friction_floor: float = 0.1  # [-] of a_x,acc / a_x,dec left at |a_y| ≥ a_y,max
    friction_dv: float = 1.0  # [m/s] speed step of the E_t table the law reads
    limits: LimitSettings = field(default_factory=LimitSettings)  # S3.2 thresholds

    def __post_init__(self) -> None:
        for name in ("K_max", "H_max", "J_max"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"RolloutSettings.{name} must be an int >= 1, got {v!r}")
        if not (0.0 < self.dt_min <= self.dt_max):
            raise ValueError("need 0 < dt_min <= dt_max")
        if not 0.0 <= self.friction_floor <= 1.0:
            raise ValueError("RolloutSettings.friction_floor must be in [0, 1]")
        names = ("preview_s", "preview_min_m", "k_v", "delta_max", "wheelbase", "a_x_max")
        for name in (*names, "friction_dv"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"RolloutSettings.{name} must be > 0")
        if not self.a_x_min < 0.0:
            raise ValueError("RolloutSettings.a_x_min must be < 0")


@dataclass(frozen=True)
class WorldState:
    """w_t as the rollout needs it.

    ``x_hist`` / ``u_hist`` are the ego's last h states and inputs at the dynamics model's
    step (oldest first; ``u_hist[j]`` led to ``x_hist[j]``), in the model's convention
    ``[x, y, ψ, vx, vy, r]`` and ``[a_x, δ]``. ``ego_frenet`` is (s, l) now; ``opponents``
    (J, 4) are s, l, v_s, v_l of the tracked opponents with their ``ids`` (J,), and
    ``accel`` (J,) their observed along-track accelerations a_obs [m/s²] (their history,
    ``dataset.observed_acceleration``; ``None``: no history, zeros).
    """

    x_hist: FloatArray  # (h, 6)
    u_hist: FloatArray  # (h, 2)
    ego_frenet: tuple[float, float]  # [m] s, l
    opponents: FloatArray  # (J, 4)
    ids: npt.NDArray[np.int64]  # (J,)
    accel: FloatArray | None = None  # (J,) [m/s²]

    def opponent_accel(self) -> FloatArray:
        """(J,) a_obs [m/s²], zeros where no history was given."""
        n = np.asarray(self.ids).reshape(-1).shape[0]
        if self.accel is None:
            return np.zeros(n)
        a = np.asarray(self.accel, dtype=np.float64).reshape(-1)
        if a.shape[0] != n:
            raise ValueError(f"{a.shape[0]} opponent accelerations but {n} ids")
        return a

    @property
    def x(self) -> FloatArray:
        """The current ego state (6,)."""
        return self.x_hist[-1]


@dataclass(frozen=True)
class Futures:
    """F_t: the predicted futures of K candidates (eq. supp_parallel_futures)."""

    dt: float  # [s] step
    ego: FloatArray  # (K, H+1, 6) x, y, ψ, vx, vy, r
    ego_frenet: FloatArray  # (K, H+1, 2) s (unwrapped from now), l
    opponent_ids: npt.NDArray[np.int64]  # (J,)
    opponents: FloatArray  # (K, J, H+1, 4) s, l, v_s, v_l (s unwrapped)
    u: FloatArray  # (K, H, 2) mean tracking-law input over each step: a_x, δ
    a: FloatArray  # (K, H, 2) predicted body a_x, a_y over each step [m/s²]
    eta_env: FloatArray  # (K, H) [-]
    eta_lim: FloatArray  # (K, H) [-]
    eta_tire: FloatArray  # (K, H) [-]
    eta_control: FloatArray  # (K, H) [-]
    eta_stability: FloatArray  # (K, H) [-]
    compute_ms: float  # [ms] wall time of the rollout


class WorldModel:
    """W^H of eq. supp_parallel_rollout over a batch of candidates.

    Args:
        dynamics: the ego-dynamics kernel.
        track: the circuit (Frenet ↔ Cartesian).
        interaction: the interaction kernel; None: constant velocity.
        settings: request limits and the tracking law.
        lf_lr: CG-to-axle distances (l_f, l_r) [m] for the slip angles of η_tire.
        compiled: run the closed loop of a ``DynamicsKernel`` compiled (``_jit``); False:
            the numpy kernel step by step (the reference it is tested against).
    """

    def __init__(
        self,
        dynamics: DynamicsStepper,
        track: Track,
        interaction: InteractionPredictor | None = None,
        settings: RolloutSettings | None = None,
        *,
        lf_lr: tuple[float, float] = (1.65, 1.35),
        compiled: bool = True,
    ) -> None:
        self.dynamics = dynamics
        self.track = track
        self.interaction = interaction
        self.settings = settings or RolloutSettings()
        self.l_f, self.l_r = float(lf_lr[0]), float(lf_lr[1])
        self.compiled = compiled

    # ---- validation -------------------------------------------------------------------------
    def check_request(self, candidates: npt.ArrayLike, dt: float) -> FloatArray:
        """The candidates as a (K, H, 3) float array; ValueError saying what is wrong."""
        st = self.settings
        c = np.asarray(candidates, dtype=np.float64)
        if c.ndim != 3 or c.shape[2] != 3:
            raise ValueError(f"candidates must have shape (K, H, 3) [s, l, v_x], got {c.shape}")
        K, H = c.shape[0], c.shape[1]
        if K < 1 or H < 1:
            raise ValueError(f"need at least one candidate of one step, got K={K}, H={H}")
        if st.K_max < K or st.H_max < H:
            raise OverflowError(f"K={K}, H={H} exceed the limits K ≤ {st.K_max}, H ≤ {st.H_max}")
        if not np.all(np.isfinite(c)):
            raise ValueError("candidates contain NaN or infinite values")
        if not (math.isfinite(dt) and st.dt_min <= dt <= st.dt_max):
            raise ValueError(f"dt must be in [{st.dt_min}, {st.dt_max}] s, got {dt}")
        ratio = dt / self.dynamics.dt
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(f"dt={dt} s must be a multiple of the model step {self.dynamics.dt}")
        if np.any(c[..., 2] < 0.0) or np.any(c[..., 2] > 120.0):
            raise ValueError("candidate speeds must lie in [0, 120] m/s")
        half = 0.5 * self.track.L
        if np.any(np.abs(c[..., 1]) > 50.0):
            raise ValueError("candidate lateral offsets must lie within ±50 m of the centerline")
        if np.any(np.abs(np.diff(np.unwrap(c[..., 0], period=self.track.L), axis=1)) > half):
            raise ValueError("candidate s jumps by more than half a lap between steps")
        return c

    # ---- the rollout ------------------------------------------------------------------------
    def rollout(
        self, w: WorldState, candidates: npt.ArrayLike, envelope: Envelope, dt: float = 0.1
    ) -> Futures:
        """F_t for candidates (K, H, 3) [s, l, v_x] of step ``dt`` [s] from w_t under E_t."""
        t0 = time.perf_counter()
        st = self.settings
        c = self.check_request(candidates, dt)
        K, H = c.shape[0], c.shape[1]
        L = self.track.L
        dyn = self.dynamics
        n_sub = round(dt / dyn.dt)
        dt_m = dyn.dt
        x0 = np.asarray(w.x, dtype=np.float64)

        # candidate with "now" prepended, s unwrapped around the ego's s
        s_now, l_now = w.ego_frenet
        cs = np.unwrap(c[..., 0], period=L, axis=1)
        cs += np.round((s_now - cs[:, :1]) / L) * L
        cs_full = np.concatenate((np.full((K, 1), s_now), cs), axis=1)  # (K, H+1)
        cl_full = np.concatenate((np.full((K, 1), l_now), c[..., 1]), axis=1)
        cv_full = np.concatenate((np.full((K, 1), math.hypot(x0[3], x0[4])), c[..., 2]), axis=1)

        # references at every model step j (time (j) dt_m): speed now and next, preview point
        n_steps = H * n_sub
        t_steps = np.arange(n_steps + 1) * dt_m  # (n+1,)
        grid = np.arange(H + 1) * dt
        v_ref = _interp_rows(t_steps, grid, cv_full)  # (K, n+1)
        t_prev = t_steps[:-1] + st.preview_s
        s_prev = _interp_rows(t_prev, grid, cs_full, extrapolate=True)
        l_prev = _interp_rows(t_prev, grid, cl_full)
        target = self.track.to_cartesian(s_prev, l_prev)
        tx, ty = target.x, target.y  # (K, n)

        # closed-loop tracking through the learned dynamics
        # speed law: feed-forward along the reference plus feedback, precomputed where it can be
        a_ff = np.diff(v_ref, axis=1) / dt_m + st.k_v * v_ref[:, :-1]  # (K, n)
        fric = self._friction_table(envelope)
        if self.compiled and hasattr(dyn, "fused"):  # a DynamicsKernel
            xs, us = self._closed_loop_compiled(dyn, w, tx, ty, a_ff, fric)
        else:
            xs, us = self._closed_loop(w, tx, ty, a_ff, fric)

        # down to the candidate steps
        ego = xs[:, ::n_sub]  # (K, H+1, 6)
        u_mean = us.reshape(K, H, n_sub, 2).mean(axis=2)
        acc = _body_accelerations(xs, dt_m).reshape(K, H, n_sub, 2).mean(axis=2)

        # ego in Frenet coordinates, linearised about the candidate's own point at that time
        cand_pose = self.track.to_cartesian(cs_full, cl_full)
        ex, ey = ego[..., 0] - cand_pose.x, ego[..., 1] - cand_pose.y
        cp, sp = np.cos(cand_pose.psi), np.sin(cand_pose.psi)
        e_lon = cp * ex + sp * ey
        e_lat = -sp * ex + cp * ey
        kappa = self.track.interp(cs_full).kappa
        ego_s = cs_full + e_lon / np.maximum(1.0 - kappa * cl_full, 0.2)
        ego_l = cl_full + e_lat
        ego_frenet = np.stack((ego_s, ego_l), axis=-1)
        psi_track = cand_pose.psi
        v_s, v_l = frenet_velocity(ego[..., 3], ego[..., 4], ego[..., 2] - psi_track)

        # opponents, conditioned on the ego's future
        opp, ids, present, accel = self._opponents(w, K)
        if opp.shape[1] == 0:
            opp_future = np.zeros((K, 0, H + 1, 4))
        elif self.interaction is None or abs(self.interaction.dt - dt) > 1e-9:
            from racing.world_model.interaction import constant_velocity  # (imports torch)

            opp_future = constant_velocity(opp, H, dt)
        else:
            ego_future = np.stack((ego_s, ego_l, v_s, v_l), axis=-1)
            opp_future = self.interaction.rollout(ego_future, opp, present, L, accel)

        # feasibility per step (state at the end of each step, inputs over it)
        end = ego[:, 1:]
        vx_e = np.maximum(end[..., 3], 1.0)
        eta_env = envelope.eta(acc[..., 0], acc[..., 1], vx_e)
        alpha_f = u_mean[..., 1] - np.arctan2(end[..., 4] + self.l_f * end[..., 5], vx_e)
        alpha_r = -np.arctan2(end[..., 4] - self.l_r * end[..., 5], vx_e)
        lim = envelope.limits(vx_e)
        ax_cap = np.where(acc[..., 0] >= 0.0, lim.a_x_acc, lim.a_x_dec)
        s_x = st.limits.s_x_th * np.abs(acc[..., 0]) / np.maximum(ax_cap, 1e-3)
        # a car that barely moves cannot lose control, and slip angles and r^des are
        # ill-conditioned as v_x → 0: below v_active they fade out linearly to 0 at rest
        fade = np.clip(end[..., 3] / st.limits.v_active, 0.0, 1.0)
        s_x4 = np.repeat(s_x[..., None], 4, axis=-1)
        s_y4 = np.stack((alpha_f, alpha_f, alpha_r, alpha_r), axis=-1) * fade[..., None]
        e_tire = eta_tire(s_x4, s_y4, st.limits)
        # e_y^trk is the cross-track error (the candidate's l at the ego's own s, as a
        # tracking controller measures it: a car running late on a lane change is not off
        # its path); e_v^trk the speed error at the same time
        e_y = ego_l[:, 1:] - _at_s(ego_s[:, 1:], cs_full, cl_full)
        e_ctrl = eta_control(e_y, end[..., 3] - cv_full[:, 1:], st.limits)
        e_stab = eta_stability(end[..., 5], vx_e, u_mean[..., 1], st.limits) * fade
        e_lim = np.maximum(np.maximum(e_tire, e_ctrl), e_stab)
        return Futures(
            dt=dt,
            ego=ego,
            ego_frenet=ego_frenet,
            opponent_ids=ids,
            opponents=opp_future,
            u=u_mean,
            a=acc,
            eta_env=eta_env,
            eta_lim=e_lim,
            eta_tire=e_tire,
            eta_control=e_ctrl,
            eta_stability=e_stab,
            compute_ms=(time.perf_counter() - t0) * 1e3,
        )

    def _law(self) -> tuple[float, ...]:
        """The tracking law's constants (``_jit.LAW``)."""
        st = self.settings
        return (
            2.0 * st.wheelbase,
            st.limits.K,
            st.preview_min_m**2,
            st.delta_max,
            st.k_v,
            st.a_x_min,
            st.a_x_max,
            st.friction_dv,
            st.friction_floor,
        )

    def _friction_table(self, envelope: Envelope) -> FloatArray:
        """E_t's a_x,acc, a_x,dec, a_y,max and c (G, 4) at v = 0, dv, …, 120 m/s, which the
        speed law interpolates; with ``friction_limited`` off, limits that never bind."""
        st = self.settings
        v = np.arange(0.0, 120.0 + 0.5 * st.friction_dv, st.friction_dv)
        if not st.friction_limited:
            return np.column_stack([np.full((v.size, 3), 1e9), np.full(v.size, 2.0)])
        lim = envelope.limits(v)
        return np.ascontiguousarray(np.column_stack((lim.a_x_acc, lim.a_x_dec, lim.a_y, lim.c)))

    def _closed_loop(
        self, w: WorldState, tx: FloatArray, ty: FloatArray, a_ff: FloatArray, fric: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Tracking law + ``dynamics.step`` per model step, batched over the K candidates:
        states xs (K, n+1, 6) and inputs us (K, n, 2) for preview points tx, ty (K, n),
        speed feed-forward a_ff (K, n) and the friction table (``_friction_table``)."""
        K, n_steps = tx.shape
        Lw2, K_us, ld2_min, delta_max, k_v, a_x_min, a_x_max, dv, floor = self._law()
        xh = np.broadcast_to(w.x_hist, (K, *w.x_hist.shape)).copy()
        uh = np.broadcast_to(w.u_hist, (K, *w.u_hist.shape)).copy()
        carry = self.dynamics.start(xh, uh)
        xs = np.empty((K, n_steps + 1, 6))
        us = np.empty((K, n_steps, 2))
        xs[:, 0] = np.asarray(w.x, dtype=np.float64)
        x = xs[:, 0]
        for j in range(n_steps):
            vx = x[:, 3]
            dx, dy = tx[:, j] - x[:, 0], ty[:, j] - x[:, 1]
            yb = np.cos(x[:, 2]) * dy - np.sin(x[:, 2]) * dx
            # arc through the preview point, with the steady-state understeer K v² (S3.2)
            tan_d = Lw2 * yb / np.maximum(dx * dx + dy * dy, ld2_min) * (1.0 + K_us * vx * vx)
            u = us[:, j]
            u[:, 1] = np.minimum(np.maximum(np.arctan(tan_d), -delta_max), delta_max)
            lo, hi = _friction_bounds(vx, x[:, 5], fric, dv, floor)
            lo, hi = np.maximum(lo, a_x_min), np.minimum(hi, a_x_max)
            u[:, 0] = np.minimum(np.maximum(a_ff[:, j] - k_v * vx, lo), hi)
            carry, x = self.dynamics.step(carry, u)
            xs[:, j + 1] = x
        return xs, us

    def _closed_loop_compiled(
        self,
        dyn: Any,
        w: WorldState,
        tx: FloatArray,
        ty: FloatArray,
        a_ff: FloatArray,
        fric: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """:meth:`_closed_loop` for the numpy kernel, in one compiled loop (``_jit``). The
        history is the same for every candidate: its carry is computed once."""
        from racing.world_model._jit import closed_loop

        K = tx.shape[0]
        fd = dyn.fused()
        x0, a0, up0, f0 = dyn.start_arrays(w.x_hist[None], w.u_hist[None])
        rep = (K, 1)
        return closed_loop(
            np.tile(x0, rep),
            np.tile(a0, rep),
            np.tile(up0, rep),
            np.tile(f0, (K, 1, 1)),
            np.ascontiguousarray(tx),
            np.ascontiguousarray(ty),
            np.ascontiguousarray(a_ff),
            np.array(self._law()),
            fric,
            fd.prm,
            fd.w_delay,
            fd.feat_scale,
            fd.io_scale,
            fd.bound,
            fd.wts,
            fd.bs,
            fd.tire_sat,
            fd.act_lag,
            fd.use_res,
        )

    @property
    def controls_max(self) -> int:
        """Most inputs :meth:`predict_ego` takes: the longest candidate horizon's worth."""
        return round(self.settings.H_max * self.settings.dt_max / self.dynamics.dt)

    def predict_ego(self, w: WorldState, u_future: npt.ArrayLike) -> FloatArray:
        """Open-loop ego prediction under given inputs u (H, 2) at the model step: (H+1, 6)."""
        u = np.asarray(u_future, dtype=np.float64)
        if u.ndim != 2 or u.shape[1] != 2 or u.shape[0] < 1:
            raise ValueError(f"controls must have shape (H, 2) [a_x, δ], got {u.shape}")
        if u.shape[0] > self.controls_max:
            raise OverflowError(f"H={u.shape[0]} exceeds the limit {self.controls_max}")
        if not np.all(np.isfinite(u)):
            raise ValueError("controls contain NaN or infinite values")
        if np.any(u[:, 0] < -60.0) or np.any(u[:, 0] > 30.0) or np.any(np.abs(u[:, 1]) > 0.6):
            raise ValueError("controls must lie in a_x ∈ [−60, 30] m/s², δ ∈ [−0.6, 0.6] rad")
        carry = self.dynamics.start(w.x_hist[None], w.u_hist[None])
        out = [np.asarray(w.x, dtype=np.float64)]
        for k in range(u.shape[0]):
            carry, x = self.dynamics.step(carry, u[None, k])
            out.append(x[0])
        return np.stack(out)

    def _opponents(
        self, w: WorldState, K: int
    ) -> tuple[FloatArray, npt.NDArray[np.int64], npt.NDArray[np.bool_], FloatArray]:
        """The J ≤ J_max nearest opponents (by |Δs|), s unwrapped to the ego's lap, for K
        candidates: states (K, J, 4), ids (J,), present (K, J), a_obs (K, J)."""
        o = np.asarray(w.opponents, dtype=np.float64).reshape(-1, 4)
        ids = np.asarray(w.ids, dtype=np.int64).reshape(-1)
        if o.shape[0] != ids.shape[0]:
            raise ValueError(f"{o.shape[0]} opponents but {ids.shape[0]} ids")
        ds = self.track.delta_s(o[:, 0], w.ego_frenet[0])
        keep = np.argsort(np.abs(ds), kind="stable")[: self.settings.J_max]
        o = o[keep].copy()
        o[:, 0] = w.ego_frenet[0] + ds[keep]
        opp = np.broadcast_to(o, (K, *o.shape)).copy()
        accel = np.broadcast_to(w.opponent_accel()[keep], (K, o.shape[0])).copy()
        return opp, ids[keep], np.ones((K, o.shape[0]), dtype=bool), accel


def _friction_bounds(
    vx: FloatArray, r: FloatArray, fric: FloatArray, dv: float, floor: float
) -> tuple[FloatArray, FloatArray]:
    """The speed law's a_x bounds (lo, hi) [m/s²] (K,) inside E_t's friction ellipse at the
    lateral acceleration v_x r: ±a_x,dec/acc (1 − (|v_x r| / a_y,max)^c)^(1/c), never below
    ``floor`` of the straight-line capacity; E_t from the table ``fric`` (G, 4) of step
    ``dv`` [m/s] (``_jit._friction_bounds`` does the same per candidate)."""
    G = fric.shape[0]
    q = np.nan_to_num(np.minimum(np.maximum(vx / dv, 0.0), G - 1.0))
    i = np.minimum(q.astype(np.int64), G - 2)
    f = (q - i)[:, None]
    lim = fric[i] + f * (fric[i + 1] - fric[i])  # (K, 4)
    u = np.minimum(np.abs(vx * r) / lim[:, 2], 1.0)
    c = lim[:, 3]
    frac = np.maximum((1.0 - u**c) ** (1.0 / c), floor)
    return -lim[:, 1] * frac, lim[:, 0] * frac


def _interp_rows(
    t: FloatArray, grid: FloatArray, values: FloatArray, *, extrapolate: bool = False
) -> FloatArray:
    """Row-wise linear interpolation of values (K, G) on ``grid`` (G,) at times t (n,).

    Clamped at the ends, or (``extrapolate``) continued along the last segment.
    """
    g = grid.size
    idx = np.clip(np.searchsorted(grid, t, side="right") - 1, 0, g - 2)
    w = (t - grid[idx]) / (grid[idx + 1] - grid[idx])
    if not extrapolate:
        w = np.clip(w, 0.0, 1.0)
    lo, hi = values[:, idx], values[:, idx + 1]
    return np.asarray(lo + w * (hi - lo), dtype=np.float64)


def _at_s(s: FloatArray, grid_s: FloatArray, values: FloatArray) -> FloatArray:
    """Row-wise values (K, G) given along s grid_s (K, G), non-decreasing, at s (K, n)."""
    out = np.empty_like(s)
    for k in range(s.shape[0]):
        out[k] = np.interp(s[k], grid_s[k], values[k])
    return out


def _body_accelerations(xs: FloatArray, dt: float) -> FloatArray:
    """(a_x, a_y) (K, n, 2) over the steps of xs (K, n+1, 6): v̇ − ω × v at the mid-point."""
    v0, v1 = xs[:, :-1, 3:6], xs[:, 1:, 3:6]
    vm = 0.5 * (v0 + v1)
    dv = (v1[..., :2] - v0[..., :2]) / dt
    a_x = dv[..., 0] - vm[..., 1] * vm[..., 2]
    a_y = dv[..., 1] + vm[..., 0] * vm[..., 2]
    return np.stack((a_x, a_y), axis=-1)
