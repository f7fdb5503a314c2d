import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from racing.estimation import FullCovariance, SqrtCovariance, qr_r


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return A @ A.T + 0.1 * np.eye(n)


@settings(max_examples=40)
@given(st.integers(0, 10_000), st.integers(2, 12), st.integers(1, 4))
def test_sqrt_and_full_forms_agree(seed: int, n: int, m: int) -> None:
    rng = np.random.default_rng(seed)
    P0 = _spd(rng, n)
    sq = SqrtCovariance(np.linalg.cholesky(P0).T)
    full = FullCovariance(P0)
    np.testing.assert_allclose(sq.P, full.P, rtol=1e-10, atol=1e-10)
    F = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    Gq = 0.2 * rng.normal(size=(n + 2, n))
    sq, full = sq.propagated(F, Gq), full.propagated(F, Gq)
    np.testing.assert_allclose(sq.P, F @ P0 @ F.T + Gq.T @ Gq, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(sq.P, full.P, rtol=1e-9, atol=1e-9)
    Hw, rw = rng.normal(size=(m, n)), rng.normal(size=m)
    dx_s, nis_s = sq.update(Hw, rw)
    dx_f, nis_f = full.update(Hw, rw)
    np.testing.assert_allclose(dx_s, dx_f, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(sq.P, full.P, rtol=1e-8, atol=1e-9)
    assert np.isclose(nis_s, nis_f, rtol=1e-8)
    assert np.allclose(sq.S, np.triu(sq.S))  # the factor stays upper triangular


def test_update_matches_the_kalman_equations() -> None:
    rng = np.random.default_rng(3)
    P = _spd(rng, 5)
    H = rng.normal(size=(2, 5))
    Rm = np.diag([0.3, 0.7])
    z = rng.normal(size=2)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + Rm)  # the textbook gain (test only)
    w = 1.0 / np.sqrt(np.diag(Rm))
    sq = SqrtCovariance(np.linalg.cholesky(P).T)
    dx, _ = sq.update(H * w[:, None], z * w)
    np.testing.assert_allclose(dx, K @ z, rtol=1e-10)
    np.testing.assert_allclose(sq.P, (np.eye(5) - K @ H) @ P, rtol=1e-9, atol=1e-12)


@given(st.integers(0, 1000))
def test_qr_r_is_a_square_root_of_the_stacked_sum(seed: int) -> None:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(9, 4))
    U = qr_r(A)
    np.testing.assert_allclose(U.T @ U, A.T @ A, rtol=1e-10, atol=1e-10)
    assert np.allclose(U, np.triu(U))
