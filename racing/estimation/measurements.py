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

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from racing.estimation import kernels

__all__ = [
    "ERR",
    "N_ERR",
    "Ensemble",
    "Kind",
    "Measurement",
    "NavState",
    "predict",
    "residual",
]

FloatArray = NDArray[np.float64]

N_ERR = 18  # [-] error-state dimension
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
        """``x ← x ⊞ δx``: right-multiply the rotation, add the rest (error reset). New
        arrays: nodes of the history share the constant ones."""
        self.R, self.p, self.v, self.b_g, self.b_a, self.g = kernels.inject(
            self.R, self.p, self.v, self.b_g, self.b_a, self.g, np.asarray(dx, np.float64)
        )

    @property
    def v_body(self) -> FloatArray:
        """(3,) ``Rᵀ v`` [m/s]."""
        return self.R.T @ self.v


class Kind(StrEnum):
    position = "position"
    yaw = "yaw"
    body_velocity = "body_velocity"


_KIND_CODE = {
    Kind.position: kernels.KIND_POSITION,
    Kind.yaw: kernels.KIND_YAW,
    Kind.body_velocity: kernels.KIND_BODY_VELOCITY,
}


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
        # what the compiled model (kernels.predict_into) takes
        object.__setattr__(self, "_code", _KIND_CODE[self.kind])
        object.__setattr__(self, "_lever", np.ascontiguousarray(self.lever, dtype=np.float64))
        rows = (0,) if self.kind is Kind.yaw else self.axes
        object.__setattr__(self, "_rows", np.asarray(rows, dtype=np.int64))


def predict(meas: Measurement, x: NavState) -> tuple[FloatArray, FloatArray]:
    """``h_j(x̂)`` (m,) and its Jacobian ``H_j = ∂h/∂δx`` (m, 18) at the nominal state:

    * position ``h = p + R ℓ``;  ``∂/∂δθ (R Exp(δθ) ℓ) = −R ℓ^``, ``∂/∂δp = I``;
    * heading ``h = ψ(R) + ψ_0``;  ``∂/∂δθ`` of :func:`so3.yaw_jacobian`;
    * body velocity ``v_b = Rᵀ v``;  ``δv_b = R̂ᵀ δv + v̂_b^ δθ``.
    """
    m = meas.z.shape[0]
    h, H = np.empty(m), np.zeros((m, N_ERR))
    kernels.predict_into(
        meas._code,  # type: ignore[attr-defined]
        x.R,
        x.p,
        x.v,
        meas._lever,  # type: ignore[attr-defined]
        meas.offset,
        meas._rows,  # type: ignore[attr-defined]
        h,
        H,
    )
    return h, H


def residual(meas: Measurement, h: FloatArray) -> FloatArray:
    """``r_j = z_j − h_j`` (m,); headings wrapped to (−π, π]."""
    r = np.empty(meas.z.shape[0])
    kernels.residual_into(meas._code, np.asarray(meas.z, np.float64), h, r)  # type: ignore[attr-defined]
    return r


class Ensemble:
    """Measurements fused jointly at one node (S2.3), with their stacked arrays.

    Rows ``start[b]:start[b+1]`` of the stacked residual belong to ``measurements[b]``.
    """

    def __init__(self, measurements: list[Measurement]) -> None:
        self.measurements = tuple(measurements)
        ms = self.measurements
        self.kind = np.array([m._code for m in ms], dtype=np.int64)  # type: ignore[attr-defined]
        self.start = np.cumsum([0] + [m.z.shape[0] for m in ms], dtype=np.int64)  # (k+1,)
        self.z = np.concatenate([m.z for m in ms]).astype(np.float64)  # (M,)
        self.sigma = np.concatenate([m.sigma for m in ms]).astype(np.float64)  # (M,)
        self.lever = np.array([m._lever for m in ms], dtype=np.float64).reshape(-1, 3)  # type: ignore[attr-defined]
        self.offset = np.array([m.offset for m in ms], dtype=np.float64)  # (k,) [rad]
        self.rows = np.concatenate([m._rows for m in ms])  # type: ignore[attr-defined]

    def __len__(self) -> int:
        return len(self.measurements)

    def residuals(self, x: NavState) -> tuple[FloatArray, FloatArray, FloatArray]:
        """At the nominal state x: the stacked residual ``r = z − h(x)`` (M,), the
        Jacobian pre-whitened by the (diagonal) noise, ``Hw = R^-½ H`` (M, 18), and
        ``rw = R^-½ r`` (M,) (:func:`predict`, :func:`residual` of every measurement)."""
        return kernels.ensemble_residuals(
            self.kind,
            self.start,
            self.z,
            self.sigma,
            self.lever,
            self.offset,
            self.rows,
            x.R,
            x.p,
            x.v,
        )
