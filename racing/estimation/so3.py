"""SO(3) helpers for the error-state filter (S2.1, eq. supp_disc_model).

Rotations map body to world (docs/conventions.md). Orientation errors are right
perturbations: ``R = R̂ Exp(δθ)`` with ``δθ`` (3,) in the body frame [rad].
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["exp", "hat", "right_jacobian", "rot_z", "yaw", "yaw_jacobian"]

FloatArray = NDArray[np.float64]


def hat(w: FloatArray) -> FloatArray:
    """(·)^ of S2.1: the skew-symmetric matrix (3, 3) of a vector (3,), ``hat(a) @ b = a × b``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]], dtype=np.float64)


def exp(phi: FloatArray) -> FloatArray:
    """Exp: rotation vector (3,) [rad] → rotation matrix (3, 3) (Rodrigues)."""
    theta = math.sqrt(float(phi @ phi))
    K = hat(phi)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * (K @ K)
    a = math.sin(theta) / theta
    b = (1.0 - math.cos(theta)) / (theta * theta)
    return np.eye(3) + a * K + b * (K @ K)


def right_jacobian(phi: FloatArray) -> FloatArray:
    """J_r(φ) (3, 3): ``Exp(φ + δ) ≈ Exp(φ) Exp(J_r(φ) δ)``."""
    theta = math.sqrt(float(phi @ phi))
    K = hat(phi)
    if theta < 1e-6:
        return np.eye(3) - 0.5 * K + (K @ K) / 6.0
    t2 = theta * theta
    return (
        np.eye(3)
        - (1.0 - math.cos(theta)) / t2 * K
        + (theta - math.sin(theta)) / (t2 * theta) * (K @ K)
    )


def rot_z(psi: float) -> FloatArray:
    """Rotation (3, 3) by ``psi`` [rad] about +z."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw(R: FloatArray) -> float:
    """Heading ψ [rad] of the body x axis in the world frame, wrapped to (−π, π]."""
    return math.atan2(R[1, 0], R[0, 0])


def yaw_jacobian(R: FloatArray) -> FloatArray:
    """∂ψ/∂δθ (3,) of ``yaw(R̂ Exp(δθ))`` at δθ = 0.

    Column 0 of ``R̂ δθ^`` is ``R̂[:, 1] δθ_z − R̂[:, 2] δθ_y``; ψ = atan2(R10, R00).
    """
    n = R[0, 0] ** 2 + R[1, 0] ** 2
    return np.array(
        [
            0.0,
            (R[1, 0] * R[0, 2] - R[0, 0] * R[1, 2]) / n,
            (R[0, 0] * R[1, 1] - R[1, 0] * R[0, 1]) / n,
        ]
    )
