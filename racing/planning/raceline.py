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
`RacingLine`. The QP and the settings are :mod:`racing.planning.min_curvature`. Table and
pictures (formulation in ``docs/raceline.md``)::

    python -m benchmarks.raceline --track yas_north --plot docs/img/raceline_yas_north.png
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from racing.geometry import wrap_angle
from racing.planning.min_curvature import (
    LineGeometry,
    MinCurvatureResult,
    RacelineError,
    RacelineSettings,
    _check_track,
    min_curvature_offsets,
)
from racing.track import Track
from racing.vehicle.envelope import Envelope, EnvelopeTable

__all__ = [
    "RacingLine",
    "RacingLineSample",
    "SpeedProfile",
    "clear_memory_cache",
    "raceline_cache_dir",
    "racing_line",
    "speed_profile",
]

FloatArray = npt.NDArray[np.float64]

log = logging.getLogger(__name__)

_ALGORITHM_VERSION = "raceline-1"  # part of the cache key: bump when results change
_MEMORY_CACHE_SIZE = 16  # [-] racing lines kept in memory (LRU)


# --------------------------------------------------------------------------- results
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

    def geometry(self) -> LineGeometry:
        """The line without its speeds: what `speed_profile` plans another envelope on."""
        return LineGeometry(
            s=self.s, x=self.x, y=self.y, psi=self.psi, kappa=self.kappa, l=self.l,
            s_center=self.s_center, length=self.length, track_length=self.track_length,
        )  # fmt: skip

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
        psi = wrap_angle(out["psi"])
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


# --------------------------------------------------------------------------- the speed
def _lateral_limit(kappa: FloatArray, table: EnvelopeTable, v_max: float) -> FloatArray:
    """The largest v ≤ v_max with v²|κ| ≤ a_y,max(v) below which every speed is feasible."""
    v_env, ay_env = table.v, table.T[2]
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
    table = EnvelopeTable(envelope)
    v_lat = _lateral_limit(kappa, table, cfg.v_max)
    v = v_lat.tolist()
    k = np.abs(kappa).tolist()
    i0 = int(np.argmin(v_lat))
    a_x = table.a_x_at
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
