import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from racing.estimation import so3

vec = st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3).map(np.array)


@given(vec)
def test_exp_is_a_rotation(phi: np.ndarray) -> None:
    R = so3.exp(phi)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert math.isclose(np.linalg.det(R), 1.0, abs_tol=1e-12)
    np.testing.assert_allclose(R @ phi, phi, atol=1e-12)  # the axis is fixed


@given(vec, vec)
def test_hat_is_the_cross_product(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(so3.hat(a) @ b, np.cross(a, b), atol=1e-12)


@given(vec)
def test_right_jacobian_against_finite_differences(phi: np.ndarray) -> None:
    # Exp(φ + δ) ≈ Exp(φ) Exp(J_r δ)
    Jr = so3.right_jacobian(phi)
    eps = 1e-6
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        D = so3.exp(phi).T @ so3.exp(phi + d)
        w = np.array([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]]) / 2.0
        np.testing.assert_allclose(w / eps, Jr[:, i], atol=1e-5)


@given(vec, st.floats(-3.0, 3.0))
def test_yaw_jacobian_against_finite_differences(phi: np.ndarray, psi: float) -> None:
    R = so3.rot_z(psi) @ so3.exp(0.2 * phi)  # some roll and pitch too
    J = so3.yaw_jacobian(R)
    eps = 1e-7
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        dpsi = so3.yaw(R @ so3.exp(d)) - so3.yaw(R @ so3.exp(-d))
        dpsi = (dpsi + math.pi) % (2 * math.pi) - math.pi
        assert math.isclose(dpsi / (2 * eps), J[i], abs_tol=1e-6)


def test_yaw_of_rot_z() -> None:
    for psi in (-3.0, -1.0, 0.0, 0.5, 3.1):
        assert math.isclose(so3.yaw(so3.rot_z(psi)), psi, abs_tol=1e-12)
