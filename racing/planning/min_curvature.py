"""The minimum-curvature QP of the racing line (Heilmeier et al. 2019) and its settings.

The formulation, the OSQP start and the exact active-set refinement are described in
:mod:`racing.planning.raceline`'s docstring and ``docs/raceline.md``; this module holds the
iteration (:func:`min_curvature_offsets`), the line through the offsets
(:func:`line_from_offsets`, a periodic spline resampled along its own arc length) and the
settings every stage of the racing line reads (:class:`RacelineSettings`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import osqp
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.interpolate import CubicSpline

from racing.geometry import arc_length_table
from racing.track import Track

__all__ = [
    "LineGeometry",
    "MinCurvatureResult",
    "RacelineError",
    "RacelineSettings",
    "line_from_offsets",
    "min_curvature_offsets",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int8]

log = logging.getLogger(__name__)


class RacelineError(ValueError):
    """Bad input to the racing-line planner, or a problem it cannot solve."""


@dataclass(frozen=True)
class RacelineSettings:
    """Settings of the minimum-curvature line and the speed profile (module docstring)."""

    w_car: float = 1.9  # [m] car width; the line keeps w_car/2 + margin from each edge
    margin: float = 0.5  # [m] extra room to each edge beyond the car's half width
    kappa_max: float = 0.12  # [1/m] |κ| limit of the line (radius ≥ 8.3 m), linearised
    ds_opt: float = 2.0  # [m] spacing of the optimisation grid along the centerline
    max_iterations: int = 50  # [-] QPs (re-linearisations) at most
    tol_alpha: float = 0.01  # [m] converged once an iteration moves no offset more than this
    step_factors: tuple[float, ...] = (2.0, 1.0, 0.5)  # [-] line search along the QP step
    osqp_eps: float = 1e-3  # [-] OSQP eps_abs = eps_rel (a guess; the active set makes it exact)
    osqp_max_iter: int = 1000  # [-] OSQP ADMM iterations per QP
    active_set_max_iter: int = 500  # [-] working-set changes per QP in the exact refinement
    ds: float = 1.0  # [m] target spacing of the output along the line's own arc length
    v_max: float = 70.0  # [m/s] speed cap (the plant's top speed, docs/simulator.md)
    use_nominal: bool = True  # racing_line plans under E0 (envelope.nominal), not E_t
    max_speed_passes: int = 20  # [-] backward + forward pass pairs at most (2-3 needed)

    def __post_init__(self) -> None:
        positive = ("w_car", "kappa_max", "ds_opt", "tol_alpha", "osqp_eps", "ds", "v_max")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"RacelineSettings.{name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"RacelineSettings.margin must be finite and >= 0, got {self.margin}")
        for name in ("max_iterations", "osqp_max_iter", "active_set_max_iter", "max_speed_passes"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"RacelineSettings.{name} must be an int >= 1, got {v!r}")
        f = tuple(float(x) for x in self.step_factors)
        if 1.0 not in f or not all(math.isfinite(x) and x > 0 for x in f):
            raise ValueError(
                f"RacelineSettings.step_factors must be positive and contain 1.0, got {f}"
            )
        object.__setattr__(self, "step_factors", f)


@dataclass(frozen=True)
class LineGeometry:
    """A closed line resampled uniformly along its own arc length; arrays (N,).

    ``s`` [m] the line's own arc length from its first point, ``x``, ``y`` [m], ``psi``
    [rad] heading in (-π, π], ``kappa`` [1/m] curvature (positive left), and the Frenet
    coordinates of each point w.r.t. the track centerline: ``s_center`` [m] in
    ``[0, track_length)`` and ``l`` [m] (positive left). ``length`` [m] is the line's lap
    length; points are ``length / N`` apart.
    """

    s: FloatArray
    x: FloatArray
    y: FloatArray
    psi: FloatArray
    kappa: FloatArray
    l: FloatArray  # noqa: E741
    s_center: FloatArray
    length: float  # [m] lap length along the line
    track_length: float  # [m] lap length L of the centerline

    @property
    def N(self) -> int:
        return int(self.s.size)

    @property
    def ds(self) -> float:
        """Spacing of the points along the line [m]."""
        return self.length / self.N


@dataclass(frozen=True)
class MinCurvatureResult:
    """The offsets of the minimum-curvature line on the optimisation grid, and the line.

    ``s_center`` (n,) [m] the grid along the centerline (``ds_opt`` apart), ``alpha`` (n,)
    [m] the offsets (``l``, positive left), ``alpha_min``, ``alpha_max`` (n,) [m] their
    bounds, ``kappa`` (n,) [1/m] the curvature the QP sees; ``cost`` and ``cost_center``
    [1/m] are ``h Σ κ²`` of the line and of the centerline on that grid; ``steps`` [m] the
    largest offset change of each iteration.
    """

    s_center: FloatArray
    alpha: FloatArray
    alpha_min: FloatArray
    alpha_max: FloatArray
    kappa: FloatArray  # (n,) [1/m] the line's curvature on the grid (central differences)
    iterations: int  # [-] QPs solved
    converged: bool  # the last step was below tol_alpha
    cost: float  # [1/m] h Σ κ_i² of the line
    cost_center: float  # [1/m] the same for the centerline
    steps: tuple[float, ...]  # [m] max |Δα| per iteration
    geometry: LineGeometry  # the line resampled along itself


# --------------------------------------------------------------------------- the QP
def _periodic_difference(n: int, coeffs: dict[int, float]) -> sp.csr_matrix:
    """(n, n) periodic stencil: row i has ``coeffs[o]`` at column ``(i + o) mod n``."""
    i = np.arange(n)
    rows = np.concatenate([i for _ in coeffs])
    cols = np.concatenate([(i + o) % n for o in coeffs])
    vals = np.concatenate([np.full(n, c) for c in coeffs.values()])
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))


@dataclass(frozen=True)
class _Grid:
    """The optimisation grid: centerline points, normals and the difference operators."""

    h: float  # [m] spacing
    s: FloatArray  # (n,) [m]
    d1_cx: FloatArray  # (n,) D1 @ r_x
    d1_cy: FloatArray
    d2_cx: FloatArray  # (n,) D2 @ r_x
    d2_cy: FloatArray
    D1nx: sp.csr_matrix  # (n, n) D1 @ diag(n_x)
    D1ny: sp.csr_matrix
    D2nx: sp.csr_matrix  # (n, n) D2 @ diag(n_y)
    D2ny: sp.csr_matrix

    @classmethod
    def build(cls, r_x: FloatArray, r_y: FloatArray, psi: FloatArray, h: float) -> _Grid:
        n = r_x.size
        D1 = _periodic_difference(n, {-1: -0.5 / h, 1: 0.5 / h})
        D2 = _periodic_difference(n, {-1: 1.0 / h**2, 0: -2.0 / h**2, 1: 1.0 / h**2})
        Nx = sp.diags(-np.sin(psi))
        Ny = sp.diags(np.cos(psi))
        return cls(
            h=h,
            s=np.asarray(np.arange(n) * h, dtype=np.float64),
            d1_cx=D1 @ r_x,
            d1_cy=D1 @ r_y,
            d2_cx=D2 @ r_x,
            d2_cy=D2 @ r_y,
            D1nx=(D1 @ Nx).tocsr(),
            D1ny=(D1 @ Ny).tocsr(),
            D2nx=(D2 @ Nx).tocsr(),
            D2ny=(D2 @ Ny).tocsr(),
        )

    def curvature(self, alpha: FloatArray) -> FloatArray:
        """κ_i (n,) [1/m] of the line ``r + α n`` by central differences."""
        ax = self.d1_cx + self.D1nx @ alpha
        ay = self.d1_cy + self.D1ny @ alpha
        bx = self.d2_cx + self.D2nx @ alpha
        by = self.d2_cy + self.D2ny @ alpha
        return np.asarray((ax * by - ay * bx) / np.hypot(ax, ay) ** 3, dtype=np.float64)

    def linearise(self, alpha: FloatArray) -> tuple[FloatArray, sp.csc_matrix]:
        """κ (n,) and its Jacobian J = ∂κ/∂α (n, n), sparse, at offsets ``alpha``.

        With a = p', b = p'', κ = (a × b)/|a|³ and ∂a/∂α_j = D1_ij n_j, ∂b/∂α_j = D2_ij n_j:
        ∂κ_i/∂α_j = D1_ij [(n_j × b_i)/|a|³ - 3κ (a_i · n_j)/|a|²] + D2_ij (a_i × n_j)/|a|³.
        """
        ax = self.d1_cx + self.D1nx @ alpha
        ay = self.d1_cy + self.D1ny @ alpha
        bx = self.d2_cx + self.D2nx @ alpha
        by = self.d2_cy + self.D2ny @ alpha
        a2 = ax * ax + ay * ay
        a3 = a2 * np.sqrt(a2)
        kappa = (ax * by - ay * bx) / a3
        J = (
            sp.diags(by / a3 - 3.0 * kappa * ax / a2) @ self.D1nx
            + sp.diags(-bx / a3 - 3.0 * kappa * ay / a2) @ self.D1ny
            + sp.diags(-ay / a3) @ self.D2nx
            + sp.diags(ax / a3) @ self.D2ny
        )
        return np.asarray(kappa, dtype=np.float64), sp.csc_matrix(J)


@dataclass
class _WorkingSet:
    """Active constraints: bounds (n,) -1 lower / 0 free / +1 upper; κ rows (n,) the same."""

    bound: IntArray
    kappa: IntArray


def _eqp(
    H: sp.csr_matrix,
    g: FloatArray,
    J: sp.csr_matrix,
    ws: _WorkingSet,
    lo: FloatArray,
    hi: FloatArray,
    zl: FloatArray,
    zu: FloatArray,
    reg: float,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.intp]]:
    """The equality-constrained QP of a working set: (x (n,), ν (K,), active κ rows (K,)).

    Bounds in the working set fix their variables; active κ rows are equality rows with
    multipliers ν (KKT matrix [[H_FF, C_Fᵀ], [C_F, -εI]], a tiny ε for degenerate rows).
    """
    fixed = ws.bound != 0
    F = np.flatnonzero(~fixed)
    xb = np.where(ws.bound < 0, lo, np.where(ws.bound > 0, hi, 0.0))
    K = np.flatnonzero(ws.kappa)
    x = xb.copy()
    if F.size == 0:
        return x, np.zeros(K.size), K
    HF = H[F]
    HFF = HF[:, F] + reg * sp.eye(F.size, format="csr")
    rhs = -(g[F] + HF @ xb)
    if K.size:
        C = J[K]
        d = np.where(ws.kappa[K] > 0, zu[K], zl[K]) - C @ xb
        KKT = sp.bmat([[HFF, C[:, F].T], [C[:, F], -reg * sp.eye(K.size)]], format="csc")
        sol = spla.spsolve(KKT, np.concatenate([rhs, d]))
        x[F] = sol[: F.size]
        return x, np.asarray(sol[F.size :], dtype=np.float64), K
    x[F] = spla.spsolve(sp.csc_matrix(HFF), rhs, permc_spec="NATURAL")
    return x, np.zeros(0), K


def _active_set(
    H: sp.csr_matrix,
    g: FloatArray,
    J: sp.csr_matrix,
    lo: FloatArray,
    hi: FloatArray,
    zl: FloatArray,
    zu: FloatArray,
    x0: FloatArray,
    ws: _WorkingSet,
    max_iter: int,
) -> tuple[FloatArray, _WorkingSet, int] | None:
    """Primal active-set method for min ½xᵀHx + gᵀx, lo ≤ x ≤ hi, zl ≤ Jx ≤ zu.

    Starts from ``x0`` (clipped into the box; OSQP's solution) and the working set ``ws``,
    steps towards each working set's EQP solution as far as feasibility allows (adding the
    blocking constraint), and drops constraints whose multipliers have the wrong sign.
    Returns (x, working set, steps) at the exact optimum, or None after ``max_iter`` steps.
    """
    bound = ws.bound.copy()
    krow = ws.kappa.copy()
    x = np.clip(x0, lo, hi)
    x = np.where(bound < 0, lo, np.where(bound > 0, hi, x))
    JT = sp.csr_matrix(J.T)
    reg = 1e-12 * float(H.diagonal().max())
    g_scale = float(np.max(np.abs(g))) + 1e-300
    for it in range(max_iter):
        cur = _WorkingSet(bound, krow)
        xs, nu, K = _eqp(H, g, J, cur, lo, hi, zl, zu, reg)
        p = xs - x
        free = bound == 0
        z, zp = J @ x, J @ p
        fk = krow == 0
        with np.errstate(divide="ignore", invalid="ignore"):
            t_lo = np.where(free & (p < 0), (lo - x) / p, np.inf)
            t_hi = np.where(free & (p > 0), (hi - x) / p, np.inf)
            # a κ row violated at the start (OSQP's tolerance) blocks at once: t <= 0
            t_zl = np.where(fk & (zp < 0), (zl - z) / zp, np.inf)
            t_zu = np.where(fk & (zp > 0), (zu - z) / zp, np.inf)
        ts = (t_lo, t_hi, t_zl, t_zu)
        mins = [float(np.min(t)) for t in ts]
        kind = int(np.argmin(mins))
        t_min = mins[kind]
        if t_min < 1.0:  # blocked: step to the first constraint and add it, with any
            # that block within 0.1 % of the step after it (a ring's whole outer edge)
            t_min = max(t_min, 0.0)
            x = x + t_min * p
            cut = t_min + 1e-3
            add_lo, add_hi = t_lo <= cut, t_hi <= cut
            bound[add_lo], x[add_lo] = -1, lo[add_lo]
            bound[add_hi], x[add_hi] = 1, hi[add_hi]
            krow[t_zl <= cut] = -1
            krow[t_zu <= cut] = 1
            continue
        x = xs
        r = H @ x + g
        if K.size:
            r = r + JT[:, K] @ nu
        mu_b = np.where(bound < 0, r, np.where(bound > 0, -r, np.inf)) / g_scale
        mu_k = np.full(krow.size, np.inf)
        if K.size:
            mu_k[K] = np.where(krow[K] > 0, nu, -nu) / g_scale
        drop_b, drop_k = mu_b < -1e-9, mu_k < -1e-9
        if not (drop_b.any() or drop_k.any()):
            return x, _WorkingSet(bound, krow), it + 1
        bound[drop_b] = 0
        krow[drop_k] = 0
    return None


_INFEASIBLE = (
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
)


def _check_track(track: Track) -> None:
    if not isinstance(track, Track):
        raise RacelineError(f"expected a racing.track.Track, got {type(track).__name__}")


def _bounds(track: Track, s: FloatArray, cfg: RacelineSettings) -> tuple[FloatArray, FloatArray]:
    q = track.interp(s)
    half = 0.5 * cfg.w_car + cfg.margin
    lo = np.asarray(-q.w_right + half, dtype=np.float64)
    hi = np.asarray(q.w_left - half, dtype=np.float64)
    bad = lo > hi
    if np.any(bad):
        i = int(np.argmax(np.where(bad, lo - hi, -np.inf)))
        width = float(q.w_left[i] + q.w_right[i])
        raise RacelineError(
            f"track {track.name!r} is too narrow for the car at s={s[i]:.1f} m: width "
            f"{width:.2f} m < w_car + 2 margin = {cfg.w_car + 2 * cfg.margin:.2f} m"
        )
    return lo, hi


def _line_search(
    alpha: FloatArray,
    d: FloatArray,
    f_k: float,
    viol_k: float,
    lo: FloatArray,
    hi: FloatArray,
    cost: Callable[[FloatArray], tuple[float, float]],
    factors: tuple[float, ...],
    viol_tol: float,
) -> tuple[float, FloatArray, float, float] | None:
    """The step ``alpha + w d`` (clipped into the box) to take: (w, offsets, cost, excess).

    ``cost`` gives the exact ``h Σ κ²`` and the excess of ``max |κ|`` over ``κ_max``. From a
    line within the limit (excess ≤ ``viol_tol``) the cheapest candidate within the limit
    that lowers the cost, backtracking below the smallest factor if none does (None: no
    descent, a stationary point). From a line over the limit, the candidate that exceeds it
    least (the QP step satisfies the linearised limit, so w = 1 usually).
    """
    trials = []
    for w in factors:
        cand = np.clip(alpha + w * d, lo, hi)
        trials.append((w, cand, *cost(cand)))
    if viol_k > viol_tol:
        return min(trials, key=lambda t: (t[3], t[2]))
    ok = [t for t in trials if t[3] <= viol_tol and t[2] < f_k]
    if ok:
        return min(ok, key=lambda t: t[2])
    w = min(factors)
    for _ in range(10):
        w *= 0.5
        cand = np.clip(alpha + w * d, lo, hi)
        f, v = cost(cand)
        if v <= viol_tol and f < f_k:
            return w, cand, f, v
    return None


def min_curvature_offsets(
    track: Track, settings: RacelineSettings | None = None
) -> MinCurvatureResult:
    """The minimum-curvature line of ``track`` (module docstring; ``docs/raceline.md``).

    Raises `RacelineError` for a track narrower than ``w_car + 2 margin`` somewhere, or a
    curvature limit no line inside the edges can meet.
    """
    cfg = settings if settings is not None else RacelineSettings()
    _check_track(track)
    n = max(16, round(track.L / cfg.ds_opt))
    h = track.L / n
    s = np.asarray(np.arange(n) * h, dtype=np.float64)
    q = track.interp(s)
    lo, hi = _bounds(track, s, cfg)
    grid = _Grid.build(q.x, q.y, q.psi, h)
    kmax = cfg.kappa_max
    viol_tol = 1e-3 * kmax  # [1/m] |κ| up to κ_max (1 + 1e-3) counts as within the limit
    I_n = sp.eye(n, format="csc")

    def cost(alpha: FloatArray) -> tuple[float, float]:
        """(h Σ κ², excess of max |κ| over κ_max)."""
        k = grid.curvature(alpha)
        return h * float(k @ k), max(0.0, float(np.max(np.abs(k))) - kmax)

    alpha = np.clip(np.zeros(n), lo, hi)
    cost_center = h * float(np.sum(grid.curvature(np.zeros(n)) ** 2))
    f_k, viol_k = cost(alpha)
    ws: _WorkingSet | None = None
    y_warm: FloatArray | None = None
    steps: list[float] = []
    converged = False
    for it in range(1, cfg.max_iterations + 1):
        kappa, J = grid.linearise(alpha)
        k0 = kappa - J @ alpha
        H = sp.csr_matrix(2.0 * h * (J.T @ J))
        g = np.asarray(2.0 * h * (J.T @ k0), dtype=np.float64)
        zl, zu = -kmax - k0, kmax - k0
        scale = 1.0 / max(float(np.max(np.abs(g))), 1e-12)  # OSQP sees |q| <= 1
        solver = osqp.OSQP()
        solver.setup(
            sp.triu(H * scale, format="csc"),
            g * scale,
            sp.vstack([I_n, J], format="csc"),
            np.concatenate([lo, zl]),
            np.concatenate([hi, zu]),
            verbose=False,
            eps_abs=cfg.osqp_eps,
            eps_rel=cfg.osqp_eps,
            max_iter=cfg.osqp_max_iter,
            polishing=False,
        )
        if y_warm is not None:
            solver.warm_start(x=alpha, y=y_warm)
        res = solver.solve(raise_error=False)
        if res.info.status_val in _INFEASIBLE:
            i = int(np.argmax(np.abs(kappa)))
            raise RacelineError(
                f"track {track.name!r}: no line inside the edges meets |κ| <= kappa_max = "
                f"{kmax:g} 1/m (iteration {it}; the line's largest |κ| is "
                f"{abs(kappa[i]):.4f} 1/m at s={s[i]:.1f} m)"
            )
        x_qp = np.clip(np.asarray(res.x, dtype=np.float64), lo, hi)
        y_warm = np.asarray(res.y, dtype=np.float64)
        if ws is None:  # guess: what OSQP leaves at a bound with a multiplier
            tau = 1e-4  # [m]
            guess = np.zeros(n, dtype=np.int8)
            guess[(x_qp <= lo + tau) & (y_warm[:n] < 0)] = -1
            guess[(x_qp >= hi - tau) & (y_warm[:n] > 0)] = 1
            ws = _WorkingSet(guess, np.zeros(n, dtype=np.int8))
        exact = _active_set(
            H, g, sp.csr_matrix(J), lo, hi, zl, zu, x_qp, ws, cfg.active_set_max_iter
        )
        if exact is None:
            log.warning(
                "%s: iteration %d: active-set refinement did not finish in %d steps; "
                "using OSQP's solution",
                track.name,
                it,
                cfg.active_set_max_iter,
            )
            ws = None  # guess again from OSQP next time
        else:
            x_qp, ws, _ = exact
        d = x_qp - alpha
        found = _line_search(alpha, d, f_k, viol_k, lo, hi, cost, cfg.step_factors, viol_tol)
        if found is None:  # no step lowers the cost: a stationary point of Σκ²
            w_best, step = 0.0, 0.0
        else:
            w_best, a_new, f_k, viol_k = found
            step = float(np.max(np.abs(a_new - alpha)))
            alpha = a_new
        steps.append(step)
        log.debug(
            "%s: iteration %d: OSQP %d its, step factor %g, max |Δα| %.4f m, h Σκ² %.6f",
            track.name,
            it,
            res.info.iter,
            w_best,
            step,
            f_k,
        )
        if step < cfg.tol_alpha:
            converged = viol_k <= viol_tol
            break
    if viol_k > viol_tol:
        log.warning("%s: the line exceeds kappa_max = %g 1/m by %.2g 1/m", track.name, kmax, viol_k)
    geometry = line_from_offsets(track, s, alpha, ds=cfg.ds)
    return MinCurvatureResult(
        s_center=s,
        alpha=alpha,
        alpha_min=lo,
        alpha_max=hi,
        kappa=grid.curvature(alpha),
        iterations=len(steps),
        converged=converged,
        cost=f_k,
        cost_center=cost_center,
        steps=tuple(steps),
        geometry=geometry,
    )


# --------------------------------------------------------------------------- geometry
def line_from_offsets(
    track: Track, s_center: npt.ArrayLike, alpha: npt.ArrayLike, *, ds: float = 1.0
) -> LineGeometry:
    """The closed line through ``track.to_cartesian(s_center, alpha)``, resampled along itself.

    ``s_center`` (n,) [m] increasing centerline arc lengths within one lap (n ≥ 4), ``alpha``
    (n,) [m] the offsets there (positive left). A periodic cubic spline through the points
    (chord-length parameter) is resampled at ``N = round(length / ds)`` points uniformly
    spaced along its own arc length from the first point; each point is projected back onto
    the centerline (searched near the known foot point, so crossovers are safe).
    """
    _check_track(track)
    sc = np.asarray(s_center, dtype=np.float64)
    a = np.asarray(alpha, dtype=np.float64)
    if sc.ndim != 1 or a.shape != sc.shape or sc.size < 4:
        raise RacelineError(
            f"s_center and alpha must be (n,) arrays with n >= 4, got {sc.shape} and {a.shape}"
        )
    if not (np.all(np.isfinite(sc)) and np.all(np.isfinite(a))):
        raise RacelineError("s_center and alpha must be finite")
    if np.any(np.diff(sc) <= 0) or sc[-1] - sc[0] >= track.L:
        raise RacelineError("s_center must increase and span less than one lap")
    if not (math.isfinite(ds) and ds > 0):
        raise RacelineError(f"ds must be > 0, got {ds}")
    pose = track.to_cartesian(sc, a)
    pts = np.column_stack([pose.x, pose.y])
    closed = np.vstack([pts, pts[:1]])
    chord = np.hypot(*np.diff(closed, axis=0).T)
    if np.any(chord < 1e-9):
        raise RacelineError("two consecutive line points coincide")
    u = np.concatenate([[0.0], np.cumsum(chord)])
    spline = CubicSpline(u, closed, bc_type="periodic")
    sigma_f, u_f = arc_length_table(spline, u)
    length = float(sigma_f[-1])
    N = max(8, round(length / ds))
    sigma = np.asarray(np.arange(N) * (length / N), dtype=np.float64)
    u_k = np.interp(sigma, sigma_f, u_f)
    r, d1, d2 = spline(u_k), spline(u_k, 1), spline(u_k, 2)
    speed = np.hypot(d1[:, 0], d1[:, 1])
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3
    psi = np.arctan2(d1[:, 1], d1[:, 0])
    psi = np.where(psi <= -np.pi, np.pi, psi)
    s_hint = np.interp(u_k, u, np.append(sc, sc[0] + track.L))
    fr = track.to_frenet(r[:, 0], r[:, 1], s_hint)
    return LineGeometry(
        s=sigma,
        x=np.asarray(r[:, 0], dtype=np.float64),
        y=np.asarray(r[:, 1], dtype=np.float64),
        psi=np.asarray(psi, dtype=np.float64),
        kappa=np.asarray(kappa, dtype=np.float64),
        l=np.asarray(fr.l, dtype=np.float64),
        s_center=np.asarray(fr.s, dtype=np.float64),
        length=length,
        track_length=track.L,
    )
