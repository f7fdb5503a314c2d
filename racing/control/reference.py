"""From a reference path and the current state to a :class:`~racing.control.base.ControlProblem`.

A :class:`Path` is the selected trajectory τ_t* (a ``plan/trajectory`` message) or, before
the planner runs, the racing line: arrays along its own arc length σ of position, heading,
speed, longitudinal acceleration, curvature and Frenet position on the track. The
controller's reference is time-indexed: starting at the projection σ_0 of the car onto the
path, σ_{k+1} = σ_k + v(σ_k) Δt, and x_ref,k = [X, Y, ψ, v, 0, v κ](σ_k) (eq.
supp_tracking_cost's x^ref induced by τ*). Road bounds per step come from the track widths
at the reference point, shrunk by half the car width and a margin.
"""

from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from racing.geometry import wrap_angle
from racing.track import Track
from racing.vehicle.envelope import Envelope

from .base import ControlProblem

__all__ = ["LineLike", "Path", "Projection", "ReferenceSettings", "build_problem", "line_points"]

FloatArray = npt.NDArray[np.float64]


class LineLike(Protocol):
    """A closed line with speeds (a :class:`racing.planning.raceline.RacingLine`), (N,) each."""

    x: FloatArray
    y: FloatArray
    psi: FloatArray
    v: FloatArray
    a_x: FloatArray
    kappa: FloatArray
    s_center: FloatArray
    l: FloatArray  # noqa: E741


def line_points(line: LineLike) -> FloatArray:
    """(N, 9) trajectory rows ``t, x, y, psi, v, a_x, kappa, s, l`` of a line, t from its speeds."""
    seg = np.hypot(np.diff(line.x), np.diff(line.y))
    v = np.maximum(np.asarray(line.v, dtype=np.float64), 0.1)
    t = np.concatenate(([0.0], np.cumsum(seg / (0.5 * (v[1:] + v[:-1])))))
    return np.column_stack(
        (t, line.x, line.y, line.psi, line.v, line.a_x, line.kappa, line.s_center, line.l)
    )


@dataclass(frozen=True)
class ReferenceSettings:
    half_width: float = 0.95  # [m] half the car's width
    margin: float = 0.0  # [m] extra distance kept from each edge (the line keeps its own)
    v_floor: float = 1.0  # [m/s] the reference advances at least this fast
    window: int = 60  # [-] path points searched around the last projection


@dataclass(frozen=True)
class Projection:
    """Where the car is relative to the path."""

    sigma: float  # [m] arc length along the path
    index: int  # path point just before sigma
    e_y: float  # [m] signed lateral error, left of the path positive
    e_psi: float  # [rad] heading error ψ − ψ_path, wrapped
    v_ref: float  # [m/s] path speed at sigma
    kappa: float  # [1/m] path curvature at sigma
    remaining: float  # [m] path length ahead (inf for a closed path)


