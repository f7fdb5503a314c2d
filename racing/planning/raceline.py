"""Minimum-curvature racing line and minimum-time speed profile (Heilmeier et al. 2019).

**The line**: the minimum-curvature QP and its iterative variant of Heilmeier, Wischnewski,
Hermansdorfer et al., "Minimum curvature trajectory planning and control for an autonomous
race car", Vehicle System Dynamics 58(10), 2020 (online 2019). The centerline is resampled
at ``n`` points ``r_i`` a uniform ``h ≈ ds_opt`` apart; the line is ``p_i = r_i + α_i n_i``
with ``n_i`` the unit LEFT normal, so ``α_i`` is the Frenet offset ``l``
(``docs/conventions.md``). Periodic central differences give
``p'_i = (p_{i+1} - p_{i-1}) / 2h``, ``p''_i = (p_{i+1} - 2 p_i + p_{i-1}) / h²`` and the
curvature ``κ_i = (p'_i × p''_i) / |p'_i|³`` (positive left). Each iteration k linearises
around the current offsets, ``κ ≈ κ^k + J (α - α^k)`` with the exact sparse Jacobian
``J = ∂κ/∂α`` (three non-zeros a row, periodic), and solves the QP::

    min_α   ½ αᵀ P α + qᵀ α,   P = 2h JᵀJ,   q = 2h Jᵀ κ0,   κ0 = κ^k - J α^k
    s.t.    α_min ≤ α ≤ α_max                    (track edges less w_car/2 + margin)
            -κ_max - κ0 ≤ J α ≤ κ_max - κ0       (linearised curvature limit)

that is ``min h Σ κ_lin,i²``, with OSQP (constraint matrix ``A = [I; J]``). OSQP's ADMM is
slow to converge on this problem: ``P`` is a squared second difference, so lines that
differ by a long, gentle bend cost almost the same, and OSQP's own polish fails. Its solution
is therefore used as the starting guess of an exact primal active-set refinement (each step
one sparse KKT solve); the working set is carried to the next iteration. The new line is
accepted after a short line search on the exact (not linearised) ``h Σ κ²`` along the QP step
(step factors 2, 1, ½), then the problem is re-linearised, until ``max |Δα| < tol_alpha`` or
``max_iterations``. TUM's formulation keeps the reference line's first derivatives fixed
and works on spline coefficients; ``J`` here also carries the dependence of ``p'`` on ``α``,
which makes the iteration a Gauss–Newton method on ``Σ κ²``.

The line is then a periodic cubic spline through the ``p_i``, resampled at a uniform
spacing ``≈ ds`` along ITS OWN arc length ``s`` (shorter than the centerline's through the
corners), with ``psi``, ``kappa`` from the spline and, for every point, its Frenet
coordinates ``s_center`` (arc length of the centerline foot point) and ``l``.

**The speed**: the quasi-steady-state forward-backward solver of the same paper, on the
line's points i = 0..N-1, ``Δs`` apart, closed (N ≡ 0), under an `Envelope`:

1. lateral limit: the largest ``v_i ≤ v_max`` with ``v_i² |κ_i| ≤ a_y,max(v_i)``;
2. backward pass (braking): ``v_i² ≤ v_{i+1}² + 2 Δs a_x,avail^dec(v_i² κ_i, v_i)``,
   solved for ``v_i`` by bisection (implicit, so the braking point itself is inside E);
3. forward pass (traction): ``v_{i+1}² ≤ v_i² + 2 Δs a_x,avail^acc(v_i² κ_i, v_i)``;
4. passes 2–3 around the lap from the slowest point until nothing changes (periodic).

``a_x,i = (v_{i+1}² - v_i²) / 2Δs`` is the (constant) acceleration over the segment from
point i to i+1, so ``η_env(a_x,i, v_i² κ_i, v_i) ≤ 1`` holds at every point. The envelope
already contains drag and the power limit; nothing else is subtracted. The lap time is
``Σ 2Δs / (v_i + v_{i+1})`` (exact for constant acceleration over a segment).

``racing_line`` runs both, caches the result per (track, settings, envelope) in memory and on
disk (``$LIMITRACE_CACHE/racelines`` or ``~/.cache/limitrace/racelines``), and returns a
`RacingLine`. Command line (formulation, table and pictures in ``docs/raceline.md``)::

    python -m racing.planning.raceline --track yas_north --plot docs/img/raceline_yas_north.png
"""

