"""The g-g-v envelope (S4.3) and the physical-limit utilisations (S3.2).

The envelope is the super-ellipse of eq. supp_envelope_limit::

    (a_x / a_x,max^acc(v, μ))^c + (|a_y| / a_y,max(v, μ))^c ≤ 1      a_x ≥ 0
    (|a_x| / a_x,max^dec(v, μ))^c + (|a_y| / a_y,max(v, μ))^c ≤ 1    a_x < 0

with the limits and the exponent c tabulated over a speed grid (the nominal E0, made for
the reference friction μ_ref) and scaled online: E_t = ρ_a(w_t) ρ_e ⊙ E0
(eq. supp_online_envelope). ρ_e = (ρ_e,x^dec, ρ_e,x^acc, ρ_e,y) scales braking,
acceleration and lateral limits (eq. supp_exploration_action order); ρ_a scales all
three. One :class:`Envelope` serves the planner and the controller and travels as the
``wm/envelope`` message; :class:`EnvelopeTable` is its lookup table for the speed planners'
inner loops.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from schemas import Envelope as EnvelopeMsg

__all__ = ["Envelope", "EnvelopeGrid", "EnvelopeLimits", "EnvelopeTable"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EnvelopeGrid:
    """E0 on a speed grid (V,), all limits positive [m/s²], exponent c [-]."""

    speeds: FloatArray  # (V,) [m/s], increasing
    a_x_max_acc: FloatArray  # (V,) [m/s²]
    a_x_max_dec: FloatArray  # (V,) [m/s²], a positive magnitude
    a_y_max: FloatArray  # (V,) [m/s²]
    c: FloatArray  # (V,) [-] super-ellipse exponent, ≥ 1
    mu_ref: float = 1.0  # [-] friction the grid was made for

    def __post_init__(self) -> None:
        arrays = [
            np.asarray(getattr(self, k), dtype=np.float64)
            for k in ("speeds", "a_x_max_acc", "a_x_max_dec", "a_y_max", "c")
        ]
        n = arrays[0].shape
        if len(n) != 1 or n[0] < 2:
            raise ValueError("an envelope grid needs at least two speeds")
        for name, a in zip(("a_x_max_acc", "a_x_max_dec", "a_y_max", "c"), arrays[1:], strict=True):
            if a.shape != n:
                raise ValueError(f"{name} has shape {a.shape}, the speed grid {n}")
            if not np.all(np.isfinite(a)) or np.any(a <= 0):
                raise ValueError(f"{name} must be finite and positive")
        if np.any(np.diff(arrays[0]) <= 0):
            raise ValueError("envelope speeds must increase")
        if np.any(arrays[4] < 1.0):
            raise ValueError("the super-ellipse exponent c must be >= 1")
        for k, a in zip(
            ("speeds", "a_x_max_acc", "a_x_max_dec", "a_y_max", "c"), arrays, strict=True
        ):
            a.setflags(write=False)
            object.__setattr__(self, k, a)


@dataclass(frozen=True)
class EnvelopeLimits:
    """E_t evaluated at speeds v: arrays of the shape of v."""

    a_x_acc: FloatArray  # [m/s²]
    a_x_dec: FloatArray  # [m/s²], positive
    a_y: FloatArray  # [m/s²]
    c: FloatArray  # [-]


@dataclass(frozen=True)
class Envelope:
    """E_t = ρ_a ρ_e ⊙ E0 (eq. supp_online_envelope), with the factors that made it.

    ``mode_scale`` is the extra contraction of the Degradation mode (S9.4); ``mu`` the
    friction estimate μ_t the factor ρ_a was computed with (informative).
    """

    E0: EnvelopeGrid
    rho_a: float = 1.0  # [-] eq. supp_adaptive_factor
    rho_e: tuple[float, float, float] = (1.0, 1.0, 1.0)  # [-] dec, acc, lateral
    mode_scale: float = 1.0  # [-] Degradation contraction
    mu: float = 1.0  # [-] μ_t
    psi_temp: float = 1.0  # [-] ψ(T̄), informative
    tire_temp_c: float = 80.0  # [°C] T̄, informative
    eps_wm: float = 0.0  # [-] ε_ego^wm, informative
    _scale: tuple[float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("rho_a", "mode_scale"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if len(self.rho_e) != 3 or not all(np.isfinite(r) and r > 0 for r in self.rho_e):
            raise ValueError(f"rho_e must be three positive factors, got {self.rho_e}")
        k = self.rho_a * self.mode_scale
        object.__setattr__(
            self, "_scale", (k * self.rho_e[0], k * self.rho_e[1], k * self.rho_e[2])
        )

    # ---- evaluation -------------------------------------------------------------------------
    def limits(self, v: npt.ArrayLike) -> EnvelopeLimits:
        """The scaled limits at speed(s) ``v`` [m/s]; clamped to the grid's end speeds."""
        vv = np.asarray(v, dtype=np.float64)
        g = self.E0
        k_dec, k_acc, k_y = self._scale
        return EnvelopeLimits(
            a_x_acc=k_acc * np.interp(vv, g.speeds, g.a_x_max_acc),
            a_x_dec=k_dec * np.interp(vv, g.speeds, g.a_x_max_dec),
            a_y=k_y * np.interp(vv, g.speeds, g.a_y_max),
            c=np.interp(vv, g.speeds, g.c),
        )

    def limits_at(self, v: float) -> tuple[float, float, float, float]:
        """``limits`` for one speed, as plain floats (a_x_acc, a_x_dec, a_y, c)."""
        lim = self.limits(v)
        return float(lim.a_x_acc), float(lim.a_x_dec), float(lim.a_y), float(lim.c)

    def eta(self, a_x: npt.ArrayLike, a_y: npt.ArrayLike, v: npt.ArrayLike) -> FloatArray:
        """η_env of eq. supp_eta_env_explicit (broadcast shapes); ≤ 1 inside E_t."""
        ax, ay = np.asarray(a_x, dtype=np.float64), np.asarray(a_y, dtype=np.float64)
        lim = self.limits(v)
        ax_max = np.where(ax >= 0.0, lim.a_x_acc, lim.a_x_dec)
        return (np.abs(ax) / ax_max) ** lim.c + (np.abs(ay) / lim.a_y) ** lim.c

    def a_y_available(self, a_x: npt.ArrayLike, v: npt.ArrayLike) -> FloatArray:
        """The largest |a_y| [m/s²] inside E_t at longitudinal acceleration a_x and speed v."""
        ax = np.asarray(a_x, dtype=np.float64)
        lim = self.limits(v)
        ax_max = np.where(ax >= 0.0, lim.a_x_acc, lim.a_x_dec)
        frac = np.clip(1.0 - (np.abs(ax) / ax_max) ** lim.c, 0.0, 1.0)
        return lim.a_y * frac ** (1.0 / lim.c)

    def a_x_available(self, a_y: npt.ArrayLike, v: npt.ArrayLike, *, braking: bool) -> FloatArray:
        """The largest |a_x| [m/s²] (acceleration or braking) inside E_t at lateral a_y."""
        ay = np.asarray(a_y, dtype=np.float64)
        lim = self.limits(v)
        frac = np.clip(1.0 - (np.abs(ay) / lim.a_y) ** lim.c, 0.0, 1.0)
        return (lim.a_x_dec if braking else lim.a_x_acc) * frac ** (1.0 / lim.c)

    # ---- variants ---------------------------------------------------------------------------
    def scaled(self, **changes: float | tuple[float, float, float]) -> Envelope:
        """A copy with other factors (rho_a, rho_e, mode_scale, mu, ...)."""
        return replace(self, **changes)  # type: ignore[arg-type]

    @property
    def nominal(self) -> Envelope:
        """E0 itself (all factors 1)."""
        return Envelope(self.E0)

    # ---- wire ---------------------------------------------------------------------------------
    def to_message(self) -> EnvelopeMsg:
        g = self.E0
        return EnvelopeMsg(
            speeds=np.asarray(g.speeds),
            a_x_max_acc=np.asarray(g.a_x_max_acc),
            a_x_max_dec=np.asarray(g.a_x_max_dec),
            a_y_max=np.asarray(g.a_y_max),
            c=np.asarray(g.c),
            mu_ref=g.mu_ref,
            mu=self.mu,
            rho_a=self.rho_a,
            rho_e=np.asarray(self.rho_e, dtype=np.float64),
            psi_temp=self.psi_temp,
            tire_temp_c=self.tire_temp_c,
            eps_wm=self.eps_wm,
            mode_scale=self.mode_scale,
        )

    @classmethod
    def from_message(cls, msg: EnvelopeMsg) -> Envelope:
        """Raises ``ValueError`` for a message whose grids are not a valid envelope."""
        grid = EnvelopeGrid(
            speeds=np.asarray(msg.speeds, dtype=np.float64),
            a_x_max_acc=np.asarray(msg.a_x_max_acc, dtype=np.float64),
            a_x_max_dec=np.asarray(msg.a_x_max_dec, dtype=np.float64),
            a_y_max=np.asarray(msg.a_y_max, dtype=np.float64),
            c=np.asarray(msg.c, dtype=np.float64),
            mu_ref=msg.mu_ref,
        )
        rho_e = np.asarray(msg.rho_e, dtype=np.float64).ravel()
        if rho_e.shape != (3,):
            raise ValueError(f"rho_e must have 3 entries, got {rho_e.shape}")
        return cls(
            grid,
            rho_a=msg.rho_a,
            rho_e=(float(rho_e[0]), float(rho_e[1]), float(rho_e[2])),
            mode_scale=msg.mode_scale,
            mu=msg.mu,
            psi_temp=msg.psi_temp,
            tire_temp_c=msg.tire_temp_c,
            eps_wm=msg.eps_wm,
        )


