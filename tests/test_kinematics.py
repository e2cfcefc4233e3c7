"""Kinematics identities (Fossen 2021, ch. 2) against finite differences and algebra."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from auh_formation.kinematics import (
    J,
    J_dot,
    J_inv,
    PitchSingularityError,
    Rzyx,
    Smtrx,
    Tzyx,
    body_rate,
    check_pitch,
)
from auh_formation.plant import PlantModel
from auh_formation.vehicles import vehicle

ANGLES = [
    (0.0, 0.0, 0.0),
    (0.3, -0.2, 1.1),
    (-1.2, 0.9, -2.5),
    (2.9, -1.4, 0.4),
    (0.1, 1.5, 3.1),  # 86 deg pitch: still regular
]


@pytest.mark.parametrize("phi, theta, psi", ANGLES)
def test_rotation_is_orthonormal(phi, theta, psi):
    R = Rzyx(phi, theta, psi)
    assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert math.isclose(np.linalg.det(R), 1.0, rel_tol=1e-13)


@pytest.mark.parametrize("phi, theta, psi", ANGLES)
def test_J_times_inverse_is_identity(phi, theta, psi):
    eta = np.array([1.0, -2.0, 3.0, phi, theta, psi])
    assert_allclose(J(eta) @ J_inv(eta), np.eye(6), atol=1e-12)
    assert_allclose(J_inv(eta), np.linalg.inv(J(eta)), atol=1e-10)


@pytest.mark.parametrize("phi, theta, psi", ANGLES)
def test_scalar_forms_match_matrices(phi, theta, psi):
    eta = np.array([1.0, -2.0, 3.0, phi, theta, psi])
    nu = np.array([0.5, -0.3, 0.2, 0.1, -0.05, 0.2])
    # the plant's right-hand side writes eta_dot = J(eta) nu out on floats
    assert_allclose(PlantModel(vehicle()).rhs(0.0, np.r_[eta, nu], np.zeros(6))[:6], J(eta) @ nu, atol=1e-14)
    assert_allclose(body_rate(eta, nu), J_inv(eta) @ nu, atol=1e-12)


def test_skew_matrix_is_the_cross_product():
    a, b = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.7, -1.1])
    assert_allclose(Smtrx(a) @ b, np.cross(a, b))
    assert_allclose(Smtrx(a), -Smtrx(a).T)


@pytest.mark.parametrize("phi, theta, psi", ANGLES[:4])
def test_J_dot_matches_finite_difference(phi, theta, psi):
    eta = np.array([1.0, -2.0, 3.0, phi, theta, psi])
    nu = np.array([0.5, -0.3, 0.2, 0.3, -0.25, 0.4])
    eps = 1e-6
    eta_dot = J(eta) @ nu
    fd = (J(eta + eps * eta_dot) - J(eta - eps * eta_dot)) / (2 * eps)
    assert_allclose(J_dot(eta, nu), fd, atol=1e-7)


def test_euler_rates_integrate_the_rotation():
    """Integrating Theta_dot = T omega reproduces R_dot = R S(omega)."""
    eta = np.array([0.0, 0.0, 0.0, 0.4, -0.3, 0.8])
    omega = np.array([0.2, -0.1, 0.3])
    h = 1e-6
    R0 = Rzyx(*eta[3:])
    angles = eta[3:] + h * Tzyx(eta[3], eta[4]) @ omega
    assert_allclose((Rzyx(*angles) - R0) / h, R0 @ Smtrx(omega), atol=1e-5)


@pytest.mark.parametrize("theta", [math.pi / 2, -math.pi / 2, math.radians(88.0), math.nan])
def test_singularity_is_reported(theta):
    with pytest.raises(PitchSingularityError, match="singular"):
        check_pitch(theta)
    with pytest.raises(PitchSingularityError):
        Tzyx(0.1, theta)
    with pytest.raises(PitchSingularityError):
        J(np.array([0, 0, 0, 0.1, theta, 0.0]))
