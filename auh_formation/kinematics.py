"""Euler-angle kinematics of a marine craft (Fossen 2021, ch. 2).

``eta = [x, y, z, phi, theta, psi]`` is the earth-fixed (NED) pose in m and rad,
``nu = [u, v, w, p, q, r]`` the body-fixed velocity in m/s and rad/s, and

    eta_dot = J(eta) nu,    J = blockdiag(R_zyx(phi, theta, psi), T_zyx(phi, theta))

(paper eq. 1-2). ``T_zyx`` is singular at ``theta = +-pi/2``; every function that
needs its inverse or its value checks the pitch angle first and raises
:class:`PitchSingularityError` instead of returning inf or NaN.
"""

from __future__ import annotations

import math

import numpy as np

#: Default pitch limit (rad): 88 deg, where 1/cos(theta) = 28.7.
THETA_LIMIT = math.radians(88.0)


class PitchSingularityError(ArithmeticError):
    """The pitch angle is too close to +-90 deg for the Euler-angle kinematics."""


def check_pitch(theta: float, theta_limit: float = THETA_LIMIT) -> None:
    """Raise :class:`PitchSingularityError` if ``|theta| >= theta_limit`` or not finite."""
    if not abs(theta) < theta_limit:  # also catches NaN
        raise PitchSingularityError(
            f"pitch angle theta = {math.degrees(theta):.3f} deg is at or beyond the "
            f"limit +-{math.degrees(theta_limit):.3f} deg: T_zyx(phi, theta) is singular "
            "at theta = +-90 deg (Fossen 2021, eq. 2.41)"
        )


def Smtrx(a: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix with ``Smtrx(a) @ b == cross(a, b)`` (Fossen 2021, eq. 2.10)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _rzyx_rows(phi: float, theta: float, psi: float) -> list[list[float]]:
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    return [
        [cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth],
        [spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi],
        [-sth, cth * sphi, cth * cphi],
    ]


def _tzyx_rows(phi: float, theta: float, theta_limit: float) -> list[list[float]]:
    check_pitch(theta, theta_limit)
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, tth = math.cos(theta), math.tan(theta)
    return [
        [1.0, sphi * tth, cphi * tth],
        [0.0, cphi, -sphi],
        [0.0, sphi / cth, cphi / cth],
    ]


def Rzyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rotation matrix body -> NED for zyx Euler angles (Fossen 2021, eq. 2.18)."""
    return np.array(_rzyx_rows(phi, theta, psi))


def Tzyx(phi: float, theta: float, theta_limit: float = THETA_LIMIT) -> np.ndarray:
    """Angular-velocity transformation ``Theta_dot = T nu_2`` (Fossen 2021, eq. 2.41)."""
    return np.array(_tzyx_rows(phi, theta, theta_limit))


def J(eta: np.ndarray, theta_limit: float = THETA_LIMIT) -> np.ndarray:
    """6-DOF kinematic transformation ``J(eta) = blockdiag(R_zyx, T_zyx)``."""
    phi, theta, psi = float(eta[3]), float(eta[4]), float(eta[5])
    R = _rzyx_rows(phi, theta, psi)
    T = _tzyx_rows(phi, theta, theta_limit)
    z = [0.0, 0.0, 0.0]
    return np.array([R[0] + z, R[1] + z, R[2] + z, z + T[0], z + T[1], z + T[2]])


def body_rate(eta, eta_dot, theta_limit: float = THETA_LIMIT) -> list[float]:
    """``nu = J(eta)^-1 eta_dot`` on plain floats (same entries as :func:`J_inv`: ``R'`` and ``T^-1``).

    Written out instead of indexing :func:`_rzyx_rows` (the same products in the same order,
    so the same floats): the controller calls it every step.
    """
    phi, theta, psi = eta[3], eta[4], eta[5]
    check_pitch(theta, theta_limit)
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    a, b, c, d, e, f = eta_dot
    return [cpsi * cth * a + spsi * cth * b + -sth * c,
            (-spsi * cphi + cpsi * sth * sphi) * a + (cpsi * cphi + sphi * sth * spsi) * b + cth * sphi * c,
            (spsi * sphi + cpsi * cphi * sth) * a + (-cpsi * sphi + sth * spsi * cphi) * b + cth * cphi * c,
            d - sth * f, cphi * e + cth * sphi * f, -sphi * e + cth * cphi * f]


def J_inv(eta: np.ndarray, theta_limit: float = THETA_LIMIT) -> np.ndarray:
    """Inverse of :func:`J`: ``blockdiag(R', T^-1)`` with T^-1 in closed form."""
    phi, theta = eta[3], eta[4]
    check_pitch(theta, theta_limit)
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    out = np.zeros((6, 6))
    out[:3, :3] = Rzyx(phi, theta, eta[5]).T
    out[3:, 3:] = [
        [1.0, 0.0, -sth],
        [0.0, cphi, cth * sphi],
        [0.0, -sphi, cth * cphi],
    ]
    return out


def J_dot(eta: np.ndarray, nu: np.ndarray, theta_limit: float = THETA_LIMIT) -> np.ndarray:
    """Time derivative of ``J(eta)`` along ``eta_dot = J(eta) nu``.

    ``R_dot = R S(nu_2)`` (Fossen 2021, eq. 2.56) and ``T_dot = dT/dphi phi_dot +
    dT/dtheta theta_dot`` with ``[phi_dot, theta_dot, psi_dot] = T nu_2``.
    """
    phi, theta = eta[3], eta[4]
    R = Rzyx(phi, theta, eta[5])
    T = Tzyx(phi, theta, theta_limit)
    omega = nu[3:]
    phi_dot, theta_dot, _ = T @ omega
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth, tth = math.cos(theta), math.sin(theta), math.tan(theta)
    sec2 = 1.0 / (cth * cth)
    dT_dphi = np.array(
        [[0.0, cphi * tth, -sphi * tth], [0.0, -sphi, -cphi], [0.0, cphi / cth, -sphi / cth]]
    )
    dT_dtheta = np.array(
        [
            [0.0, sphi * sec2, cphi * sec2],
            [0.0, 0.0, 0.0],
            [0.0, sphi * sth * sec2, cphi * sth * sec2],
        ]
    )
    out = np.zeros((6, 6))
    out[:3, :3] = R @ Smtrx(omega)
    out[3:, 3:] = dT_dphi * phi_dot + dT_dtheta * theta_dot
    return out
