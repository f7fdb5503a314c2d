"""Covariance of the error state, as a square-root factor or in full (S2.3).

The filter keeps ``P = Sᵀ S`` with ``S`` upper triangular (eq. supp_factorized_cov).
Covariance addition stacks square-root factors and keeps the triangular part of a
QR factorisation; a measurement update QR-factorises the pre-whitened Jacobian
stacked with ``S`` (the array form of the Kalman update). No matrix is ever
inverted: gains come from triangular solves.

:class:`FullCovariance` is the textbook form (``F P Fᵀ + Q``, Joseph update) behind
the same interface; it exists to check the square-root form and to time it.

Shapes: ``n`` error-state dimension, ``m`` stacked measurement rows.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from racing.estimation import kernels

__all__ = ["Covariance", "FullCovariance", "SqrtCovariance", "qr_r"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def qr_r(A: FloatArray, *, overwrite: bool = False) -> FloatArray:
    """The upper-triangular factor ``U`` (k, k) of ``A = Q U`` for A (r, k), r ≥ k.

    ``Uᵀ U = Aᵀ A``: the square-root factor of a sum of covariances whose factors are
    stacked in the rows of ``A``. Householder reflections (:func:`kernels.qr_r_inplace`);
    ``overwrite`` lets it work in A (float64, C-contiguous) instead of a copy.
    """
    k = A.shape[1]
    if A.shape[0] < k:
        raise ValueError(f"qr_r needs at least as many rows as columns, got {A.shape}")
    if overwrite and A.dtype == np.float64 and A.flags.c_contiguous:
        work = A
    else:
        work = np.array(A, dtype=np.float64, order="C")
    kernels.qr_r_inplace(work)
    return work[:k].copy()


class Covariance(Protocol):
    """What the filter needs of its covariance representation."""

    @property
    def P(self) -> FloatArray:
        """(n, n) covariance."""
        ...

    def propagated(self, F: FloatArray, Gq: FloatArray) -> Covariance:
        """A new covariance ``F P Fᵀ + Gqᵀ Gq``; F (n, n), Gq (q, n) a factor of Q."""
        ...

    def innovation_factor(self, Hw: FloatArray) -> FloatArray:
        """``A`` (n, m) with ``Aᵀ A = Hw P Hwᵀ`` for a whitened Jacobian Hw (m, n)."""
        ...

    def block_nis(self, Hw: FloatArray, rw: FloatArray, start: IntArray) -> FloatArray:
        """Normalised innovation squared (k,) of each block ``b`` of rows
        ``start[b]:start[b+1]`` of Hw (m, n), rw (m,) on its own: ``rw_bᵀ (I + Hw_b P
        Hw_bᵀ)⁻¹ rw_b``; NaN where that covariance is not positive definite."""
        ...

    def update(self, Hw: FloatArray, rw: FloatArray) -> tuple[FloatArray, float]:
        """Kalman update with whitened Jacobian Hw (m, n) and residual rw (m,).

        Returns the correction δx (n,) and the normalised innovation squared
        ``rwᵀ (I + Hw P Hwᵀ)⁻¹ rw``.
        """
        ...

    def copy(self) -> Covariance: ...


class SqrtCovariance:
    """``P = Sᵀ S``, S (n, n) upper triangular (eq. supp_factorized_cov)."""

    def __init__(self, S: FloatArray) -> None:
        self.S = np.ascontiguousarray(S, dtype=np.float64)

    @classmethod
    def from_std(cls, std: FloatArray) -> SqrtCovariance:
        return cls(np.diag(np.asarray(std, dtype=np.float64)))

    @property
    def P(self) -> FloatArray:
        return self.S.T @ self.S

    def propagated(self, F: FloatArray, Gq: FloatArray) -> SqrtCovariance:
        # F P Fᵀ + Q = (S Fᵀ)ᵀ(S Fᵀ) + Gqᵀ Gq: the factor of the stack [S Fᵀ; Gq]
        return SqrtCovariance(kernels.sqrt_propagate(self.S, F, Gq))

    def innovation_factor(self, Hw: FloatArray) -> FloatArray:
        return self.S @ Hw.T

    def block_nis(self, Hw: FloatArray, rw: FloatArray, start: IntArray) -> FloatArray:
        return kernels.sqrt_block_nis(self.S, Hw, rw, start)

    def update(self, Hw: FloatArray, rw: FloatArray) -> tuple[FloatArray, float]:
        # pre-array [[I, 0], [S Hwᵀ, S]] → [[U11, U12], [0, U22]]:
        # U11ᵀU11 = I + Hw P Hwᵀ, U12 = U11⁻ᵀ Hw P, U22ᵀU22 = P⁺; δx = U12ᵀ U11⁻ᵀ rw
        self.S, dx, nis = kernels.sqrt_update(
            self.S, np.ascontiguousarray(Hw, np.float64), np.ascontiguousarray(rw, np.float64)
        )
        return dx, nis

    def copy(self) -> SqrtCovariance:
        return SqrtCovariance(self.S.copy())


class FullCovariance:
    """``P`` kept as a full symmetric matrix; Joseph-form update."""

    def __init__(self, P: FloatArray) -> None:
        self._P = np.array(P, dtype=np.float64)

    @classmethod
    def from_std(cls, std: FloatArray) -> FullCovariance:
        return cls(np.diag(np.asarray(std, dtype=np.float64) ** 2))

    @property
    def P(self) -> FloatArray:
        return self._P

    def propagated(self, F: FloatArray, Gq: FloatArray) -> FullCovariance:
        P = F @ self._P @ F.T + Gq.T @ Gq
        return FullCovariance(0.5 * (P + P.T))

    def innovation_factor(self, Hw: FloatArray) -> FloatArray:
        L = np.linalg.cholesky(self._P + 1e-300 * np.eye(self._P.shape[0]))
        return L.T @ Hw.T

    def block_nis(self, Hw: FloatArray, rw: FloatArray, start: IntArray) -> FloatArray:
        A = np.ascontiguousarray(self.innovation_factor(Hw))
        return kernels.block_nis(A, rw, start)

    def update(self, Hw: FloatArray, rw: FloatArray) -> tuple[FloatArray, float]:
        m, n = Hw.shape
        PHt = self._P @ Hw.T
        S_inn = Hw @ PHt + np.eye(m)
        K = np.linalg.solve(S_inn, PHt.T).T  # S_inn symmetric
        IKH = np.eye(n) - K @ Hw
        P = IKH @ self._P @ IKH.T + K @ K.T
        self._P = 0.5 * (P + P.T)
        return K @ rw, float(rw @ np.linalg.solve(S_inn, rw))

    def copy(self) -> FullCovariance:
        return FullCovariance(self._P.copy())
