"""Measurement models of S2.2 (eq. supp_meas_general) for the error-state filter.

Every exteroceptive measurement is an observation of position, heading or body-frame
velocity of the state ``x = (R, p, v, b_g, b_a, g)`` (eq. supp_state_def):

* position ``z_p = p + R ℓ + n_p`` — RTK GNSS antenna and LiDAR map matching, with the
  sensor's lever arm ``ℓ`` (3,) in the body frame [m];
* heading ``z_ψ = ψ(R) + ψ_0 + n_ψ`` — dual-antenna GNSS and LiDAR, the planar form of
  ``z_R ≈ R Exp(n_R^)`` (the sensors give yaw only);
* body velocity ``z_v = (Rᵀ v)[axes] + n_v`` — optical ground speed (vx, vy) and
  wheel speed (vx).

The error state is ``δx = [δθ, δp, δv, δb_g, δb_a, δg]`` (18,), with ``R = R̂ Exp(δθ)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from racing.estimation import so3

__all__ = ["ERR", "N_ERR", "Kind", "Measurement", "NavState", "predict", "residual"]

FloatArray = NDArray[np.float64]

N_ERR = 18  # [-] error-state dimension
_I3 = np.eye(3)
ERR = {  # slices of the error state
    "theta": slice(0, 3),
    "p": slice(3, 6),
    "v": slice(6, 9),
    "b_g": slice(9, 12),
    "b_a": slice(12, 15),
    "g": slice(15, 18),
}


@dataclass
class NavState:
    """The nominal state of eq. supp_state_def; world frame, SI units."""

    R: FloatArray  # (3, 3) body → world
    p: FloatArray  # (3,) [m]
    v: FloatArray  # (3,) [m/s] world frame
    b_g: FloatArray  # (3,) [rad/s]
    b_a: FloatArray  # (3,) [m/s²]
    g: FloatArray  # (3,) [m/s²]

    def copy(self) -> NavState:
        return NavState(
            self.R.copy(),
            self.p.copy(),
            self.v.copy(),
            self.b_g.copy(),
            self.b_a.copy(),
            self.g.copy(),
        )

    def inject(self, dx: FloatArray) -> None:
        """``x ← x ⊞ δx``: right-multiply the rotation, add the rest (error reset)."""
        self.R = self.R @ so3.exp(dx[0:3])
        self.p = self.p + dx[3:6]
        self.v = self.v + dx[6:9]
        self.b_g = self.b_g + dx[9:12]
        self.b_a = self.b_a + dx[12:15]
        self.g = self.g + dx[15:18]

    @property
    def v_body(self) -> FloatArray:
        """(3,) ``Rᵀ v`` [m/s]."""
        return self.R.T @ self.v


class Kind(StrEnum):
    position = "position"
    yaw = "yaw"
    body_velocity = "body_velocity"


@dataclass(frozen=True)
class Measurement:
    """One measurement ``z_j`` with its model and nominal noise (eq. supp_meas_general).

    ``name`` is the residual channel (``gnss_pos``, ``lidar_psi``, ``optical_v``, …) and
    ``group`` the sensor family the safety monitor groups channels by (S9.3).
    """

    name: str
    group: str
    kind: Kind
    t_meas: float  # [s] physical time of the measurement
    z: FloatArray  # (m,) value
    sigma: FloatArray  # (m,) one-sigma of n_j, channel units
    lever: FloatArray = field(default_factory=lambda: np.zeros(3))  # (3,) [m] body frame
    axes: tuple[int, ...] = (0, 1, 2)  # position / velocity components observed
    offset: float = 0.0  # [rad] heading of the sensor relative to the body x axis

    def __post_init__(self) -> None:
        m = self.z.shape[0]
        if self.sigma.shape != (m,) or not np.all(self.sigma > 0.0):
            raise ValueError(f"{self.name}: sigma must be ({m},) and positive, got {self.sigma}")
        if self.kind is not Kind.yaw and len(self.axes) != m:
            raise ValueError(f"{self.name}: {len(self.axes)} axes for a ({m},) measurement")
        if not np.all(np.isfinite(self.z)):
            raise ValueError(f"{self.name}: non-finite value {self.z}")
        object.__setattr__(self, "_lever_hat", so3.hat(self.lever))
        object.__setattr__(self, "_rows", list(self.axes))


def predict(meas: Measurement, x: NavState) -> tuple[FloatArray, FloatArray]:
    """``h_j(x̂)`` (m,) and its Jacobian ``H_j = ∂h/∂δx`` (m, 18) at the nominal state."""
    ax: list[int] = meas._rows  # type: ignore[attr-defined]
    if meas.kind is Kind.position:
        # h = p + R ℓ;  ∂/∂δθ (R Exp(δθ) ℓ) = −R ℓ^
        h = x.p + x.R @ meas.lever
        H = np.zeros((3, N_ERR))
        H[:, 0:3] = -x.R @ meas._lever_hat  # type: ignore[attr-defined]
        H[:, 3:6] = _I3
        return h[ax], H[ax]
    if meas.kind is Kind.yaw:
        H = np.zeros((1, N_ERR))
        H[0, 0:3] = so3.yaw_jacobian(x.R)
        return np.array([so3.yaw(x.R) + meas.offset]), H
    # body velocity: v_b = Rᵀ v;  δv_b = R̂ᵀ δv + v̂_b^ δθ
    v_b = x.R.T @ x.v
    H = np.zeros((3, N_ERR))
    H[:, 0:3] = so3.hat(v_b)
    H[:, 6:9] = x.R.T
    return v_b[ax], H[ax]


def residual(meas: Measurement, h: FloatArray) -> FloatArray:
    """``r_j = z_j − h_j`` (m,); headings wrapped to (−π, π]."""
    r = meas.z - h
    if meas.kind is Kind.yaw:
        r = (r + math.pi) % (2.0 * math.pi) - math.pi
    return r