@dataclass(frozen=True)
class Path:
    """A reference path, arrays (N,) along its own arc length ``sigma`` [m].

    ``closed`` paths (a racing line) wrap at ``length``; open ones (a planner trajectory)
    end, and the reference holds the last point.
    """

    sigma: FloatArray
    x: FloatArray
    y: FloatArray
    psi: FloatArray
    v: FloatArray
    a_x: FloatArray
    kappa: FloatArray
    s_track: FloatArray  # [m] centerline progress of each point
    l_track: FloatArray  # [m] Frenet offset of each point
    closed: bool
    length: float  # [m] total arc length (period when closed)

    @classmethod
    def from_points(
        cls, points: npt.ArrayLike, *, track_length: float, closed: bool = False
    ) -> Path:
        """From (N, 9) rows ``t, x, y, psi, v, a_x, kappa, s, l`` (schemas.TRAJECTORY_COLUMNS).

        ``track_length`` [m] unwraps the track progress across the start line. A closed
        path gets an explicit closing point (the first one, one lap on), so sampling is
        plain interpolation modulo ``length``.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 9 or p.shape[0] < 2:
            raise ValueError(f"a path needs (N >= 2, 9) points, got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("path points must be finite")
        p = p.copy()
        p[:, 3] = np.unwrap(p[:, 3])
        p[:, 7] = np.unwrap(p[:, 7], period=track_length)
        if closed:
            last = p[0].copy()
            last[3] += 2 * math.pi * round((p[-1, 3] - p[0, 3]) / (2 * math.pi))
            last[7] += track_length * round((p[-1, 7] - p[0, 7]) / track_length)
            p = np.vstack((p, last))
        seg = np.hypot(np.diff(p[:, 1]), np.diff(p[:, 2]))
        sigma = np.concatenate(([0.0], np.cumsum(seg)))
        if np.any(seg <= 0.0):
            raise ValueError("path points must not repeat")
        return cls(
            sigma,
            p[:, 1],
            p[:, 2],
            p[:, 3],
            p[:, 4],
            p[:, 5],
            p[:, 6],
            p[:, 7],
            p[:, 8],
            closed,
            float(sigma[-1]),
        )

    @property
    def n(self) -> int:
        """Number of points (a closed path's closing point included)."""
        return int(self.sigma.size)

    @functools.cached_property
    def _sigma_v(self) -> tuple[list[float], list[float]]:
        return self.sigma.tolist(), self.v.tolist()

    def speed_at(self, sigma: float) -> float:
        """v [m/s] at one arc length ``sigma`` [m], in Python floats: np.interp of ``v`` over
        ``sigma`` (modulo ``length`` when closed, held at the ends when open)."""
        sg, v = self._sigma_v
        s = sigma % self.length if self.closed else sigma
        if not s > sg[0]:
            return v[0]
        if s >= sg[-1]:
            return v[-1]
        i = bisect.bisect_right(sg, s) - 1
        return (v[i + 1] - v[i]) / (sg[i + 1] - sg[i]) * (s - sg[i]) + v[i]

    def _wrap(self, sigma: FloatArray) -> FloatArray:
        if self.closed:
            return np.mod(sigma, self.length)
        return np.clip(sigma, 0.0, self.length)

    def sample(self, sigma: npt.ArrayLike) -> dict[str, FloatArray]:
        """Linear interpolation of every column at ``sigma`` (any shape) [m]."""
        sg = self._wrap(np.asarray(sigma, dtype=np.float64))
        cols = {
            "x": self.x,
            "y": self.y,
            "psi": self.psi,
            "v": self.v,
            "a_x": self.a_x,
            "kappa": self.kappa,
            "s_track": self.s_track,
            "l_track": self.l_track,
        }
        return {k: np.interp(sg, self.sigma, a) for k, a in cols.items()}

    def project(
        self, x: float, y: float, psi: float, hint: int | None, window: int = 60
    ) -> Projection:
        """Nearest point of the path to (x, y), searched around ``hint`` (or everywhere)."""
        n = self.n
        if hint is None:
            idx = np.arange(n)
        elif self.closed:
            idx = (hint + np.arange(-window // 4, window)) % (n - 1)  # the closing point repeats 0
        else:
            idx = np.arange(max(hint - window // 4, 0), min(hint + window, n))
        d2 = (self.x[idx] - x) ** 2 + (self.y[idx] - y) ** 2
        i = int(idx[int(np.argmin(d2))])
        # refine on the segment before and after the nearest point
        best = (math.inf, float(self.sigma[i]), i)
        m = n - 1 if self.closed else n  # distinct points
        for j in (i - 1, i):
            if not self.closed and (j < 0 or j + 1 >= n):
                continue
            j0, j1 = j % m, j % m + 1
            ax, ay = self.x[j0], self.y[j0]
            bx, by = self.x[j1], self.y[j1]
            ex, ey = bx - ax, by - ay
            seg2 = ex * ex + ey * ey
            t = 0.0 if seg2 <= 0 else min(max(((x - ax) * ex + (y - ay) * ey) / seg2, 0.0), 1.0)
            px, py = ax + t * ex, ay + t * ey
            dist2 = (x - px) ** 2 + (y - py) ** 2
            if dist2 < best[0]:
                s0 = float(self.sigma[j0])
                seg = math.sqrt(seg2)
                best = (dist2, s0 + t * seg, j0)
        _, sigma, j = best
        ref = self.sample(sigma)
        psi_p = float(ref["psi"])
        nx, ny = -math.sin(psi_p), math.cos(psi_p)
        e_y = (x - float(ref["x"])) * nx + (y - float(ref["y"])) * ny
        e_psi = wrap_angle(psi - psi_p)
        remaining = math.inf if self.closed else float(self.sigma[-1]) - sigma
        return Projection(sigma, j, e_y, e_psi, float(ref["v"]), float(ref["kappa"]), remaining)


def build_problem(
    path: Path,
    track: Track,
    x0: npt.ArrayLike,
    u_prev: npt.ArrayLike,
    envelope: Envelope,
    *,
    H: int,
    dt: float,
    wheelbase: float,
    v_max: float = 75.0,
    hint: int | None = None,
    settings: ReferenceSettings | None = None,
) -> tuple[ControlProblem, Projection]:
    """The H-step problem for state ``x0`` (6,) following ``path``, and where the car is."""
    st = settings or ReferenceSettings()
    x0 = np.asarray(x0, dtype=np.float64)
    proj = path.project(float(x0[0]), float(x0[1]), float(x0[2]), hint, st.window)
    sig = [proj.sigma]
    for _ in range(H):  # σ_{k+1} = σ_k + v(σ_k) Δt
        v_k = path.speed_at(sig[-1])
        sig.append(sig[-1] + max(min(v_k, v_max), st.v_floor) * dt)
    ref = path.sample(np.array(sig))
    v_ref = np.minimum(ref["v"], v_max)
    psi_ref = ref["psi"] + 2 * math.pi * round(
        (float(x0[2]) - float(ref["psi"][0])) / (2 * math.pi)
    )
    x_ref = np.column_stack(
        (ref["x"], ref["y"], psi_ref, v_ref, np.zeros(H + 1), v_ref * ref["kappa"])
    )
    u_ref = np.column_stack((ref["a_x"][:-1], np.arctan(wheelbase * ref["kappa"][:-1])))
    edges = track.edge_distances(ref["s_track"], ref["l_track"])  # w_left − l, w_right + l
    shrink = st.half_width + st.margin
    d_max = edges.left - shrink
    d_min = shrink - edges.right
    road = np.column_stack(
        (-np.sin(psi_ref), np.cos(psi_ref), np.maximum(d_max, 0.0), np.minimum(d_min, 0.0))
    )
    problem = ControlProblem(
        x0=x0,
        x_ref=x_ref,
        u_ref=u_ref,
        road=road,
        envelope=envelope,
        u_prev=np.asarray(u_prev, dtype=np.float64),
        dt=dt,
        v_max=v_max,
    )
    return problem, proj