from __future__ import annotations

import argparse
import bisect
import dataclasses
import hashlib
import json
import logging
import math
import os
import sys
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import osqp
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.interpolate import CubicSpline

from racing.track import Track, load_track
from racing.world_model.envelope import Envelope, EnvelopeGrid

__all__ = [
    "LineGeometry",
    "MinCurvatureResult",
    "RacelineError",
    "RacelineSettings",
    "RacingLine",
    "RacingLineSample",
    "SpeedProfile",
    "clear_memory_cache",
    "line_from_offsets",
    "main",
    "min_curvature_offsets",
    "raceline_cache_dir",
    "racing_line",
    "speed_profile",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int8]

log = logging.getLogger(__name__)

_ALGORITHM_VERSION = "raceline-1"  # part of the cache key: bump when results change
_MEMORY_CACHE_SIZE = 16  # [-] racing lines kept in memory (LRU)

# 5-point Gauss-Legendre rule on [0, 1] for the arc length of spline pieces
_GL_X, _GL_W = np.polynomial.legendre.leggauss(5)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W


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


# --------------------------------------------------------------------------- results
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


@dataclass(frozen=True)
class SpeedProfile:
    """Minimum-time speed on a `LineGeometry`; arrays (N,) at the line's points.

    ``a_x[i]`` is the constant acceleration from point i to i+1 (the last one closes the
    lap to point 0), ``a_y = v² κ``, ``v_lateral`` the lateral (pure cornering) limit.
    """

    v: FloatArray  # [m/s]
    a_x: FloatArray  # [m/s²]
    a_y: FloatArray  # [m/s²]
    v_lateral: FloatArray  # [m/s] min(v_max, largest v with v²|κ| <= a_y,max(v))
    lap_time: float  # [s]
    passes: int  # [-] backward + forward pass pairs until nothing changed


@dataclass(frozen=True)
class RacingLineSample:
    """`RacingLine.at`: the line interpolated at arc lengths s; arrays of the shape of s."""

    s: FloatArray  # [m] wrapped to [0, length)
    x: FloatArray  # [m]
    y: FloatArray  # [m]
    psi: FloatArray  # [rad] in (-π, π]
    kappa: FloatArray  # [1/m]
    v: FloatArray  # [m/s]
    a_x: FloatArray  # [m/s²]
    l: FloatArray  # [m] Frenet offset from the centerline  # noqa: E741
    s_center: FloatArray  # [m] centerline arc length, in [0, track_length)


_COLUMNS = ("s", "x", "y", "psi", "kappa", "v", "a_x", "l", "s_center")


