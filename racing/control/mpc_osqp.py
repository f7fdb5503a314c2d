"""Linear time-varying MPC on OSQP: the ``osqp_mpc`` alternative to CiLQR (S6).

Same problem as the CiLQR of S6.3–S6.5 — track x_ref with the single-track model (eq.
supp_dyn_system, linear tires) inside the road, the actuator boxes and the g-g-v envelope
E_t — posed as one sparse convex QP per linearisation instead of barrier costs. The full
formulation, settings table and measured solve times are in ``docs/mpc_osqp.md``.

State x = [X, Y, ψ, v_x, v_y, r] (eq. supp_control_state), input u = [a_x, δ]
(eq. supp_control_input); frames and signs per ``docs/conventions.md``.

**Linearisation.** Around a nominal (x̄_k, ū_k) — the previous cycle's solution shifted by
one step, or, with none, u_ref clamped to the input limits and rolled out from x_0 — the
Euler dynamics of eq. supp_euler (with ``substeps`` Euler steps per Δt) become

    x_{k+1} ≈ A_k x_k + B_k u_k + g_k,   g_k = f_d(x̄_k, ū_k) − A_k x̄_k − B_k ū_k,

with A_k, B_k of eq. supp_discrete_jacobians. The QP is written in the deviations
δx_k = x_k − x̄_k, δu_k = u_k − ū_k (small numbers whatever the track coordinates, so OSQP's
absolute tolerances mean the same everywhere):

    δx_{k+1} = A_k δx_k + B_k δu_k + d_k,   d_k = f_d(x̄_k, ū_k) − x̄_{k+1},   δx_0 = x_0 − x̄_0.

**Decision variables** z = [δx_0 … δx_H (6(H+1)), δu_0 … δu_{H−1} (2H), s̃_1 … s̃_H (3H)]
with s_k = σ ⊙ s̃_k = (s_road, s_v, s_env) ≥ 0 the slacks of the soft constraints at step k
(σ_i = 1/max(ρ1_i, √ρ2_i, 1), so that the slack's gradient in the QP is O(1) and does not
dominate OSQP's relative tolerance).

**Cost** (no ½; e_k = x_k − x_ref,k, t̂ = (n_y, −n_x) the tangent of the road normal n̂)::

    J = Σ_{k=1}^{H} w_k [ q_lat (n̂_k·e_p)² + q_lon (t̂_k·e_p)² + q_ψ e_ψ² + q_v e_vx²
                         + q_vy e_vy² + q_r e_r² ]                  w_k = 1, w_H = terminal_scale
      + Σ_{k=0}^{H−1} [ ‖u_k − u_ref,k‖²_R + ‖Δu_k‖²_P ]            Δu_0 = u_0 − u_prev
      + Σ_{k=1}^{H} Σ_i ( ρ1_i s_i,k + ρ2_i s_i,k² )

**Constraints** (Table supp_box_constraints, S6.4), k = 1 … H unless noted:

- dynamics: the linearised equalities above (6(H+1) rows);
- inputs: a_min ≤ a_x,k ≤ a_max, |δ_k| ≤ δ_max (k = 0 … H−1), hard;
- steering rate: |δ_k − δ_{k−1}| ≤ δ̇_max Δt with δ_{−1} = δ_prev (k = 0 … H−1), hard;
- road: d_min,k − s_road ≤ n̂_k·(p_k − p_ref,k) ≤ d_max,k + s_road for k ≥ road_first_step;
- speed: v_min − s_v ≤ v_x,k ≤ min(v_max, problem.v_max) + s_v;
- envelope: with a_y ≈ v_x r linearised at (v̄_x, r̄) and a_x = a_x,k−1 (the pairing
  c(x_k, u_{k−1}) of eq. supp_barrier_cost), the point (a_x, a_y) must lie in an inscribed
  M-gon of the super-ellipse of E_t at v̄_x,k (:meth:`OsqpMPC._envelope_rows`): its
  vertices are on the boundary, so the polygon is *inside* the envelope, and one of them is
  on the ray through the operating point, so it is exact there and conservative by the
  chord sag elsewhere. Each side j is a row ``g_j · (a_x, a_y) − s_env ≤ 1``. A step's rows
  are switched off (bounds ±∞) where v̄_x < env_v_thr (S6.5) or where neither the nominal
  nor the reference comes within env_screen_eta of the limit: inactive rows still slow
  ADMM down (their ρ damps the yaw rate), off rows cost nothing.

**Fixed sparsity.** The constraint matrix and the Hessian are assembled once per horizon
length H with every structurally non-zero entry (dense 6×6 A_k and 6×2 B_k blocks) and
only their values change: each cycle calls ``OSQP.update(Px=, Ax=, q=, l=, u=)`` and warm
starts from the shifted primal (δ = 0 is the shifted previous solution) and shifted duals.
The returned prediction is the nonlinear rollout of the returned (clamped) inputs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from types import SimpleNamespace

import numpy as np
import numpy.typing as npt
import osqp
import scipy.sparse as sp

from racing.vehicle.single_track import (
    SingleTrackParams,
    euler_substeps,
    jacobians_batch,
    rollout,
    step,
)

from .base import ControlProblem, ControlSolution

__all__ = ["MPCSettings", "OsqpMPC"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

NX = 6  # state size
NU = 2  # input size
NS = 3  # slacks per step: road, speed, envelope
_INF = math.inf
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class MPCSettings:
    """Weights, limits and solver options of :class:`OsqpMPC` (``docs/mpc_osqp.md``)."""

    # --- tracking weights, per step (eq. supp_tracking_cost's Q) ---
    q_lat: float = 20.0  # [1/m²] lateral error n̂·(p − p_ref)
    q_lon: float = 0.05  # [1/m²] longitudinal error t̂·(p − p_ref), much smaller than q_lat
    q_psi: float = 50.0  # [1/rad²] heading error ψ − ψ_ref
    q_v: float = 0.5  # [s²/m²] speed error v_x − v_ref
    q_vy: float = 0.0  # [s²/m²] lateral-velocity error (x_ref's v_y is often just 0)
    q_r: float = 0.0  # [s²/rad²] yaw-rate error
    terminal_scale: float = 3.0  # [-] multiplies the state weights at k = H
    # --- input and input-rate weights (R and P) ---
    r_a_x: float = 0.1  # [s⁴/m²] (a_x − a_x,ref)²
    r_delta: float = 1.0  # [1/rad²] (δ − δ_ref)²
    p_a_x: float = 0.1  # [s⁴/m²] Δa_x² per step (jerk smoothing)
    p_delta: float = 100.0  # [1/rad²] Δδ² per step
    # --- soft-constraint penalties ρ1 s + ρ2 s² ---
    rho_road_l1: float = 1.0e4  # [1/m] road-bound slack, linear (exact-penalty) part
    rho_road_l2: float = 1.0e4  # [1/m²] road-bound slack, quadratic part
    rho_v_l1: float = 1.0e3  # [s/m] speed-bound slack, linear
    rho_v_l2: float = 1.0e3  # [s²/m²] speed-bound slack, quadratic
    rho_env_l1: float = 1.0e4  # [-] envelope slack (per unit of a side's distance from 0)
    rho_env_l2: float = 1.0e5  # [-] envelope slack, quadratic
    # --- limits (Table supp_box_constraints) ---
    a_min: float = -30.0  # [m/s²] braking command limit (as CiLQR)
    a_max: float = 10.0  # [m/s²] accelerating command limit (as CiLQR)
    delta_max: float = 0.35  # [rad] road-wheel angle limit
    delta_rate_max: float = 0.7  # [rad/s] road-wheel angle rate limit
    v_min: float = 0.0  # [m/s] speed lower bound (soft)
    v_max: float = 90.0  # [m/s] speed upper bound (soft); the problem's v_max if lower
    road_first_step: int = 2  # [-] first k with road bounds (p_1 hardly depends on u_0)
    # --- envelope linearisation ---
    env_sides: int = 16  # [-] sides M of the inscribed polygon of the super-ellipse
    env_v_thr: float = 2.0  # [m/s] below this v̄_x the envelope rows are off (S6.5)
    env_screen_eta: float = 0.5  # [-] a step's rows are on only if η_env(nominal or ref) ≥ this
    # --- prediction model ---
    substeps: int = 0  # [-] Euler substeps per Δt; 0 = the fewest with h λ(v) ≤ 1 (≤ 8)
    sqp_iterations: int = 1  # [-] QPs per cycle, each re-linearised at the last solution
    # --- OSQP ---
    eps_abs: float = 1.0e-3  # [-] absolute tolerance
    eps_rel: float = 1.0e-3  # [-] relative tolerance
    max_iter: int = 1000  # [-] ADMM iteration cap (the last iterate is used if reached)
    rho: float = 1.0  # [-] initial ADMM step (faster than OSQP's 0.1 on these QPs)
    adaptive_rho: bool = True  # let OSQP rescale ρ from the residual ratio
    adaptive_rho_interval: int = 25  # [-] fixed (not time-based) so runs are reproducible
    polishing: bool = False  # active-set polish step (off: costs a factorisation)
    scaling: int = 10  # [-] Ruiz equilibration passes
    check_dualgap: bool = False  # also require a small duality gap (slow with penalty slacks)
    warm_starting: bool = True  # start ADMM from the shifted previous primal and dual
    time_limit_s: float = 0.0  # [s] OSQP wall-time cap, 0 = none (a cap is not reproducible)

    def __post_init__(self) -> None:
        nonneg = (
            "q_lat",
            "q_lon",
            "q_psi",
            "q_v",
            "q_vy",
            "q_r",
            "terminal_scale",
            "r_a_x",
            "r_delta",
            "p_a_x",
            "p_delta",
            "rho_road_l1",
            "rho_road_l2",
            "rho_v_l1",
            "rho_v_l2",
            "rho_env_l1",
            "rho_env_l2",
            "env_v_thr",
            "time_limit_s",
        )
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"MPCSettings.{f.name} must be finite, got {v}")
        for name in nonneg:
            if getattr(self, name) < 0.0:
                raise ValueError(f"MPCSettings.{name} must be >= 0, got {getattr(self, name)}")
        if not self.a_min < 0.0 < self.a_max:
            raise ValueError("need a_min < 0 < a_max")
        if not (self.delta_max > 0.0 and self.delta_rate_max > 0.0):
            raise ValueError("delta_max and delta_rate_max must be > 0")
        if not 0.0 <= self.v_min < self.v_max:
            raise ValueError("need 0 <= v_min < v_max")
        if self.env_sides < 4:
            raise ValueError("env_sides must be >= 4 (the polygon must surround the origin)")
        if self.road_first_step < 1:
            raise ValueError("road_first_step must be >= 1")
        if self.substeps < 0:
            raise ValueError("substeps must be >= 0 (0 = automatic)")
        if self.sqp_iterations < 1 or self.max_iter < 1 or self.adaptive_rho_interval < 1:
            raise ValueError("sqp_iterations, max_iter and adaptive_rho_interval must be >= 1")
        if not (self.eps_abs > 0.0 and self.eps_rel >= 0.0 and self.rho > 0.0):
            raise ValueError("need eps_abs > 0, eps_rel >= 0 and rho > 0")


def _wrap(psi: FloatArray) -> FloatArray:
    """Angles to (−π, π]."""
    return np.asarray(math.pi - np.mod(math.pi - psi, _TWO_PI), dtype=np.float64)


class _Pattern:
    """Triplets (row, col) in a fixed order, plus the permutation into CSC order."""

    def __init__(self) -> None:
        self.rows: list[IntArray] = []
        self.cols: list[IntArray] = []
        self.count = 0

    def add(self, rows: npt.ArrayLike, cols: npt.ArrayLike) -> slice:
        """Entries ``(rows, cols)`` (broadcast together); returns their slice of the values."""
        r, c = np.broadcast_arrays(np.asarray(rows, dtype=np.int64), np.asarray(cols, np.int64))
        self.rows.append(r.ravel())
        self.cols.append(c.ravel())
        start = self.count
        self.count += r.size
        return slice(start, self.count)

    def csc(self, shape: tuple[int, int], values: FloatArray) -> tuple[sp.csc_matrix, IntArray]:
        """The CSC matrix of ``values`` (in triplet order) and the triplet → CSC permutation."""
        rows = np.concatenate(self.rows)
        cols = np.concatenate(self.cols)
        order = np.lexsort((rows, cols)).astype(np.int64)  # by column, then row
        key = cols[order] * shape[0] + rows[order]
        if np.any(np.diff(key) == 0):
            raise RuntimeError("duplicate entry in the QP sparsity pattern")
        indptr = np.searchsorted(cols[order], np.arange(shape[1] + 1)).astype(np.int32)
        mat = sp.csc_matrix(
            (values[order], rows[order].astype(np.int32), indptr), shape=shape, copy=True
        )
        return mat, order


@dataclass
class _Layout:
    """Index arrays of one horizon length H: where every variable, row and entry lives."""

    H: int
    M: int
    n: int  # variables
    m: int  # constraint rows
    ix: IntArray  # (H+1, 6) columns of δx_k
    iu: IntArray  # (H, 2) columns of δu_k
    isl: IntArray  # (H, 3) columns of s_{k+1} (road, speed, envelope)
    r_x0: IntArray  # (6,) rows δx_0 = x_0 − x̄_0
    r_dyn: IntArray  # (H, 6) rows of x_{k+1}'s dynamics
    r_u: IntArray  # (H, 2) input boxes
    r_rate: IntArray  # (H,) steering rate
    r_road: IntArray  # (H, 2) road upper, lower (step k+1)
    r_v: IntArray  # (H, 2) speed upper, lower
    r_env: IntArray  # (H, M) envelope sides
    r_s: IntArray  # (H, 3) slack ≥ 0
    # value slices of the constraint triplets
    a_A: slice  # (H, 6, 6) A_k
    a_B: slice  # (H, 6, 2) B_k
    a_road: slice  # (H, 2, 2) n_x, n_y of upper and lower rows
    a_env_ax: slice  # (H, M) coefficient of δa_x,k−1
    a_env_v: slice  # (H, M) coefficient of δv_x,k
    a_env_r: slice  # (H, M) coefficient of δr_k
    A_const: FloatArray  # constant values (1, −1) already in place
    A_perm: IntArray  # triplet → CSC order
    # value slices of the Hessian (upper triangle)
    p_pos: slice  # (H, 3) XX, XY, YY of steps 1..H
    p_diag: slice  # (H, 4) ψψ, vv, vyvy, rr
    p_u: slice  # (H, 2) input diagonals
    p_du: slice  # (H−1, 2) input off-diagonals (u_{k−1}, u_k)
    p_s: slice  # (H, 3) slack diagonals
    P_perm: IntArray
    row_shift: IntArray  # (m,) row k+1 → row k, for shifting duals
    A0: sp.csc_matrix
    P0: sp.csc_matrix


def _layout(H: int, M: int, sigma: FloatArray) -> _Layout:
    n_x = NX * (H + 1)
    ix = np.arange(n_x, dtype=np.int64).reshape(H + 1, NX)
    iu = n_x + np.arange(NU * H, dtype=np.int64).reshape(H, NU)
    isl = n_x + NU * H + np.arange(NS * H, dtype=np.int64).reshape(H, NS)
    n = n_x + (NU + NS) * H

    sizes = {
        "x0": NX,
        "dyn": NX * H,
        "u": NU * H,
        "rate": H,
        "road": 2 * H,
        "v": 2 * H,
        "env": M * H,
        "s": NS * H,
    }
    starts: dict[str, int] = {}
    m = 0
    for name, size in sizes.items():
        starts[name] = m
        m += size

    def rows(name: str, shape: tuple[int, ...]) -> IntArray:
        return starts[name] + np.arange(sizes[name], dtype=np.int64).reshape(shape)

    r_x0 = rows("x0", (NX,))
    r_dyn = rows("dyn", (H, NX))
    r_u = rows("u", (H, NU))
    r_rate = rows("rate", (H,))
    r_road = rows("road", (H, 2))
    r_v = rows("v", (H, 2))
    r_env = rows("env", (H, M))
    r_s = rows("s", (H, NS))

    # ---- constraint matrix pattern (values that never change are set here) ----
    pa = _Pattern()
    const: list[tuple[slice, float]] = []
    const.append((pa.add(r_x0, ix[0]), 1.0))
    a_A = pa.add(r_dyn[:, :, None], ix[:-1, None, :])  # A_k[i, j] at (dyn_k,i ; x_k,j)
    const.append((pa.add(r_dyn, ix[1:]), -1.0))  # −δx_{k+1}
    a_B = pa.add(r_dyn[:, :, None], iu[:, None, :])  # B_k[i, j] at (dyn_k,i ; u_k,j)
    const.append((pa.add(r_u, iu), 1.0))
    const.append((pa.add(r_rate, iu[:, 1]), 1.0))  # δ_k
    const.append((pa.add(r_rate[1:], iu[:-1, 1]), -1.0))  # − δ_{k−1}
    a_road = pa.add(r_road[:, :, None], ix[1:, None, 0:2])
    const.append((pa.add(r_road[:, 0], isl[:, 0]), -sigma[0]))  # upper: n̂·δp − s ≤ …
    const.append((pa.add(r_road[:, 1], isl[:, 0]), sigma[0]))  # lower: n̂·δp + s ≥ …
    const.append((pa.add(r_v, ix[1:, None, 3]), 1.0))
    const.append((pa.add(r_v[:, 0], isl[:, 1]), -sigma[1]))
    const.append((pa.add(r_v[:, 1], isl[:, 1]), sigma[1]))
    a_env_ax = pa.add(r_env, iu[:, None, 0])
    a_env_v = pa.add(r_env, ix[1:, None, 3])
    a_env_r = pa.add(r_env, ix[1:, None, 5])
    const.append((pa.add(r_env, isl[:, None, 2]), -sigma[2]))
    const.append((pa.add(r_s, isl), 1.0))
    A_const = np.zeros(pa.count)
    for sl, val in const:
        A_const[sl] = val
    # structural placeholders for the first setup: any non-zero keeps OSQP's pattern honest
    A_init = A_const.copy()
    for sl in (a_A, a_B, a_road, a_env_ax, a_env_v, a_env_r):
        A_init[sl] = 1.0
    A0, A_perm = pa.csc((m, n), A_init)

    # ---- Hessian pattern, upper triangle (row ≤ col) ----
    pp = _Pattern()
    p_pos = pp.add(
        np.stack((ix[1:, 0], ix[1:, 0], ix[1:, 1]), axis=1),
        np.stack((ix[1:, 0], ix[1:, 1], ix[1:, 1]), axis=1),
    )
    p_diag = pp.add(ix[1:, 2:6], ix[1:, 2:6])
    p_u = pp.add(iu, iu)
    p_du = pp.add(iu[:-1], iu[1:])
    p_s = pp.add(isl, isl)
    P0, P_perm = pp.csc((n, n), np.ones(pp.count))

    # ---- dual shift: the multiplier of step k's row starts from step k+1's ----
    row_shift = np.arange(m, dtype=np.int64)
    for group in (r_dyn, r_u, r_rate, r_road, r_v, r_env, r_s):
        nxt = np.minimum(np.arange(H) + 1, H - 1)
        row_shift[group] = group[nxt]

    return _Layout(
        H=H,
        M=M,
        n=n,
        m=m,
        ix=ix,
        iu=iu,
        isl=isl,
        r_x0=r_x0,
        r_dyn=r_dyn,
        r_u=r_u,
        r_rate=r_rate,
        r_road=r_road,
        r_v=r_v,
        r_env=r_env,
        r_s=r_s,
        a_A=a_A,
        a_B=a_B,
        a_road=a_road,
        a_env_ax=a_env_ax,
        a_env_v=a_env_v,
        a_env_r=a_env_r,
        A_const=A_const,
        A_perm=A_perm,
        p_pos=p_pos,
        p_diag=p_diag,
        p_u=p_u,
        p_du=p_du,
        p_s=p_s,
        P_perm=P_perm,
        row_shift=row_shift,
        A0=A0,
        P0=P0,
    )


@dataclass(frozen=True)
class _QP:
    """One cycle's QP values (in triplet order for the matrices)."""

    Px: FloatArray  # CSC order
    q: FloatArray  # (n,)
    Ax: FloatArray  # CSC order
    lo: FloatArray  # (m,) lower bounds l
    hi: FloatArray  # (m,) upper bounds u
    A_dyn: FloatArray  # (H, 6, 6) A_k, for the x_0 row's dual warm start


