"""Plane geometry every layer shares: the angle and progress wraps and a spline's
arc-length table.

Conventions (``docs/conventions.md``): angles in radians, wrapped to (−π, π].
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np
import numpy.typing as npt
from scipy.interpolate import CubicSpline

__all__ = ["arc_length_table", "spline_arc_lengths", "wrap_angle", "wrap_progress"]

FloatArray = npt.NDArray[np.float64]

_TWO_PI = 2.0 * math.pi

# 5-point Gauss-Legendre rule on [0, 1] for the arc length of spline pieces
_GL_X, _GL_W = np.polynomial.legendre.leggauss(5)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W


@overload
def wrap_angle(a: float) -> float: ...
@overload
def wrap_angle(a: npt.ArrayLike) -> FloatArray: ...
def wrap_angle(a: float | npt.ArrayLike) -> float | FloatArray:
    """The angle ``a`` [rad] wrapped to (−π, π]: a float for a number, else an array.

    ``(a + π) mod 2π − π``, with −π sent to π; the result equals ``a`` modulo 2π.
    """
    if isinstance(a, float | int):
        w = (a + math.pi) % _TWO_PI - math.pi
        return math.pi if w == -math.pi else w
    x = np.asarray(a, dtype=np.float64)
    w_arr = np.mod(x + np.pi, _TWO_PI) - np.pi
    return np.asarray(np.where(w_arr == -np.pi, np.pi, w_arr), dtype=np.float64)


def wrap_progress(d: npt.ArrayLike, length: float) -> FloatArray:
    """A signed arc-length difference ``d`` [m] on a closed track of length ``length`` [m],
    wrapped to (−L/2, L/2] (any shape): the gap to a car across the start line."""
    m = np.mod(np.asarray(d, dtype=np.float64), length)
    return np.where(m > 0.5 * length, m - length, m)


def spline_arc_lengths(spline: CubicSpline, u: FloatArray) -> FloatArray:
    """Arc length [m] of each piece [u_i, u_i+1] of a planar spline, (n,), for knots u (n+1,).

    5-point Gauss-Legendre quadrature of |dp/du| on each piece.
    """
    du = np.diff(u)
    uq = u[:-1, None] + du[:, None] * _GL_X[None, :]
    d = spline(uq, 1)  # (n, 5, 2)
    speed = np.hypot(d[..., 0], d[..., 1])
    return np.asarray(du * (speed @ _GL_W), dtype=np.float64)


def arc_length_table(spline: CubicSpline, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Arc length at 8 sub-points per spline piece: ``(s_fine, u_fine)``, both (8n+1,).

    ``s_fine`` [m] starts at 0 at ``u[0]``; ``u_fine`` are the parameters it is taken at.
    Interpolating ``u_fine`` over ``s_fine`` re-parameterises the spline by arc length.
    """
    sub = 8
    du = np.diff(u)
    uf = (u[:-1, None] + du[:, None] * (np.arange(sub) / sub)[None, :]).ravel()
    uf = np.append(uf, u[-1])
    return np.concatenate([[0.0], np.cumsum(spline_arc_lengths(spline, uf))]), uf
