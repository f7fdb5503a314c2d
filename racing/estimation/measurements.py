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
N_BUF = kernels.N_BUF  # [-] packed nominal state: R (9), p, v, b_g, b_a, g
ERR = {  # slices of the error state
    "theta": slice(0, 3),
    "p": slice(3, 6),
    "v": slice(6, 9),
    "b_g": slice(9, 12),
    "b_a": slice(12, 15),
    "g": slice(15, 18),
}


class _Part:
    """One field of :class:`NavState`: reads a view of ``buf[i : j]`` in its shape;
    assigning it replaces the buffer (:meth:`NavState._set`)."""

    __slots__ = ("i", "j", "shape")

    def __init__(self, i: int, shape: tuple[int, ...]) -> None:
        self.i, self.j = i, i + int(np.prod(shape))
        self.shape = shape if len(shape) > 1 else None  # a vector is the slice itself

    def __get__(self, x: NavState, owner: type | None = None) -> FloatArray:
        part = x.buf[self.i : self.j]
        return part if self.shape is None else part.reshape(self.shape)

    def __set__(self, x: NavState, value: FloatArray) -> None:
        x._set(self.i, self.j - self.i, value)


class NavState:
    """The nominal state of eq. supp_state_def; world frame, SI units.

    Kept packed in ``buf`` (24,) ``= [R (row-major, 9), p, v, b_g, b_a, g]``, the layout the
    kernels take; the fields read views of it and assigning one replaces the buffer (a
    view taken before keeps the old value, as with separate arrays).
    """

    __slots__ = ("buf",)

    def __init__(
        self,
        R: FloatArray,  # (3, 3) body → world
        p: FloatArray,  # (3,) [m]
        v: FloatArray,  # (3,) [m/s] world frame
        b_g: FloatArray,  # (3,) [rad/s]
        b_a: FloatArray,  # (3,) [m/s²]
        g: FloatArray,  # (3,) [m/s²]
    ) -> None:
        parts = (np.ravel(R), p, v, b_g, b_a, g)
        self.buf: FloatArray = np.concatenate(parts, dtype=np.float64)
        if self.buf.shape != (N_BUF,):
            raise ValueError(f"NavState: R (3, 3) and five (3,) vectors, got {self.buf.shape}")

    @classmethod
    def from_buf(cls, buf: FloatArray) -> NavState:
        """The state packed in ``buf`` (24,) float64 (taken, not copied)."""
        x = cls.__new__(cls)
        x.buf = buf
        return x

    def _set(self, i: int, n: int, value: FloatArray) -> None:
        buf = self.buf.copy()
        buf[i : i + n] = np.ravel(value)
        self.buf = buf

    R = _Part(0, (3, 3))  # (3, 3) body → world
    p = _Part(9, (3,))  # [m]
    v = _Part(12, (3,))  # [m/s] world frame
    b_g = _Part(15, (3,))  # [rad/s]
    b_a = _Part(18, (3,))  # [m/s²]
    g = _Part(21, (3,))  # [m/s²]

    def copy(self) -> NavState:
        return NavState.from_buf(self.buf.copy())

    def inject(self, dx: FloatArray) -> None:
        """``x ← x ⊞ δx``: right-multiply the rotation, add the rest (error reset)."""
        self.buf = kernels.inject(self.buf, np.asarray(dx, np.float64))

    @property
    def v_body(self) -> FloatArray:
        """(3,) ``Rᵀ v`` [m/s]."""
        return self.R.T @ self.v

    def __repr__(self) -> str:
        return f"NavState(R={self.R.tolist()}, p={self.p}, v={self.v}, b_g={self.b_g}, " + (
            f"b_a={self.b_a}, g={self.g})"
        )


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
        # what the compiled model takes (kernels.predict_into): one row per component
        table = np.empty((m, kernels.N_TABLE))
        table[:, 0] = _KIND_CODE[self.kind]
        table[:, 1] = (0,) if self.kind is Kind.yaw else self.axes
        table[:, 2] = self.z
        table[:, 3] = self.sigma
        table[:, 4] = self.offset
        table[:, 5:8] = self.lever
        object.__setattr__(self, "_table", table)


def predict(meas: Measurement, x: NavState) -> tuple[FloatArray, FloatArray]:
    """``h_j(x̂)`` (m,) and its Jacobian ``H_j = ∂h/∂δx`` (m, 18) at the nominal state:

    * position ``h = p + R ℓ``;  ``∂/∂δθ (R Exp(δθ) ℓ) = −R ℓ^``, ``∂/∂δp = I``;
    * heading ``h = ψ(R) + ψ_0``;  ``∂/∂δθ`` of :func:`so3.yaw_jacobian`;
    * body velocity ``v_b = Rᵀ v``;  ``δv_b = R̂ᵀ δv + v̂_b^ δθ``.
    """
    table = meas._table  # type: ignore[attr-defined]
    h, H = np.empty(table.shape[0]), np.zeros((table.shape[0], N_ERR))
    kernels.predict_into(table, x.buf, h, H)
    return h, H


def residual(meas: Measurement, h: FloatArray) -> FloatArray:
    """``r_j = z_j − h_j`` (m,); headings wrapped to (−π, π]."""
    r = np.empty(meas.z.shape[0])
    kernels.residual_into(meas._table, np.asarray(h, np.float64), r)  # type: ignore[attr-defined]
    return r


class Ensemble:
    """Measurements fused jointly at one node (S2.3), with their stacked arrays.

    Rows ``start[b]:start[b+1]`` of the stacked residual belong to ``measurements[b]``.
    """

    def __init__(self, measurements: list[Measurement]) -> None:
        self.measurements = tuple(measurements)
        tables = [m._table for m in self.measurements]  # type: ignore[attr-defined]
        self.table = tables[0] if len(tables) == 1 else np.concatenate(tables)  # (M, 8)
        start = [0]
        for t in tables:
            start.append(start[-1] + t.shape[0])
        self.start = np.array(start, dtype=np.int64)  # (k+1,)

    def __len__(self) -> int:
        return len(self.measurements)

    def residuals(self, x: NavState) -> tuple[FloatArray, FloatArray, FloatArray]:
        """At the nominal state x: the stacked residual ``r = z − h(x)`` (M,), the
        Jacobian pre-whitened by the (diagonal) noise, ``Hw = R^-½ H`` (M, 18), and
        ``rw = R^-½ r`` (M,) (:func:`predict`, :func:`residual` of every measurement)."""
        return kernels.ensemble_residuals(self.table, self.start, x.buf)