@dataclass(frozen=True, eq=False)
class RacingLine:
    """The racing line of a track: geometry, speed and acceleration; arrays (N,).

    ``s`` [m] is the line's OWN arc length (uniform, ``ds = length / N`` apart, from the
    point on the centerline's s = 0 normal); ``x, y`` [m]; ``psi`` [rad]; ``kappa`` [1/m]
    (positive left); ``v`` [m/s]; ``a_x`` [m/s²] from point i to i+1; ``l`` [m] and
    ``s_center`` [m] the Frenet coordinates of each point w.r.t. the track centerline.
    ``to_array()`` is the (N, 7) ``raceline`` of the ``sim/track`` message.
    """

    s: FloatArray
    x: FloatArray
    y: FloatArray
    psi: FloatArray
    kappa: FloatArray
    v: FloatArray
    a_x: FloatArray
    l: FloatArray  # noqa: E741
    s_center: FloatArray
    lap_time: float  # [s]
    length: float  # [m] lap length along the line
    track_name: str
    track_length: float  # [m] centerline lap length L
    settings: RacelineSettings
    iterations: int  # [-] QPs of the minimum-curvature iteration
    converged: bool  # the minimum-curvature iteration met tol_alpha
    _closed: dict[str, FloatArray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = self.s.size
        closed: dict[str, FloatArray] = {}
        for k in _COLUMNS:
            a = np.array(getattr(self, k), dtype=np.float64)
            if a.shape != (n,):
                raise RacelineError(f"RacingLine.{k} has shape {a.shape}, expected ({n},)")
            a.setflags(write=False)
            object.__setattr__(self, k, a)
        closed["s"] = np.append(self.s, self.length)
        for k in ("x", "y", "kappa", "v", "a_x", "l"):
            a = getattr(self, k)
            closed[k] = np.append(a, a[0])
        psi = np.unwrap(np.append(self.psi, self.psi[0]))
        psi[-1] = psi[0] + np.round((psi[-1] - psi[0]) / (2 * np.pi)) * 2 * np.pi
        closed["psi"] = psi
        L_c = self.track_length
        step = np.mod(np.diff(np.append(self.s_center, self.s_center[0])) + 0.5 * L_c, L_c)
        closed["s_center"] = self.s_center[0] + np.concatenate([[0.0], np.cumsum(step - 0.5 * L_c)])
        object.__setattr__(self, "_closed", closed)

    @property
    def N(self) -> int:
        return int(self.s.size)

    @property
    def ds(self) -> float:
        """Spacing of the points along the line [m]."""
        return self.length / self.N

    @property
    def a_y(self) -> FloatArray:
        """Lateral acceleration ``v² κ`` [m/s²], (N,)."""
        return np.asarray(self.v**2 * self.kappa, dtype=np.float64)

    def to_array(self) -> FloatArray:
        """(N, 7) columns ``s, x, y, psi, kappa, v, a_x`` (the ``sim/track`` ``raceline``)."""
        return np.column_stack([self.s, self.x, self.y, self.psi, self.kappa, self.v, self.a_x])

    def at(self, s: npt.ArrayLike) -> RacingLineSample:
        """The line at arc lengths ``s`` [m] of the line (any shape, wrapped mod ``length``).

        Linear interpolation between the points (they are ``ds`` ≈ 1 m apart: positions
        are off the spline by < κ ds²/8 ≈ 1 mm); ``psi`` and ``s_center`` across their wraps.
        """
        s_arr = np.asarray(s, dtype=np.float64)
        sw = np.mod(s_arr, self.length)
        sw = np.where(sw >= self.length, 0.0, sw)
        c = self._closed
        out = {k: np.interp(sw, c["s"], c[k]) for k in c if k != "s"}
        psi = np.mod(out["psi"] + np.pi, 2 * np.pi) - np.pi
        psi = np.where(psi <= -np.pi, np.pi, psi)
        return RacingLineSample(
            s=sw,
            x=out["x"],
            y=out["y"],
            psi=psi,
            kappa=out["kappa"],
            v=out["v"],
            a_x=out["a_x"],
            l=out["l"],
            s_center=np.mod(out["s_center"], self.track_length),
        )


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
def _arc_table(spline: CubicSpline, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Arc length of a spline at 8 sub-points per piece: (sigma_fine, u_fine), (8n+1,)."""
    sub = 8
    du = np.diff(u)
    uf = np.append((u[:-1, None] + du[:, None] * (np.arange(sub) / sub)[None, :]).ravel(), u[-1])
    duf = np.diff(uf)
    d = spline(uf[:-1, None] + duf[:, None] * _GL_X[None, :], 1)  # (8n, 5, 2)
    lengths = duf * (np.hypot(d[..., 0], d[..., 1]) @ _GL_W)
    return np.concatenate([[0.0], np.cumsum(lengths)]), uf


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
    sigma_f, u_f = _arc_table(spline, u)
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


# --------------------------------------------------------------------------- the speed
class _EnvelopeTable:
    """An `Envelope`'s limits tabulated on its speed grid, evaluated as plain floats.

    ``Envelope.limits`` interpolates E0 linearly and scales it, so the scaled values at the
    grid speeds, interpolated linearly (clamped at the ends), are the same function.
    """

    def __init__(self, env: Envelope) -> None:
        v = np.asarray(env.E0.speeds, dtype=np.float64)
        lim = env.limits(v)
        self.v = v.tolist()
        self.acc = np.asarray(lim.a_x_acc).tolist()
        self.dec = np.asarray(lim.a_x_dec).tolist()
        self.lat = np.asarray(lim.a_y).tolist()
        self.c = np.asarray(lim.c).tolist()
        self.arrays = (v, np.asarray(lim.a_y, dtype=np.float64))

    def _at(self, v: float) -> tuple[int, float]:
        sv = self.v
        if v <= sv[0]:
            return 0, 0.0
        if v >= sv[-1]:
            return len(sv) - 2, 1.0
        j = bisect.bisect_right(sv, v) - 1
        return j, (v - sv[j]) / (sv[j + 1] - sv[j])

    def a_x(self, v: float, a_y: float, braking: bool) -> float:
        """``Envelope.a_x_available(a_y, v, braking=...)`` for one point."""
        j, t = self._at(v)
        lat = self.lat[j] + t * (self.lat[j + 1] - self.lat[j])
        c = self.c[j] + t * (self.c[j + 1] - self.c[j])
        tab = self.dec if braking else self.acc
        a = tab[j] + t * (tab[j + 1] - tab[j])
        frac = 1.0 - (abs(a_y) / lat) ** c
        return a * frac ** (1.0 / c) if frac > 0.0 else 0.0


def _lateral_limit(kappa: FloatArray, table: _EnvelopeTable, v_max: float) -> FloatArray:
    """The largest v ≤ v_max with v²|κ| ≤ a_y,max(v) below which every speed is feasible."""
    v_env, ay_env = table.arrays
    k = np.abs(kappa)
    grid = np.linspace(0.0, v_max, max(2, math.ceil(v_max / 0.5) + 1))
    ok = grid[None, :] ** 2 * k[:, None] <= np.interp(grid, v_env, ay_env)[None, :]
    first_bad = np.argmax(~ok, axis=1)
    limited = ~ok.all(axis=1)
    out = np.full(k.size, v_max)
    if np.any(limited):
        j = first_bad[limited]
        lo, hi = grid[j - 1], grid[j]
        kk = k[limited]
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            feas = mid**2 * kk <= np.interp(mid, v_env, ay_env)
            lo = np.where(feas, mid, lo)
            hi = np.where(feas, hi, mid)
        out[limited] = lo
    return out


def speed_profile(
    geometry: LineGeometry, envelope: Envelope, settings: RacelineSettings | None = None
) -> SpeedProfile:
    """Minimum-time speed on a closed line under ``envelope`` (module docstring, steps 1-4).

    Uses the envelope as passed (``settings.use_nominal`` applies to `racing_line` only) and
    ``settings.v_max``. Every point satisfies ``η_env(a_x, v² κ, v) ≤ 1`` with ``a_x`` the
    acceleration to the next point, across the start line too.
    """
    cfg = settings if settings is not None else RacelineSettings()
    if not isinstance(envelope, Envelope):
        raise RacelineError(f"expected a racing.world_model.Envelope, got {type(envelope)}")
    if not isinstance(geometry, LineGeometry):
        raise RacelineError(f"expected a LineGeometry, got {type(geometry).__name__}")
    kappa = np.asarray(geometry.kappa, dtype=np.float64)
    if kappa.ndim != 1 or kappa.size < 4 or not np.all(np.isfinite(kappa)):
        raise RacelineError("the line needs at least 4 points with finite curvature")
    M = kappa.size
    ds = geometry.length / M
    table = _EnvelopeTable(envelope)
    v_lat = _lateral_limit(kappa, table, cfg.v_max)
    v = v_lat.tolist()
    k = np.abs(kappa).tolist()
    i0 = int(np.argmin(v_lat))
    a_x = table.a_x
    two_ds = 2.0 * ds

    def braking_ok(vi: float, vn: float, ki: float) -> bool:
        return vi * vi <= vn * vn + two_ds * a_x(vi, vi * vi * ki, True)

    passes = 0
    for passes in range(1, cfg.max_speed_passes + 1):  # noqa: B007
        changed = False
        for j in range(M):  # backward pass: braking into every point
            i = (i0 - 1 - j) % M
            vi, vn = v[i], v[(i + 1) % M]
            if vi <= vn or braking_ok(vi, vn, k[i]):
                continue
            lo, hi = vn, vi  # braking_ok(lo) holds, braking_ok(hi) does not
            while hi - lo > 1e-10 * hi:
                mid = 0.5 * (lo + hi)
                if braking_ok(mid, vn, k[i]):
                    lo = mid
                else:
                    hi = mid
            v[i] = lo
            changed = True
        for j in range(M):  # forward pass: traction out of every point
            i = (i0 + j) % M
            vi = v[i]
            vn = math.sqrt(vi * vi + two_ds * a_x(vi, vi * vi * k[i], False))
            if vn < v[(i + 1) % M]:
                v[(i + 1) % M] = vn
                changed = True
        if not changed:
            break
    else:
        log.warning("speed profile: still changing after %d passes", cfg.max_speed_passes)
    v_arr = np.asarray(v, dtype=np.float64)
    v_next = np.roll(v_arr, -1)
    return SpeedProfile(
        v=v_arr,
        a_x=(v_next**2 - v_arr**2) / two_ds,
        a_y=v_arr**2 * kappa,
        v_lateral=v_lat,
        lap_time=float(np.sum(two_ds / (v_arr + v_next))),
        passes=passes,
    )


# --------------------------------------------------------------------------- cache + API
_memory: OrderedDict[str, RacingLine] = OrderedDict()


def raceline_cache_dir() -> Path:
    """Where racing lines are cached: ``$LIMITRACE_CACHE/racelines``, by default
    ``~/.cache/limitrace/racelines`` (``LIMITRACE_CACHE`` names limitrace's cache root)."""
    root = os.environ.get("LIMITRACE_CACHE")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "limitrace"
    return base / "racelines"


def clear_memory_cache() -> None:
    """Forget the racing lines held in memory (files on disk stay)."""
    _memory.clear()


def _effective(envelope: Envelope, cfg: RacelineSettings) -> Envelope:
    return envelope.nominal if cfg.use_nominal else envelope


def _digest(track: Track, env: Envelope, cfg: RacelineSettings) -> str:
    """SHA-256 over everything the result depends on."""
    h = hashlib.sha256()
    h.update(f"{_ALGORITHM_VERSION}|{track.name}|{track.L!r}|{track.N}|".encode())
    for a in (track.x, track.y, track.w_left, track.w_right):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    h.update(repr(dataclasses.astuple(cfg)).encode())
    g = env.E0
    for a in (g.speeds, g.a_x_max_acc, g.a_x_max_dec, g.a_y_max, g.c):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    h.update(repr((env.rho_a, tuple(env.rho_e), env.mode_scale)).encode())
    return h.hexdigest()


def _cache_file(directory: Path, track: Track, digest: str) -> Path:
    stem = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in track.name) or "track"
    return directory / f"{stem}-{digest[:24]}.npz"


def _load(path: Path, digest: str, cfg: RacelineSettings) -> RacingLine | None:
    try:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            if meta.get("digest") != digest:
                return None
            arrays = {k: np.asarray(f[k], dtype=np.float64) for k in _COLUMNS}
        return RacingLine(
            **arrays,
            lap_time=float(meta["lap_time"]),
            length=float(meta["length"]),
            track_name=str(meta["track_name"]),
            track_length=float(meta["track_length"]),
            settings=cfg,
            iterations=int(meta["iterations"]),
            converged=bool(meta["converged"]),
        )
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError) as e:
        log.warning("ignoring unreadable racing-line cache file %s: %s", path, e)
        return None


def _save(path: Path, line: RacingLine, digest: str) -> None:
    meta = {
        "digest": digest,
        "version": _ALGORITHM_VERSION,
        "lap_time": line.lap_time,
        "length": line.length,
        "track_name": line.track_name,
        "track_length": line.track_length,
        "iterations": line.iterations,
        "converged": line.converged,
        "settings": dataclasses.asdict(line.settings),
    }
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        with tmp.open("wb") as fh:
            np.savez(fh, meta=np.array(json.dumps(meta)), **{k: getattr(line, k) for k in _COLUMNS})
        os.replace(tmp, path)
    except OSError as e:
        log.warning("could not write the racing-line cache file %s: %s", path, e)


def _assemble(
    track: Track, mc: MinCurvatureResult, prof: SpeedProfile, cfg: RacelineSettings
) -> RacingLine:
    geo = mc.geometry
    return RacingLine(
        s=geo.s,
        x=geo.x,
        y=geo.y,
        psi=geo.psi,
        kappa=geo.kappa,
        v=prof.v,
        a_x=prof.a_x,
        l=geo.l,
        s_center=geo.s_center,
        lap_time=prof.lap_time,
        length=geo.length,
        track_name=track.name,
        track_length=track.L,
        settings=cfg,
        iterations=mc.iterations,
        converged=mc.converged,
    )


def _compute(track: Track, env: Envelope, cfg: RacelineSettings) -> RacingLine:
    mc = min_curvature_offsets(track, cfg)
    return _assemble(track, mc, speed_profile(mc.geometry, env, cfg), cfg)


def racing_line(
    track: Track,
    envelope: Envelope,
    settings: RacelineSettings | None = None,
    *,
    cache: bool = True,
    cache_dir: str | os.PathLike[str] | None = None,
) -> RacingLine:
    """The minimum-curvature line of ``track`` with its minimum-time speed under E0.

    The speed profile uses ``envelope.nominal`` (E0) unless ``settings.use_nominal`` is
    False. With ``cache`` (default) the result is kept in memory and in an ``.npz`` file
    under ``cache_dir`` (default `raceline_cache_dir()`) named by a hash of the track's
    geometry, the settings and the envelope, so another process gets it without solving.
    """
    cfg = settings if settings is not None else RacelineSettings()
    if not isinstance(cfg, RacelineSettings):
        raise RacelineError(f"expected RacelineSettings, got {type(cfg).__name__}")
    _check_track(track)
    if not isinstance(envelope, Envelope):
        raise RacelineError(
            f"expected a racing.world_model.Envelope, got {type(envelope).__name__}"
        )
    env = _effective(envelope, cfg)
    if not cache:
        return _compute(track, env, cfg)
    digest = _digest(track, env, cfg)
    hit = _memory.get(digest)
    if hit is not None:
        _memory.move_to_end(digest)
        return hit
    path = _cache_file(
        Path(cache_dir) if cache_dir is not None else raceline_cache_dir(), track, digest
    )
    line = _load(path, digest, cfg)
    if line is None:
        line = _compute(track, env, cfg)
        _save(path, line, digest)
    _memory[digest] = line
    while len(_memory) > _MEMORY_CACHE_SIZE:
        _memory.popitem(last=False)
    return line


# --------------------------------------------------------------------------- command line
# A stand-in E0 for the command line and the tables in docs/raceline.md: the pure limits of
# the simulator plant's quasi-steady envelope (docs/simulator.md, racing.sim.ggv) with the
# power limit eased to 1 m/s² at 70 m/s and an elliptic-ish exponent.
_REFERENCE_E0 = EnvelopeGrid(
    speeds=np.array([10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0]),
    a_x_max_acc=np.array([10.5, 10.4, 9.8, 8.9, 6.0, 3.0, 1.0]),
    a_x_max_dec=np.array([17.3, 18.8, 21.3, 24.6, 27.4, 28.9, 29.5]),
    a_y_max=np.array([16.5, 17.4, 19.0, 21.0, 23.5, 26.4, 28.5]),
    c=np.array([1.8, 1.8, 1.9, 1.9, 2.0, 2.0, 2.0]),
)


def _tum_raceline(track_path: str) -> FloatArray | None:
    """The TUM raceline (M, 2) next to a TUM track file (``racelines/<stem>.csv``), if any."""
    p = Path(track_path)
    rl = p.parent / "racelines" / p.name
    if p.suffix != ".csv" or not rl.is_file():
        return None
    return np.loadtxt(rl, delimiter=",", comments="#", dtype=np.float64).reshape(-1, 2)


def _line_distance(track: Track, line: RacingLine, xy: npt.ArrayLike) -> tuple[float, float]:
    """Mean and max |l_line - l_other| [m] over another line's points ``xy`` (M, 2)."""
    p = np.asarray(xy, dtype=np.float64)
    fr = track.to_frenet(p[:, 0], p[:, 1])
    # our line's l as a function of the centerline s, periodic
    order = np.argsort(line.s_center)
    l_here = np.interp(fr.s, line.s_center[order], line.l[order], period=track.L)
    d = np.abs(fr.l - l_here)
    return float(np.mean(d)), float(np.max(d))


def _row(name: str, track: Track, line: RacingLine) -> str:
    al = np.abs(line.l)
    row = (
        f"| {track.name} | {track.L:.0f} | {line.length:.0f} | {line.lap_time:.2f} | "
        f"{np.max(line.v):.1f} | {np.min(line.v):.1f} | {np.mean(al):.2f} | {np.max(al):.2f} | "
        f"{line.iterations} |"
    )
    tum = _tum_raceline(name)
    if tum is not None:
        mean, mx = _line_distance(track, line, tum)
        row += f" {mean:.2f} / {mx:.2f} |"
    return row


def plot(track: Track, line: RacingLine, path: Path) -> Path:
    """Draw the line coloured by speed into ``path`` and the speed profile into
    ``<stem>_speed<suffix>`` (matplotlib, Agg backend); returns the second path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(10, 8))
    for edge in (track.left_edge(), track.right_edge()):
        e = np.vstack([edge, edge[:1]])
        ax.plot(e[:, 0], e[:, 1], color="0.35", lw=0.8)
    pts = np.column_stack([line.x, line.y])
    segs = np.stack([pts, np.roll(pts, -1, axis=0)], axis=1)
    lc = LineCollection(list(segs), cmap="plasma", linewidths=2.0)
    lc.set_array(line.v)
    ax.add_collection(lc)
    fig.colorbar(lc, ax=ax, label="v [m/s]", shrink=0.8)
    ax.plot(line.x[0], line.y[0], "k>", ms=8)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        f"{track.name}: minimum-curvature line, lap {line.lap_time:.2f} s, "
        f"v_max {np.max(line.v):.1f} m/s (edges grey; ▶ start)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

    speed_path = path.with_name(f"{path.stem}_speed{path.suffix}")
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    a1.plot(line.s, line.v, lw=1.2, label="v")
    a1.set_ylabel("v [m/s]")
    a1.grid(alpha=0.3)
    a1.set_title(f"{track.name}: speed profile under the reference E0 (lap {line.lap_time:.2f} s)")
    a2.plot(line.s, line.a_x, lw=1.0, label="a_x")
    a2.plot(line.s, line.a_y, lw=1.0, label="a_y = v²κ")
    a2.set_ylabel("a [m/s²]")
    a2.legend(loc="upper right")
    a2.grid(alpha=0.3)
    a3.plot(line.s, line.l, lw=1.0, label="l (line)")
    sc = line.s_center
    q = track.interp(sc)
    a3.plot(line.s, q.w_left, color="0.5", lw=0.8, label="edges")
    a3.plot(line.s, -q.w_right, color="0.5", lw=0.8)
    a3.set_ylabel("l [m]")
    a3.set_xlabel("s along the line [m]")
    a3.legend(loc="upper right")
    a3.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(speed_path, dpi=110)
    plt.close(fig)
    return speed_path


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m racing.planning.raceline",
        description="Minimum-curvature racing line and speed profile of a track.",
    )
    ap.add_argument("--track", nargs="+", default=["yas_north"], help="names or .csv paths")
    ap.add_argument("--plot", type=Path, help="PNG of the (first) track's line (+ _speed PNG)")
    ap.add_argument("--no-cache", action="store_true", help="solve, read and write no cache")
    ap.add_argument("--margin", type=float, help="override RacelineSettings.margin [m]")
    args = ap.parse_args(argv)
    cfg = RacelineSettings() if args.margin is None else RacelineSettings(margin=args.margin)
    env = Envelope(_REFERENCE_E0)
    head = (
        "| track | L [m] | line [m] | lap [s] | v_max [m/s] | v_min [m/s] | mean abs l [m] | "
        "max abs l [m] | iterations |"
    )
    rows = []
    for i, name in enumerate(args.track):
        track = load_track(name)
        line = racing_line(track, env, cfg, cache=not args.no_cache)
        rows.append(_row(name, track, line))
        if i == 0 and args.plot is not None:
            plot(track, line, args.plot)
    if any(r.count("|") > head.count("|") for r in rows):
        head += " vs TUM mean / max [m] |"
    sep = "|" + "---|" * (head.count("|") - 1)
    sys.stdout.write("\n".join([head, sep, *rows]) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