class EnvelopeTable:
    """E_t's limits tabulated on a uniform speed grid, for the speed planners' inner loops.

    The grid is E0's own when it is uniform (then the table is exactly what
    :meth:`Envelope.limits` gives: E0 interpolated linearly and scaled, so the scaled values
    at the grid speeds, interpolated linearly and clamped at the ends, are the same
    function), else a 0.25 m/s resampling of it. Three ways to read it: vectorised by index
    arithmetic (:meth:`__call__`, :meth:`a_x`, :meth:`a_y`), one point as plain floats
    (:meth:`a_x_at`), and as arrays for compiled code (``T`` (4, V), ``dT`` (4, V), ``grid``
    (3,) = v0, dv, v_hi [m/s]).
    """

    def __init__(self, envelope: Envelope) -> None:
        g = np.asarray(envelope.E0.speeds, dtype=np.float64)
        steps = np.diff(g)
        if np.allclose(steps, steps[0], rtol=1e-9, atol=1e-12):
            v = g
        else:
            v = np.arange(g[0], g[-1] + 0.125, 0.25)
        lim = envelope.limits(v)
        self.v: FloatArray = v  # (V,) [m/s] grid speeds
        self.v0, self.dv, self.n = float(v[0]), float(v[1] - v[0]), v.size
        self.v_hi = float(v[-1])
        T = np.stack((lim.a_x_acc, lim.a_x_dec, lim.a_y, lim.c), axis=-1)  # (V, 4)
        T = np.concatenate((T, T[-1:]), axis=0)  # one more row: index n-1 is valid
        dT = np.diff(T, axis=0)  # (V, 4)
        self._T = [np.ascontiguousarray(T[:-1, j]) for j in range(4)]
        self._dT = [np.ascontiguousarray(dT[:, j]) for j in range(4)]
        self.T = np.ascontiguousarray(T[:-1].T)  # (4, V) for the compiled passes
        self.dT = np.ascontiguousarray(dT.T)  # (4, V)
        self.grid = np.array([self.v0, self.dv, self.v_hi])  # (3,)
        # the same columns as lists, for the one-point reads
        self._v_list: list[float] = v.tolist()
        self._acc, self._dec, self._lat, self._c = (self._T[j].tolist() for j in range(4))

    # ---- vectorised ---------------------------------------------------------------------------
    def _index(self, v: FloatArray) -> tuple[npt.NDArray[np.intp], FloatArray]:
        x = (np.minimum(np.maximum(v, self.v0), self.v_hi) - self.v0) / self.dv
        i = x.astype(np.intp)
        return i, x - i

    def _get(self, j: int, i: npt.NDArray[np.intp], f: FloatArray) -> FloatArray:
        return np.asarray(self._T[j][i] + f * self._dT[j][i], dtype=np.float64)

    def __call__(self, v: FloatArray) -> FloatArray:
        """(…, 4) a_x_acc, a_x_dec, a_y, c at speeds v (clamped to the grid's ends)."""
        i, f = self._index(v)
        return np.stack([self._get(j, i, f) for j in range(4)], axis=-1)

    def a_x(self, a_y: FloatArray, v: FloatArray, braking: bool) -> FloatArray:
        """|a_x| available [m/s²] at lateral a_y and speed v (Envelope.a_x_available)."""
        i, f = self._index(v)
        c = self._get(3, i, f)
        frac = np.maximum(1.0 - (np.abs(a_y) / self._get(2, i, f)) ** c, 0.0)
        return np.asarray(
            self._get(1 if braking else 0, i, f) * frac ** (1.0 / c), dtype=np.float64
        )

    def a_y(self, v: FloatArray) -> FloatArray:
        """a_y,max [m/s²] of E_t at speeds v."""
        i, f = self._index(v)
        return self._get(2, i, f)

    # ---- one point, plain floats --------------------------------------------------------------
    def _at(self, v: float) -> tuple[int, float]:
        sv = self._v_list
        if v <= sv[0]:
            return 0, 0.0
        if v >= sv[-1]:
            return len(sv) - 2, 1.0
        j = bisect.bisect_right(sv, v) - 1
        return j, (v - sv[j]) / (sv[j + 1] - sv[j])

    def a_x_at(self, v: float, a_y: float, braking: bool) -> float:
        """``Envelope.a_x_available(a_y, v, braking=...)`` [m/s²] for one point."""
        j, t = self._at(v)
        lat = self._lat[j] + t * (self._lat[j + 1] - self._lat[j])
        c = self._c[j] + t * (self._c[j + 1] - self._c[j])
        tab = self._dec if braking else self._acc
        a = tab[j] + t * (tab[j + 1] - tab[j])
        frac = 1.0 - (abs(a_y) / lat) ** c
        return a * frac ** (1.0 / c) if frac > 0.0 else 0.0
