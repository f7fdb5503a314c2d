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

from functools import lru_cache
from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

__all__ = ["Covariance", "FullCovariance", "SqrtCovariance", "qr_r"]

FloatArray = NDArray[np.float64]


def qr_r(A: FloatArray, *, overwrite: bool = False) -> FloatArray:
    """The upper-triangular factor ``U`` (k, k) of ``A = Q U`` for A (r, k), r ≥ k.

    ``Uᵀ U = Aᵀ A``: the square-root factor of a sum of covariances whose factors are
    stacked in the rows of ``A``.
    """
    qr, _tau, _work, info = lapack.dgeqrf(A, overwrite_a=int(overwrite))
    if info != 0:  # pragma: no cover - LAPACK argument error
        raise np.linalg.LinAlgError(f"dgeqrf failed (info={info})")
    k = A.shape[1]
    return qr[:k, :k] * _upper(k)


@lru_cache(maxsize=8)
def _upper(k: int) -> FloatArray:
    mask = np.triu(np.ones((k, k)))
    mask.setflags(write=False)
    return mask


def _solve_upper_t(U: FloatArray, b: FloatArray) -> FloatArray:
    """Solve ``Uᵀ y = b`` for upper-triangular U (a forward substitution)."""
    y, info = lapack.dtrtrs(U, b, lower=0, trans=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"singular innovation factor (dtrtrs info={info})")
    return np.asarray(y)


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
        self.S = np.asarray(S, dtype=np.float64)

    @classmethod
    def from_std(cls, std: FloatArray) -> SqrtCovariance:
        return cls(np.diag(np.asarray(std, dtype=np.float64)))

    @property
    def P(self) -> FloatArray:
        return self.S.T @ self.S

    def propagated(self, F: FloatArray, Gq: FloatArray) -> SqrtCovariance:
        # F P Fᵀ + Q = (S Fᵀ)ᵀ(S Fᵀ) + Gqᵀ Gq: the factor of the stack [S Fᵀ; Gq]
        n = self.S.shape[0]
        A = np.empty((n + Gq.shape[0], n))
        np.matmul(self.S, F.T, out=A[:n])
        A[n:] = Gq
        return SqrtCovariance(qr_r(A, overwrite=True))

    def innovation_factor(self, Hw: FloatArray) -> FloatArray:
        return self.S @ Hw.T

    def update(self, Hw: FloatArray, rw: FloatArray) -> tuple[FloatArray, float]:
        m, n = Hw.shape
        # pre-array [[I, 0], [S Hwᵀ, S]] → [[U11, U12], [0, U22]]:
        # U11ᵀU11 = I + Hw P Hwᵀ, U12 = U11⁻ᵀ Hw P, U22ᵀU22 = P⁺
        A = np.zeros((m + n, m + n))
        A.flat[: m * (m + n + 1) : m + n + 1] = 1.0  # the identity block
        np.matmul(self.S, Hw.T, out=A[m:, :m])
        A[m:, m:] = self.S
        U = qr_r(A, overwrite=True)
        U11, U12 = U[:m, :m], U[:m, m:]
        y = _solve_upper_t(U11, rw)  # U11⁻ᵀ rw
        self.S = U[m:, m:].copy()
        return U12.T @ y, float(y @ y)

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
