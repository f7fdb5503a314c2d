"""SO(3) helpers for the error-state filter (S2.1, eq. supp_disc_model).

Rotations map body to world (docs/conventions.md). Orientation errors are right
perturbations: ``R = R̂ Exp(δθ)`` with ``δθ`` (3,) in the body frame [rad].
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from racing.estimation import kernels

__all__ = ["exp", "hat", "right_jacobian", "rot_z", "yaw", "yaw_jacobian"]

FloatArray = NDArray[np.float64]


def hat(w: FloatArray) -> FloatArray:
    """(·)^ of S2.1: the skew-symmetric matrix (3, 3) of a vector (3,), ``hat(a) @ b = a × b``."""
    return kernels.hat(np.asarray(w, dtype=np.float64))


def exp(phi: FloatArray) -> FloatArray:
    """Exp: rotation vector (3,) [rad] → rotation matrix (3, 3) (Rodrigues)."""
    return kernels.exp(np.asarray(phi, dtype=np.float64))


def right_jacobian(phi: FloatArray) -> FloatArray:
    """J_r(φ) (3, 3): ``Exp(φ + δ) ≈ Exp(φ) Exp(J_r(φ) δ)``."""
    return kernels.right_jacobian(np.asarray(phi, dtype=np.float64))


def rot_z(psi: float) -> FloatArray:
    """Rotation (3, 3) by ``psi`` [rad] about +z."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw(R: FloatArray) -> float:
    """Heading ψ [rad] of the body x axis in the world frame, wrapped to (−π, π]."""
    return float(kernels.yaw(np.asarray(R, dtype=np.float64)))


def yaw_jacobian(R: FloatArray) -> FloatArray:
    """∂ψ/∂δθ (3,) of ``yaw(R̂ Exp(δθ))`` at δθ = 0.

    Column 0 of ``R̂ δθ^`` is ``R̂[:, 1] δθ_z − R̂[:, 2] δθ_y``; ψ = atan2(R10, R00).
    """
    return kernels.yaw_jacobian(np.asarray(R, dtype=np.float64))
