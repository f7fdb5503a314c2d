"""A closed race track: centerline spline, widths and Frenet coordinates (DESIGN §9).

Conventions (``docs/conventions.md``): ``s`` is arc length along the centerline in the
driving direction, wrapped to ``[0, L)``; ``l`` is the lateral offset, positive to the
LEFT of the driving direction; ``w_left`` and ``w_right`` are positive distances from the
centerline to the edges, so a point is on track when ``-w_right(s) <= l <= w_left(s)``;
``kappa`` is positive for a left turn; ``psi`` is the heading from world +x,
counter-clockwise, in ``(-π, π]``. SI units throughout.

The centerline is a periodic cubic spline (C2, so ``kappa`` is continuous) through
points resampled at a uniform arc-length spacing ``ds ≈ TrackSettings.ds_m``; the spline
parameter is the arc length. Projections (``to_frenet``) land on the same spline that
``to_cartesian`` evaluates, so the round trip is exact to numerical precision.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
import numpy.typing as npt
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from racing.geometry import arc_length_table, wrap_progress

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class TrackError(ValueError):
    """A centerline or its widths cannot describe a closed track."""


@dataclass(frozen=True)
class TrackSettings:
    """How a `Track` is built from a centerline and how it projects points."""

    ds_m: float = 1.0  # [m] target spacing of the resampled centerline (actual ds = L / N)
    window_m: float = 25.0  # [m] default half-width of the search window around an s_hint
    search_step_m: float = 2.0  # [m] spacing of the coarse nearest-point search in the window
    newton_iters: int = 6  # [-] at most this many Newton steps onto the spline per projection
    newton_tol_m: float = 1e-4  # [m] stop once all steps are shorter (error left ≈ κ·tol² ≪ 1 µm)
    min_points: int = 8  # [-] fewest distinct centerline points accepted
    max_w_kappa: float = 0.95  # [-] w·|κ| above this on the inside of a turn is an error ...
    clip_widths: bool = False  # ... or, if True, such inner widths are cut to max_w_kappa/|κ|

    def __post_init__(self) -> None:
        if not self.ds_m > 0.0:
            raise ValueError(f"TrackSettings.ds_m must be > 0, got {self.ds_m}")
        if not self.window_m > 0.0:
            raise ValueError(f"TrackSettings.window_m must be > 0, got {self.window_m}")
        if not self.search_step_m > 0.0:
            raise ValueError(f"TrackSettings.search_step_m must be > 0, got {self.search_step_m}")
        if self.newton_iters < 1:
            raise ValueError(f"TrackSettings.newton_iters must be >= 1, got {self.newton_iters}")
        if self.min_points < 4:
            raise ValueError(f"TrackSettings.min_points must be >= 4, got {self.min_points}")
        if not 0.0 < self.max_w_kappa <= 1.0:
            raise ValueError(f"TrackSettings.max_w_kappa must be in (0, 1], got {self.max_w_kappa}")


@dataclass(frozen=True, slots=True)
class FrenetCoords:
    """Frenet coordinates of a batch of points; arrays have the broadcast input shape."""

    s: FloatArray  # [m] arc length, in [0, L)
    l: FloatArray  # [m] lateral offset, positive left  # noqa: E741


@dataclass(frozen=True, slots=True)
class FrenetPoint:
    """Frenet coordinates of one point."""

    s: float  # [m] arc length, in [0, L)
    l: float  # [m] lateral offset, positive left  # noqa: E741


@dataclass(frozen=True, slots=True)
class CartesianPose:
    """World-frame points and the centerline heading at their ``s``; input broadcast shape."""

    x: FloatArray  # [m]
    y: FloatArray  # [m]
    psi: FloatArray  # [rad] centerline heading at s, in (-π, π]


@dataclass(frozen=True, slots=True)
class TrackSample:
    """The centerline and its widths interpolated at ``s``; arrays have the shape of ``s``."""

    s: FloatArray  # [m] wrapped to [0, L)
    x: FloatArray  # [m] centerline point
    y: FloatArray  # [m]
    psi: FloatArray  # [rad] heading, in (-π, π]
    kappa: FloatArray  # [1/m] signed curvature, positive left
    w_left: FloatArray  # [m] distance to the left edge, > 0
    w_right: FloatArray  # [m] distance to the right edge, > 0


@dataclass(frozen=True, slots=True)
class TrackPoint:
    """The centerline at one ``s``, plain floats (the scalar fast path of ``interp``)."""

    s: float  # [m] wrapped to [0, L)
    x: float  # [m]
    y: float  # [m]
    psi: float  # [rad] heading, in (-π, π]
    kappa: float  # [1/m] signed curvature, positive left
    w_left: float  # [m]
    w_right: float  # [m]

    def cartesian(self, l: float) -> tuple[float, float]:  # noqa: E741
        """World point at lateral offset ``l`` [m] from this centerline point."""
        return self.x - l * math.sin(self.psi), self.y + l * math.cos(self.psi)


@dataclass(frozen=True, slots=True)
class EdgeDistances:
    """Distances from a Frenet point to the edges; negative means beyond that edge."""

    left: FloatArray  # [m] w_left(s) - l
    right: FloatArray  # [m] w_right(s) + l


def _heading(dy: FloatArray, dx: FloatArray) -> FloatArray:
    """atan2 wrapped to (-π, π] (atan2 gives -π for dy = -0.0)."""
    psi = np.arctan2(dy, dx)
    return np.where(psi <= -np.pi, np.pi, psi)


def _readonly(a: npt.ArrayLike) -> FloatArray:
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out


def _as_1d(name: str, v: npt.ArrayLike) -> FloatArray:
    a = np.asarray(v, dtype=np.float64)
    if a.ndim != 1:
        raise TrackError(f"{name} must be one-dimensional, got shape {a.shape}")
    return a


def _first_bad(mask: BoolArray) -> int:
    return int(np.flatnonzero(mask)[0])


class Track:
    """A closed track: centerline, widths and Frenet projection (DESIGN §9, S10.4).

    Build it from a closed centerline ``x, y`` (N,) in driving order (the last point
    need not repeat the first) with positive ``w_left, w_right`` (N,). The centerline is
    resampled to ``N_s = round(L / ds_m)`` points at a uniform spacing ``ds = L / N_s``.

    Attributes (read-only arrays of shape (N_s,)): ``s`` [m], ``x``, ``y`` [m],
    ``psi`` [rad], ``kappa`` [1/m], ``w_left``, ``w_right`` [m]; and ``L`` [m] the lap
    length, ``ds`` [m] the spacing, ``name``, ``meta`` (the track file's header).
    """

    def __init__(
        self,
        x: npt.ArrayLike,
        y: npt.ArrayLike,
        w_left: npt.ArrayLike,
        w_right: npt.ArrayLike,
        *,
        name: str = "track",
        meta: Mapping[str, str] | None = None,
        settings: TrackSettings | None = None,
    ) -> None:
        cfg = settings if settings is not None else TrackSettings()
        px, py, wl, wr = _validated(x, y, w_left, w_right, cfg)

        # 1. Periodic spline through the input, parameterised by chord length.
        xy = np.column_stack([px, py])
        closed = np.vstack([xy, xy[:1]])
        u = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(closed, axis=0).T))])
        spline = CubicSpline(u, closed, bc_type="periodic")
        u_in = u[:-1]  # spline parameter of the input points

        # 2. Re-parameterise by arc length: resample uniformly and refit (twice: the second
        #    pass makes the parameter equal the arc length to ~1e-7 relative).
        for _ in range(2):
            s_fine, u_fine = arc_length_table(spline, u)
            L = float(s_fine[-1])
            n = max(cfg.min_points, round(L / cfg.ds_m))
            s_k = np.linspace(0.0, L, n + 1)
            pts = spline(np.interp(s_k, s_fine, u_fine))
            pts[-1] = pts[0]
            u_in = np.interp(u_in, u_fine, s_fine)
            spline = CubicSpline(s_k, pts, bc_type="periodic")
            u = s_k
        L = float(s_k[-1])
        ds = L / n

        # Widths: periodic linear interpolation from the input points.
        w_left_k = np.interp(s_k[:-1], u_in, wl, period=L)
        w_right_k = np.interp(s_k[:-1], u_in, wr, period=L)

        # Polynomial coefficients per piece, highest power first: (n, 4) for x and y.
        c = np.asarray(spline.c, dtype=np.float64)  # (4, n, 2)
        self._cx = np.ascontiguousarray(c[:, :, 0].T)
        self._cy = np.ascontiguousarray(c[:, :, 1].T)
        self._n = n
        self._ds = ds
        self._L = L
        self._cfg = cfg

        s_open = s_k[:-1]
        d1 = spline(s_open, 1)
        d2 = spline(s_open, 2)
        speed = np.hypot(d1[:, 0], d1[:, 1])
        kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3

        self.name: str = name
        self.meta: Mapping[str, str] = MappingProxyType(dict(meta or {}))
        self.s: FloatArray = _readonly(s_open)
        self.x: FloatArray = _readonly(pts[:-1, 0])
        self.y: FloatArray = _readonly(pts[:-1, 1])
        self.psi: FloatArray = _readonly(_heading(d1[:, 1], d1[:, 0]))
        self.kappa: FloatArray = _readonly(kappa)
        w_left_k, w_right_k, clipped = self._fold(s_open, kappa, w_left_k, w_right_k, cfg, name)
        self.w_left: FloatArray = _readonly(w_left_k)
        self.w_right: FloatArray = _readonly(w_right_k)
        self.widths_clipped: int = clipped  # points whose inner width was cut (clip_widths)

        # Closed width copies (w[N] = w[0]), the KD tree, and plain lists for the scalar path.
        self._wl_closed = np.append(w_left_k, w_left_k[0])
        self._wr_closed = np.append(w_right_k, w_right_k[0])
        self._tree = cKDTree(np.column_stack([self.x, self.y]))
        self._z = self.x + 1j * self.y
        # the centerline as complex numbers, padded periodically for the window search
        stride, k = self._window(cfg.window_m)
        self._pad = min(k * stride + 1, n)
        self._z_pad = np.concatenate([self._z[n - self._pad :], self._z, self._z[: self._pad]])
        self._x_list: list[float] = self.x.tolist()
        self._y_list: list[float] = self.y.tolist()
        self._wl_list: list[float] = self._wl_closed.tolist()
        self._wr_list: list[float] = self._wr_closed.tolist()
        self._coef_list: list[tuple[float, ...]] = [
            tuple(r) for r in np.hstack([self._cx, self._cy]).tolist()
        ]
        self._frozen = True

    def __setattr__(self, key: str, value: object) -> None:
        if getattr(self, "_frozen", False):
            raise AttributeError(f"Track is immutable: cannot set {key!r}")
        object.__setattr__(self, key, value)

    # ------------------------------------------------------------------ properties
    @property
    def L(self) -> float:
        """Lap length [m]."""
        return self._L

    @property
    def ds(self) -> float:
        """Spacing of the resampled centerline [m] (= L / N)."""
        return self._ds

    @property
    def N(self) -> int:
        """Number of resampled centerline points."""
        return self._n

    @property
    def settings(self) -> TrackSettings:
        return self._cfg

    def __repr__(self) -> str:
        return f"Track(name={self.name!r}, L={self._L:.1f} m, N={self._n}, ds={self._ds:.3f} m)"

    # ------------------------------------------------------------------ evaluation
    def wrap_s(self, s: npt.ArrayLike) -> FloatArray:
        """Wrap arc length ``s`` [m] (any shape, any real) to ``[0, L)``."""
        w = np.mod(np.asarray(s, dtype=np.float64), self._L)
        return np.where(w >= self._L, 0.0, w)

    def _piece(self, s_wrapped: FloatArray) -> tuple[npt.NDArray[np.intp], FloatArray]:
        i = np.minimum((s_wrapped / self._ds).astype(np.intp), self._n - 1)
        return i, s_wrapped - i * self._ds

    def _eval(
        self, s_wrapped: FloatArray, order: int
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """r, r' and (order 2) r'' of the spline at wrapped s, each (M,) for x and y."""
        i, t = self._piece(s_wrapped)
        a = self._cx[i]
        b = self._cy[i]
        rx = ((a[:, 0] * t + a[:, 1]) * t + a[:, 2]) * t + a[:, 3]
        ry = ((b[:, 0] * t + b[:, 1]) * t + b[:, 2]) * t + b[:, 3]
        dx = (3.0 * a[:, 0] * t + 2.0 * a[:, 1]) * t + a[:, 2]
        dy = (3.0 * b[:, 0] * t + 2.0 * b[:, 1]) * t + b[:, 2]
        if order < 2:
            return rx, ry, dx, dy, dx, dy
        ddx = 6.0 * a[:, 0] * t + 2.0 * a[:, 1]
        ddy = 6.0 * b[:, 0] * t + 2.0 * b[:, 1]
        return rx, ry, dx, dy, ddx, ddy

    def _widths_at(self, s_wrapped: FloatArray) -> tuple[FloatArray, FloatArray]:
        """w_left, w_right at wrapped s: linear between the uniform samples (any shape)."""
        i, t = self._piece(s_wrapped)
        f = t / self._ds
        wl, wr = self._wl_closed, self._wr_closed
        return wl[i] + f * (wl[i + 1] - wl[i]), wr[i] + f * (wr[i + 1] - wr[i])

    def interp(self, s: npt.ArrayLike) -> TrackSample:
        """Centerline point, ``psi``, ``kappa`` and widths at ``s`` [m] (any shape, mod L)."""
        s_arr = np.asarray(s, dtype=np.float64)
        shape = s_arr.shape
        sw = self.wrap_s(s_arr.ravel())
        rx, ry, dx, dy, ddx, ddy = self._eval(sw, 2)
        speed = np.hypot(dx, dy)
        kappa = (dx * ddy - dy * ddx) / speed**3
        wl, wr = self._widths_at(sw)
        return TrackSample(
            s=sw.reshape(shape),
            x=rx.reshape(shape),
            y=ry.reshape(shape),
            psi=_heading(dy, dx).reshape(shape),
            kappa=kappa.reshape(shape),
            w_left=wl.reshape(shape),
            w_right=wr.reshape(shape),
        )

    def to_cartesian(self, s: npt.ArrayLike, l: npt.ArrayLike) -> CartesianPose:  # noqa: E741
        """World point at Frenet ``(s, l)`` [m] and the centerline heading there.

        ``s`` and ``l`` broadcast together; ``s`` is wrapped mod L. The point is
        ``r(s) + l · n(s)`` with ``n`` the unit left normal of the centerline.
        """
        s_b, l_b = np.broadcast_arrays(np.asarray(s, np.float64), np.asarray(l, np.float64))
        shape = s_b.shape
        rx, ry, dx, dy, _, _ = self._eval(self.wrap_s(s_b.ravel()), 1)
        speed = np.hypot(dx, dy)
        tx, ty = dx / speed, dy / speed
        lf = l_b.ravel()
        return CartesianPose(
            x=(rx - lf * ty).reshape(shape),
            y=(ry + lf * tx).reshape(shape),
            psi=_heading(ty, tx).reshape(shape),
        )

    # ------------------------------------------------------------------ projection
    def to_frenet(
        self,
        x: npt.ArrayLike,
        y: npt.ArrayLike,
        s_hint: npt.ArrayLike | None = None,
        *,
        window_m: float | None = None,
    ) -> FrenetCoords:
        """Project world points ``(x, y)`` [m] onto the centerline: Frenet ``(s, l)``.

        ``x``, ``y`` and ``s_hint`` broadcast together (any shape; the result has the
        broadcast shape). Without ``s_hint`` the nearest resampled centerline point (KD
        tree) seeds a Newton refinement onto the spline: the globally closest foot point.
        With ``s_hint`` [m] (e.g. the previous ``s`` of each point) the search stays within
        ``s_hint ± window_m`` (default ``settings.window_m``), so a crossover or the other
        leg of a hairpin is never picked up; the result is clamped to that window.
        """
        xb, yb = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        if s_hint is not None:
            hb = np.asarray(s_hint, np.float64)
            xb, yb, hb = np.broadcast_arrays(xb, yb, hb)
        shape = xb.shape
        px = xb.ravel()
        py = yb.ravel()
        n, ds = self._n, self._ds
        step_max = ds
        if s_hint is None:
            _, idx = self._tree.query(np.column_stack([px, py]))
            s = np.asarray(idx, dtype=np.float64) * ds
            lo = hi = None
        else:
            w = float(window_m if window_m is not None else self._cfg.window_m)
            stride, k = self._window(w)
            step_max = stride * ds
            h = self.wrap_s(hb.ravel())
            i0 = np.rint(h / ds).astype(np.intp)
            offs = stride * np.arange(-k, k + 1)
            cand = i0[:, None] + offs[None, :]  # (M, 2k+1) unwrapped sample indices
            pad = self._pad
            if k * stride + 1 <= pad:
                zc = self._z_pad.take(cand + pad) - (px + 1j * py)[:, None]
            else:
                zc = self._z.take(np.mod(cand, n)) - (px + 1j * py)[:, None]
            best = np.argmin(zc.real**2 + zc.imag**2, axis=1)
            s = cand[np.arange(cand.shape[0]), best] * ds
            lo, hi = h - w, h + w
        tol = self._cfg.newton_tol_m
        for _ in range(self._cfg.newton_iters):
            rx, ry, dx, dy, ddx, ddy = self._eval(self.wrap_s(s), 2)
            ex, ey = rx - px, ry - py
            f = ex * dx + ey * dy
            g = dx * dx + dy * dy
            fp = np.maximum(g + ex * ddx + ey * ddy, 0.1 * g)
            step = np.clip(-f / fp, -step_max, step_max)
            s = s + step
            if lo is not None and hi is not None:
                s = np.clip(s, lo, hi)
            if float(np.max(np.abs(step), initial=0.0)) < tol:
                break
        sw = self.wrap_s(s)
        rx, ry, dx, dy, _, _ = self._eval(sw, 1)
        lat = (dx * (py - ry) - dy * (px - rx)) / np.hypot(dx, dy)
        return FrenetCoords(s=sw.reshape(shape), l=lat.reshape(shape))

    def to_frenet_point(
        self,
        x: float,
        y: float,
        s_hint: float | None = None,
        *,
        window_m: float | None = None,
    ) -> FrenetPoint:
        """`to_frenet` for one point [m], in plain Python floats (the 200 Hz fast path)."""
        n, ds, L = self._n, self._ds, self._L
        coef = self._coef_list
        lo = -math.inf
        hi = math.inf
        step_max = ds
        if s_hint is None:
            _, i_near = self._tree.query((x, y))
            s = int(i_near) * ds
        else:
            w = float(window_m if window_m is not None else self._cfg.window_m)
            stride, k = self._window(w)
            step_max = stride * ds
            h = float(s_hint) % L
            i0 = round(h / ds)
            xs = self._x_list
            ys = self._y_list
            best = math.inf
            j_best = i0
            for j in range(i0 - k * stride, i0 + k * stride + 1, stride):
                jj = j % n
                ex = xs[jj] - x
                ey = ys[jj] - y
                d2 = ex * ex + ey * ey
                if d2 < best:
                    best = d2
                    j_best = j
            s = j_best * ds
            lo = h - w
            hi = h + w
        tol = self._cfg.newton_tol_m
        for _ in range(self._cfg.newton_iters):
            sw = s % L
            i = min(int(sw / ds), n - 1)
            t = sw - i * ds
            a3, a2, a1, a0, b3, b2, b1, b0 = coef[i]
            ex = ((a3 * t + a2) * t + a1) * t + a0 - x
            ey = ((b3 * t + b2) * t + b1) * t + b0 - y
            dx = (3.0 * a3 * t + 2.0 * a2) * t + a1
            dy = (3.0 * b3 * t + 2.0 * b2) * t + b1
            g = dx * dx + dy * dy
            fp = g + ex * (6.0 * a3 * t + 2.0 * a2) + ey * (6.0 * b3 * t + 2.0 * b2)
            step = -(ex * dx + ey * dy) / max(fp, 0.1 * g)
            step = min(max(step, -step_max), step_max)
            s = min(max(s + step, lo), hi)
            if abs(step) < tol:
                break
        sw = s % L
        if sw >= L:
            sw = 0.0
        i = min(int(sw / ds), n - 1)
        t = sw - i * ds
        a3, a2, a1, a0, b3, b2, b1, b0 = coef[i]
        rx = ((a3 * t + a2) * t + a1) * t + a0
        ry = ((b3 * t + b2) * t + b1) * t + b0
        dx = (3.0 * a3 * t + 2.0 * a2) * t + a1
        dy = (3.0 * b3 * t + 2.0 * b2) * t + b1
        lat = (dx * (y - ry) - dy * (x - rx)) / math.hypot(dx, dy)
        return FrenetPoint(s=sw, l=lat)

    def _window(self, window_m: float) -> tuple[int, int]:
        """(stride, k): search samples i0 + stride·j for j in [-k, k] around a hint."""
        stride = max(1, round(self._cfg.search_step_m / self._ds))
        k = min(math.ceil(window_m / (stride * self._ds)), self._n // (2 * stride))
        return stride, k

    # ------------------------------------------------------------------ edges
    def sample_point(self, s: float) -> TrackPoint:
        """`interp` for one ``s`` [m] (any real, wrapped mod L), in plain Python floats."""
        n, ds, L = self._n, self._ds, self._L
        sw = s % L
        if sw >= L:
            sw = 0.0
        i = min(int(sw / ds), n - 1)
        t = sw - i * ds
        a3, a2, a1, a0, b3, b2, b1, b0 = self._coef_list[i]
        dx = (3.0 * a3 * t + 2.0 * a2) * t + a1
        dy = (3.0 * b3 * t + 2.0 * b2) * t + b1
        ddx = 6.0 * a3 * t + 2.0 * a2
        ddy = 6.0 * b3 * t + 2.0 * b2
        v = math.hypot(dx, dy)
        f = t / ds
        wl, wr = self._wl_list, self._wr_list
        return TrackPoint(
            s=sw,
            x=((a3 * t + a2) * t + a1) * t + a0,
            y=((b3 * t + b2) * t + b1) * t + b0,
            psi=math.atan2(dy, dx),
            kappa=(dx * ddy - dy * ddx) / (v * v * v),
            w_left=wl[i] + f * (wl[i + 1] - wl[i]),
            w_right=wr[i] + f * (wr[i + 1] - wr[i]),
        )

    def edge_distances(self, s: npt.ArrayLike, l: npt.ArrayLike) -> EdgeDistances:  # noqa: E741
        """Distances [m] of Frenet points to the left (``w_left - l``) and right
        (``w_right + l``) edges; ``s``, ``l`` broadcast, negative means beyond the edge."""
        s_b, l_b = np.broadcast_arrays(np.asarray(s, np.float64), np.asarray(l, np.float64))
        sw = self.wrap_s(s_b)
        wl, wr = self._widths_at(sw)
        return EdgeDistances(left=wl - l_b, right=wr + l_b)

    def on_track(
        self,
        s: npt.ArrayLike,
        l: npt.ArrayLike,  # noqa: E741
        margin: float = 0.0,
    ) -> BoolArray:
        """Whether ``-w_right(s) + margin <= l <= w_left(s) - margin``; broadcast shape.

        ``margin`` [m] > 0 demands that much room to both edges (e.g. half the car width).
        """
        d = self.edge_distances(s, l)
        return np.asarray((d.left >= margin) & (d.right >= margin), dtype=np.bool_)

    def _normals(self) -> tuple[FloatArray, FloatArray]:
        return -np.sin(self.psi), np.cos(self.psi)

    def centerline(self) -> FloatArray:
        """The resampled centerline, (N, 2) [m], open (the first point is not repeated)."""
        return np.column_stack([self.x, self.y])

    def left_edge(self) -> FloatArray:
        """Left edge polyline, (N, 2) [m], open, in driving order."""
        nx, ny = self._normals()
        return np.column_stack([self.x + self.w_left * nx, self.y + self.w_left * ny])

    def right_edge(self) -> FloatArray:
        """Right edge polyline, (N, 2) [m], open, in driving order."""
        nx, ny = self._normals()
        return np.column_stack([self.x - self.w_right * nx, self.y - self.w_right * ny])

    # ------------------------------------------------------------------ progress
    def delta_s(self, s_to: npt.ArrayLike, s_from: npt.ArrayLike) -> FloatArray:
        """Signed progress ``s_to - s_from`` [m] unwrapped across the start line, in
        ``(-L/2, L/2]`` (broadcast shape); e.g. the gap to a car ahead, or ds per step."""
        return wrap_progress(np.asarray(s_to, np.float64) - np.asarray(s_from, np.float64), self._L)

    def unwrap_s(self, s: npt.ArrayLike, s_total0: float | None = None) -> FloatArray:
        """Continuous progress ``s_total`` [m] along a sequence ``s`` (T,) sampled often
        enough that consecutive steps are shorter than L/2; starts at ``s_total0``
        (default ``s[0]``) and keeps counting over laps."""
        s_arr = np.asarray(s, dtype=np.float64)
        if s_arr.ndim != 1:
            raise ValueError(f"unwrap_s expects a (T,) sequence, got shape {s_arr.shape}")
        if s_arr.size == 0:
            return s_arr.copy()
        start = float(s_arr[0]) if s_total0 is None else float(s_total0)
        steps = self.delta_s(s_arr[1:], s_arr[:-1])
        return start + np.concatenate([[0.0], np.cumsum(steps)])

    # ------------------------------------------------------------------ checks
    @staticmethod
    def _fold(
        s: FloatArray,
        kappa: FloatArray,
        w_left: FloatArray,
        w_right: FloatArray,
        cfg: TrackSettings,
        name: str,
    ) -> tuple[FloatArray, FloatArray, int]:
        """Check (or clip) inner widths against the radius of curvature: w·|κ| <= max_w_kappa.

        Past ``w = 1/|κ|`` the inner edge folds over itself and the Frenet frame is not
        one-to-one: the widths contradict the centerline. Returns (w_left, w_right,
        number of clipped points).
        """
        lim = cfg.max_w_kappa
        left = kappa > 0.0
        inner = np.where(left, w_left, w_right) * np.abs(kappa)
        bad = inner > lim
        if not np.any(bad):
            return w_left, w_right, 0
        if cfg.clip_widths:
            cap = lim / np.maximum(np.abs(kappa), 1e-12)
            wl = np.where(bad & left, np.minimum(w_left, cap), w_left)
            wr = np.where(bad & ~left, np.minimum(w_right, cap), w_right)
            return wl, wr, int(np.count_nonzero(bad))
        i = int(np.argmax(inner))
        side = "left" if left[i] else "right"
        w = w_left[i] if left[i] else w_right[i]
        raise TrackError(
            f"track {name!r}: self-contradicting widths at s={s[i]:.1f} m: the {side} width "
            f"{w:.2f} m reaches the turn's radius of curvature {1.0 / abs(kappa[i]):.2f} m "
            f"(w·|κ| = {inner[i]:.2f} > {lim}), so the inner edge folds over itself"
        )


OPEN_LOOP_SPACINGS = 10.0  # a closing gap this many median spacings long is an open loop
OPEN_LOOP_M = 25.0  # [m] … and at least this long


def _validated(
    x: npt.ArrayLike,
    y: npt.ArrayLike,
    w_left: npt.ArrayLike,
    w_right: npt.ArrayLike,
    cfg: TrackSettings,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Check the raw centerline; drop a last point that repeats the first."""
    arrays = {
        "x": _as_1d("x", x),
        "y": _as_1d("y", y),
        "w_left": _as_1d("w_left", w_left),
        "w_right": _as_1d("w_right", w_right),
    }
    sizes = {k: v.size for k, v in arrays.items()}
    if len(set(sizes.values())) != 1:
        raise TrackError(f"x, y, w_left and w_right must have the same length, got {sizes}")
    for k, v in arrays.items():
        bad = ~np.isfinite(v)
        if np.any(bad):
            raise TrackError(f"{k} is not finite (NaN or inf) at point {_first_bad(bad)}")
    for k in ("w_left", "w_right"):
        bad = arrays[k] <= 0.0
        if np.any(bad):
            i = _first_bad(bad)
            raise TrackError(f"{k} must be > 0 [m], got {arrays[k][i]} at point {i}")
    px, py = arrays["x"], arrays["y"]
    wl, wr = arrays["w_left"], arrays["w_right"]
    if px.size >= 2 and math.hypot(px[-1] - px[0], py[-1] - py[0]) < 1e-6:
        px, py, wl, wr = px[:-1], py[:-1], wl[:-1], wr[:-1]
    if px.size < cfg.min_points:
        raise TrackError(
            f"a closed centerline needs at least {cfg.min_points} distinct points, got {px.size}"
        )
    seg = np.hypot(np.diff(px, append=px[:1]), np.diff(py, append=py[:1]))
    bad = seg < 1e-6
    if np.any(bad):
        i = _first_bad(bad)
        raise TrackError(f"centerline points {i} and {(i + 1) % px.size} coincide")
    spacing = float(np.median(seg[:-1]))
    if seg[-1] > max(OPEN_LOOP_SPACINGS * spacing, OPEN_LOOP_M):
        raise TrackError(
            f"the centerline is not a closed loop: its last point is {seg[-1]:.1f} m from the "
            f"first, the median spacing is {spacing:.1f} m (a track file lists one lap, in "
            "driving order, ending just before its first point)"
        )
    return px, py, wl, wr
