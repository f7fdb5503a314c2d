"""The angle wrap of :mod:`racing.geometry` for numba-compiled kernels, which cannot call a
Python function: one ``@njit`` copy that the control and estimation kernels both inline.

Conventions (``docs/conventions.md``): angles in radians, wrapped to (−π, π], exactly as
:func:`racing.geometry.wrap_angle` (tested equal). Kept out of :mod:`racing.geometry` so that
importing the plane geometry does not import numba.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["wrap_angle_jit"]


@njit(cache=True, error_model="numpy", inline="always")
def wrap_angle_jit(a: float) -> float:
    """The angle ``a`` [rad] wrapped to (−π, π]: ``(a + π) mod 2π − π``, −π sent to π."""
    w = (a + math.pi) % (2.0 * math.pi) - math.pi
    return math.pi if w == -math.pi else w