class OsqpMPC:
    """Linear time-varying MPC on OSQP with name ``osqp_mpc`` (a :class:`TrackingController`).

    Args:
        params: single-track parameters (S6.1); ``SingleTrackParams.from_vehicle()`` if None.
        settings: weights, limits and solver options.

    ``setup_count`` says how many times the OSQP workspace was built (once per horizon
    length H); every other cycle only updates values.
    """

    name = "osqp_mpc"

    def __init__(
        self, params: SingleTrackParams | None = None, *, settings: MPCSettings | None = None
    ) -> None:
        self.params = params or SingleTrackParams.from_vehicle()
        self.settings = settings or MPCSettings()
        self.setup_count = 0
        self._n_sub = 1  # Euler substeps of the current cycle
        st = self.settings
        rho1 = np.array([st.rho_road_l1, st.rho_v_l1, st.rho_env_l1])
        rho2 = np.array([st.rho_road_l2, st.rho_v_l2, st.rho_env_l2])
        # slack unit σ: the QP's slack variable is s / σ, so its penalty gradient is O(1)
        self._sigma = 1.0 / np.maximum(np.maximum(rho1, np.sqrt(rho2)), 1.0)
        self._rho1_qp = rho1 * self._sigma
        self._rho2_qp = rho2 * self._sigma**2
        self._solver: osqp.OSQP | None = None
        self._lay: _Layout | None = None
        self._X: FloatArray | None = None  # (H+1, 6) last predicted states, ψ unwrapped
        self._U: FloatArray | None = None  # (H, 2) last inputs
        self._S: FloatArray | None = None  # (H, 3) last slacks
        self._y: FloatArray | None = None  # (m,) last duals

    # ---- TrackingController ---------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the warm start; the OSQP workspace (sparsity pattern) is kept."""
        self._X = self._U = self._S = self._y = None

    def solve(self, problem: ControlProblem) -> ControlSolution:
        """One receding-horizon solve (``sqp_iterations`` QPs); u[0] is to be applied."""
        t0 = time.perf_counter()
        st = self.settings
        H = problem.H
        if self._lay is None or self._lay.H != H:
            self._lay = _layout(H, st.env_sides, self._sigma)
            self._solver = None
            self.reset()
        lay = self._lay

        x0 = np.array(problem.x0, dtype=np.float64)
        for name in ("x0", "x_ref", "u_ref", "u_prev"):
            if not np.all(np.isfinite(getattr(problem, name))):
                raise ValueError(f"ControlProblem.{name} must be finite")
        if np.any(np.isnan(problem.road)) or not np.all(np.isfinite(problem.road[:, 0:2])):
            raise ValueError("ControlProblem.road: normals must be finite, bounds not NaN")
        x_ref = np.array(problem.x_ref, dtype=np.float64)
        x_ref[:, 2] = np.unwrap(x_ref[:, 2])
        x_ref[:, 2] += _TWO_PI * round((x0[2] - x_ref[0, 2]) / _TWO_PI)
        u_prev = np.array(problem.u_prev, dtype=np.float64)
        u_prev = np.clip(u_prev, (st.a_min, -st.delta_max), (st.a_max, st.delta_max))
        v_low = float(min(x0[3], x_ref[:, 3].min()))
        self._n_sub = st.substeps or euler_substeps(self.params, v_low, problem.dt)

        Xb, Ub, S, y = self._nominal(problem, x0, u_prev)
        iterations = 0
        status = ""
        converged = True
        for _ in range(st.sqp_iterations):
            qp = self._values(problem, x0, x_ref, u_prev, Xb, Ub)
            y_ws = y.copy()  # the x_0 rows' multipliers follow from the first dynamics rows'
            y_ws[lay.r_x0] = -np.einsum("ji,j->i", qp.A_dyn[0], y_ws[lay.r_dyn[0]])
            x_ws = np.zeros(lay.n)  # δ = 0 is the nominal itself
            x_ws[lay.isl] = S / self._sigma
            res = self._solve_qp(qp, x_ws, y_ws)
            iterations += int(res.info.iter)
            status = str(res.info.status)
            z = np.asarray(res.x, dtype=np.float64)
            y_new = np.asarray(res.y, dtype=np.float64)
            if not (np.all(np.isfinite(z)) and np.all(np.isfinite(y_new))):
                # infeasible or diverged (the slacks make this rare): keep the last nominal
                converged = False
                y = np.zeros(lay.m)
                status += "; kept the nominal inputs"
                break
            y = y_new
            Xb = Xb + z[lay.ix]
            Ub = Ub + z[lay.iu]
            S = np.maximum(z[lay.isl], 0.0) * self._sigma
            converged = converged and status == "solved"
        U = self._clamp(Ub, u_prev, problem.dt)
        X = rollout(x0, U, self.params, problem.dt, substeps=self._n_sub)
        self._X, self._U, self._S, self._y = X, U, S, y

        relaxed = [
            nm
            for nm, s in zip(("road", "speed", "envelope"), S.max(axis=0), strict=True)
            if s > 1e-3
        ]
        if relaxed:
            status += "; relaxed: " + ", ".join(relaxed)
        cost = self._cost(problem, X, U, x_ref, u_prev, S)
        X_out = X.copy()
        X_out[:, 2] = _wrap(X_out[:, 2])
        return ControlSolution(
            u=U,
            x=X_out,
            cost=cost,
            iterations=iterations,
            converged=converged,
            solve_ms=1e3 * (time.perf_counter() - t0),
            status=status,
        )

    # ---- pieces -------------------------------------------------------------------------------
    def _nominal(
        self, problem: ControlProblem, x0: FloatArray, u_prev: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(x̄ (H+1, 6), ū (H, 2), slacks (H, 3), duals (m,)) to linearise and warm start at."""
        lay = self._lay
        assert lay is not None
        H = lay.H
        if self._X is None or self._U is None or self._S is None or self._y is None:
            # reference-based start: u_ref made admissible, rolled out from x_0
            Ub = self._clamp(np.array(problem.u_ref, dtype=np.float64), u_prev, problem.dt)
            Xb = rollout(x0, Ub, self.params, problem.dt, substeps=self._n_sub)
            return Xb, Ub, np.zeros((H, NS)), np.zeros(lay.m)
        Xp, Up = self._X, self._U
        Xb = np.empty((H + 1, NX))
        Xb[:-1] = Xp[1:]
        Xb[-1] = step(Xp[-1], Up[-1], self.params, problem.dt, substeps=self._n_sub)
        Xb[:, 2] += _TWO_PI * round((x0[2] - Xb[0, 2]) / _TWO_PI)
        Ub = np.empty((H, NU))
        Ub[:-1] = Up[1:]
        Ub[-1] = Up[-1]
        S = np.empty((H, NS))
        S[:-1] = self._S[1:]
        S[-1] = self._S[-1]
        return Xb, Ub, S, self._y[lay.row_shift]

    def _values(
        self,
        problem: ControlProblem,
        x0: FloatArray,
        x_ref: FloatArray,
        u_prev: FloatArray,
        Xb: FloatArray,
        Ub: FloatArray,
    ) -> _QP:
        """The QP's values at the nominal (Xb, Ub): Hessian, gradient, A, l, u."""
        lay, st, dt, H = self._lay, self.settings, problem.dt, problem.H
        assert lay is not None
        # ---- dynamics: A_k, B_k and the defects d_k = f_d(x̄_k, ū_k) − x̄_{k+1} ----
        n_sub = self._n_sub
        A_k, B_k = jacobians_batch(Xb[:-1], Ub, self.params, dt, substeps=n_sub)
        d = step(Xb[:-1], Ub, self.params, dt, substeps=n_sub) - Xb[1:]

        # ---- road geometry ----
        nrm = np.array(problem.road[:, 0:2], dtype=np.float64)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        n1 = nrm[1:]  # (H, 2) steps 1..H
        nx_, ny_ = n1[:, 0], n1[:, 1]
        dp = Xb[1:, 0:2] - x_ref[1:, 0:2]
        lat_bar = np.einsum("ki,ki->k", n1, dp)

        # ---- envelope polygon at each step's operating point ----
        gx, gy, active = self._envelope_rows(problem, x_ref, Xb, Ub)
        vb, rb = Xb[1:, 3], Xb[1:, 5]

        # ---- A values ----
        Ax = lay.A_const.copy()
        Ax[lay.a_A] = A_k.ravel()
        Ax[lay.a_B] = B_k.ravel()
        Ax[lay.a_road] = np.repeat(n1[:, None, :], 2, axis=1).ravel()
        Ax[lay.a_env_ax] = gx.ravel()
        Ax[lay.a_env_v] = (gy * rb[:, None]).ravel()
        Ax[lay.a_env_r] = (gy * vb[:, None]).ravel()

        # ---- bounds ----
        lo = np.full(lay.m, -_INF)
        hi = np.full(lay.m, _INF)
        lo[lay.r_x0] = hi[lay.r_x0] = x0 - Xb[0]
        lo[lay.r_dyn] = hi[lay.r_dyn] = -d
        u_lo = np.array([st.a_min, -st.delta_max])
        u_hi = np.array([st.a_max, st.delta_max])
        lo[lay.r_u] = u_lo - Ub
        hi[lay.r_u] = u_hi - Ub
        dd = st.delta_rate_max * dt
        delta_before = np.concatenate(([u_prev[1]], Ub[:-1, 1]))
        lo[lay.r_rate] = -dd - (Ub[:, 1] - delta_before)
        hi[lay.r_rate] = dd - (Ub[:, 1] - delta_before)
        hi[lay.r_road[:, 0]] = problem.road[1:, 2] - lat_bar
        lo[lay.r_road[:, 1]] = problem.road[1:, 3] - lat_bar
        off = min(st.road_first_step, H + 1) - 1  # rows of steps 1 … road_first_step − 1
        hi[lay.r_road[:off, 0]] = _INF
        lo[lay.r_road[:off, 1]] = -_INF
        v_cap = min(st.v_max, float(problem.v_max))
        hi[lay.r_v[:, 0]] = v_cap - Xb[1:, 3]
        lo[lay.r_v[:, 1]] = st.v_min - Xb[1:, 3]
        a_y_bar = vb * rb
        env_hi = 1.0 - gx * Ub[:, 0:1] - gy * a_y_bar[:, None]
        hi[lay.r_env] = np.where(active[:, None], env_hi, _INF)
        lo[lay.r_s] = 0.0

        # ---- Hessian (2× the weights: OSQP minimises ½ zᵀPz + qᵀz) ----
        w = np.ones(H)
        w[-1] = st.terminal_scale
        Q_xx = 2.0 * w * (st.q_lat * nx_**2 + st.q_lon * ny_**2)
        Q_xy = 2.0 * w * (st.q_lat - st.q_lon) * nx_ * ny_
        Q_yy = 2.0 * w * (st.q_lat * ny_**2 + st.q_lon * nx_**2)
        q_rest = 2.0 * np.array([st.q_psi, st.q_v, st.q_vy, st.q_r])
        R = np.array([st.r_a_x, st.r_delta])
        Pd = np.array([st.p_a_x, st.p_delta])
        n_diff = np.full((H, 1), 2.0)
        n_diff[-1] = 1.0  # u_{H−1} appears in one Δu only
        Pv = np.empty(lay.P_perm.size)
        Pv[lay.p_pos] = np.stack((Q_xx, Q_xy, Q_yy), axis=1).ravel()
        Pv[lay.p_diag] = (w[:, None] * q_rest).ravel()
        Pv[lay.p_u] = (2.0 * (R + n_diff * Pd)).ravel()
        Pv[lay.p_du] = np.broadcast_to(-2.0 * Pd, (H - 1, NU)).ravel()
        Pv[lay.p_s] = np.broadcast_to(2.0 * self._rho2_qp, (H, NS)).ravel()

        # ---- gradient at the nominal ----
        q = np.zeros(lay.n)
        e = Xb[1:] - x_ref[1:]
        q[lay.ix[1:, 0]] = Q_xx * e[:, 0] + Q_xy * e[:, 1]
        q[lay.ix[1:, 1]] = Q_xy * e[:, 0] + Q_yy * e[:, 1]
        q[lay.ix[1:, 2:]] = w[:, None] * q_rest * e[:, 2:]
        du = np.diff(np.vstack((u_prev, Ub)), axis=0)  # (H, 2) Δū_k
        g_u = 2.0 * R * (Ub - problem.u_ref) + 2.0 * Pd * du
        g_u[:-1] -= 2.0 * Pd * du[1:]
        q[lay.iu] = g_u
        q[lay.isl] = self._rho1_qp

        return _QP(Px=Pv[lay.P_perm], q=q, Ax=Ax[lay.A_perm], lo=lo, hi=hi, A_dyn=A_k)

    def _envelope_rows(
        self, problem: ControlProblem, x_ref: FloatArray, Xb: FloatArray, Ub: FloatArray
    ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
        """Sides g_j (H, M) of the inscribed M-gon: ``gx a_x + gy a_y ≤ 1``, and which steps.

        At step k (state x_k, input u_{k−1}) with limits (A, D, B, c) of E_t at v̄_x,k, the
        boundary is |ξ|^c + |ζ|^c = 1 in ξ = a_x/A (a_x ≥ 0) or a_x/D (a_x < 0), ζ = a_y/B,
        parametrised by φ as (sgn cos φ |cos φ|^{2/c}, sgn sin φ |sin φ|^{2/c}). The vertices
        are φ_j = φ̄ + 2πj/M with φ̄ the φ of the operating point (ā_x, v̄_x r̄) — or of the
        reference's (a_x,ref, v_ref r_ref) where that is nearer the limit — so one vertex lies
        on that ray. Side j joins vertices j and j+1 (counter-clockwise).

        Returns:
            gx, gy (H, M) [s²/m] and ``active`` (H,): steps with v̄_x ≥ env_v_thr whose
            nominal or reference reaches η_env ≥ env_screen_eta (the others' rows are off).
        """
        st, M, env = self.settings, self.settings.env_sides, problem.envelope
        vb = np.maximum(Xb[1:, 3], 0.0)
        lim = env.limits(vb)
        A, D, B, c = (
            np.asarray(a, dtype=np.float64) for a in (lim.a_x_acc, lim.a_x_dec, lim.a_y, lim.c)
        )
        # the vertex goes in the direction of whichever is nearer the limit: nominal or reference
        ax_bar, ay_bar = Ub[:, 0], vb * Xb[1:, 5]
        ax_ref, ay_ref = problem.u_ref[:, 0], x_ref[1:, 3] * x_ref[1:, 5]
        eta_bar = env.eta(ax_bar, ay_bar, vb)
        eta_ref = env.eta(ax_ref, ay_ref, vb)
        use_ref = eta_ref > eta_bar
        ax_bar = np.where(use_ref, ax_ref, ax_bar)
        ay_bar = np.where(use_ref, ay_ref, ay_bar)
        active = (vb >= st.env_v_thr) & (np.maximum(eta_bar, eta_ref) >= st.env_screen_eta)
        xi = ax_bar / np.where(ax_bar >= 0.0, A, D)
        zeta = ay_bar / B
        half_c = 0.5 * c
        phi_bar = np.arctan2(
            np.sign(zeta) * np.abs(zeta) ** half_c, np.sign(xi) * np.abs(xi) ** half_c
        )
        phi = phi_bar[:, None] + (_TWO_PI / M) * np.arange(M)[None, :]
        cs, sn = np.cos(phi), np.sin(phi)
        e = (2.0 / c)[:, None]
        vx_ = np.sign(cs) * np.abs(cs) ** e
        vy_ = np.sign(sn) * np.abs(sn) ** e
        vx_ = vx_ * np.where(vx_ >= 0.0, A[:, None], D[:, None])
        vy_ = vy_ * B[:, None]
        ex = np.roll(vx_, -1, axis=1) - vx_
        ey = np.roll(vy_, -1, axis=1) - vy_
        nxo, nyo = ey, -ex  # outward normal of a counter-clockwise polygon
        b = nxo * vx_ + nyo * vy_
        return nxo / b, nyo / b, active

    def _solve_qp(self, qp: _QP, x_ws: FloatArray, y_ws: FloatArray) -> SimpleNamespace:
        """Set up OSQP on the first call (fixed pattern), update values afterwards."""
        lay, st = self._lay, self.settings
        assert lay is not None
        if self._solver is None:
            solver = osqp.OSQP()
            P0 = lay.P0.copy()
            P0.data = qp.Px.copy()
            A0 = lay.A0.copy()
            A0.data = qp.Ax.copy()
            solver.setup(
                P0,
                qp.q,
                A0,
                qp.lo,
                qp.hi,
                verbose=False,
                eps_abs=st.eps_abs,
                eps_rel=st.eps_rel,
                max_iter=st.max_iter,
                rho=st.rho,
                adaptive_rho=st.adaptive_rho,
                adaptive_rho_interval=st.adaptive_rho_interval,
                polishing=st.polishing,
                scaling=st.scaling,
                warm_starting=st.warm_starting,
                check_dualgap=st.check_dualgap,
                **({"time_limit": st.time_limit_s} if st.time_limit_s > 0.0 else {}),
            )
            self._solver = solver
            self.setup_count += 1
        else:
            self._solver.update(q=qp.q, l=qp.lo, u=qp.hi, Px=qp.Px, Ax=qp.Ax)
        if st.warm_starting:
            self._solver.warm_start(x=x_ws, y=y_ws)
        return self._solver.solve(raise_error=False)

    def _clamp(self, U: FloatArray, u_prev: FloatArray, dt: float) -> FloatArray:
        """Hard clamp to the boxes and the steering rate, in time order (S6.5)."""
        st = self.settings
        out = np.empty_like(U)
        out[:, 0] = np.clip(U[:, 0], st.a_min, st.a_max)
        dd = st.delta_rate_max * dt
        before = float(u_prev[1])
        for k in range(U.shape[0]):
            lo = max(-st.delta_max, before - dd)
            hi = min(st.delta_max, before + dd)
            before = min(max(float(U[k, 1]), lo), hi)
            out[k, 1] = before
        return out

    def _cost(
        self,
        problem: ControlProblem,
        X: FloatArray,
        U: FloatArray,
        x_ref: FloatArray,
        u_prev: FloatArray,
        S: FloatArray,
    ) -> float:
        """J of the module docstring for the returned (rollout) trajectory."""
        st, H = self.settings, problem.H
        nrm = np.array(problem.road[1:, 0:2], dtype=np.float64)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        e = X[1:] - x_ref[1:]
        lat = np.einsum("ki,ki->k", nrm, e[:, 0:2])
        lon = nrm[:, 1] * e[:, 0] - nrm[:, 0] * e[:, 1]
        w = np.ones(H)
        w[-1] = st.terminal_scale
        stage = (
            st.q_lat * lat**2
            + st.q_lon * lon**2
            + st.q_psi * e[:, 2] ** 2
            + st.q_v * e[:, 3] ** 2
            + st.q_vy * e[:, 4] ** 2
            + st.q_r * e[:, 5] ** 2
        )
        du = np.diff(np.vstack((u_prev, U)), axis=0)
        R = np.array([st.r_a_x, st.r_delta])
        Pd = np.array([st.p_a_x, st.p_delta])
        l1 = np.array([st.rho_road_l1, st.rho_v_l1, st.rho_env_l1])
        l2 = np.array([st.rho_road_l2, st.rho_v_l2, st.rho_env_l2])
        J = (
            float(np.dot(w, stage))
            + float(np.sum(R * (U - problem.u_ref) ** 2))
            + float(np.sum(Pd * du**2))
            + float(np.sum(l1 * S + l2 * S**2))
        )
        return J
