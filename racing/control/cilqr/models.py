"""Discrete models x_{k+1} = F(x_k, u_k; Δt) the constrained iLQR rolls out and linearises:
the S6.1 single-track model (default) and a linear one (for the LQR tests).

State x = [X, Y, ψ, v_x, v_y, r] (6,), input u = [a_x, δ] (2,), per
:mod:`racing.vehicle.single_track`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from racing.control import kernels
from racing.vehicle.single_track import SingleTrackParams, step, theta

__all__ = ["DynamicsModel", "LinearModel", "SingleTrackModel"]

FloatArray = npt.NDArray[np.float64]


class DynamicsModel(Protocol):
    """A discrete model x_{k+1} = F(x_k, u_k; Δt) on the 6-state / 2-input layout.

    A model may also offer ``rollout(x0 (6,), U (H, 2), dt) -> X (H+1, 6)``; it is used for the
    initial and final rollouts when present.
    """

    def step(self, x: FloatArray, u: FloatArray, dt: float) -> FloatArray:
        """x_{k+1} (6,) from x_k (6,), u_k (2,)."""
        ...

    def jacobians(self, X: FloatArray, U: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
        """A (H, 6, 6) = ∂F/∂x, B (H, 6, 2) = ∂F/∂u at X (H, 6), U (H, 2)."""
        ...


@dataclass(frozen=True)
class SingleTrackModel:
    """The S6.1 single-track model (:mod:`racing.vehicle.single_track`), Euler with
    ``substeps`` per Δt."""

    p: SingleTrackParams
    substeps: int = 1  # [-] Euler substeps per Δt
    theta: FloatArray = field(init=False, repr=False, compare=False)  # (6,) kernels' θ of p

    def __post_init__(self) -> None:
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"substeps must be an int >= 1, got {self.substeps!r}")
        object.__setattr__(self, "theta", theta(self.p))

    def step(self, x: FloatArray, u: FloatArray, dt: float) -> FloatArray:
        return step(x, u, self.p, dt, substeps=self.substeps)

    def rollout(self, x0: FloatArray, U: FloatArray, dt: float) -> FloatArray:
        """X (H+1, 6) from x0 (6,) under U (H, 2) (compiled ``single_track.rollout``)."""
        n = self.substeps
        return kernels.st_rollout(x0, U, self.theta, dt / n, n)

    def jacobians(self, X: FloatArray, U: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
        """A (H, 6, 6), B (H, 6, 2) at X (H, 6), U (H, 2) (compiled ``jacobians_batch``)."""
        n = self.substeps
        return kernels.st_jacobians(X, U, self.theta, dt / n, n)


@dataclass(frozen=True)
class LinearModel:
    """x_{k+1} = A x_k + B u_k + c with constant A (6, 6), B (6, 2), c (6,); Δt is ignored."""

    A: FloatArray
    B: FloatArray
    c: FloatArray = field(default_factory=lambda: np.zeros(6))

    def step(self, x: FloatArray, u: FloatArray, dt: float) -> FloatArray:
        return np.asarray(self.A @ x + self.B @ u + self.c, dtype=np.float64)

    def jacobians(self, X: FloatArray, U: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
        H = X.shape[0]
        return np.broadcast_to(self.A, (H, 6, 6)), np.broadcast_to(self.B, (H, 6, 2))
