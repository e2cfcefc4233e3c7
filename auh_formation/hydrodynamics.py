"""Rigid-body and hydrodynamic terms of the 6-DOF model (paper eq. 1; Fossen 2021, ch. 3-7).

    M nu_dot + C(nu) nu + D(nu) nu + Delta(eta, nu) + g(eta) = tau_d(t) + tau

All vectors are body-fixed, forces in N and moments in N m, about the body origin CO.

The force terms are evaluated four times per RK4 step on the plant's hot path, so they
take sequences of floats and return 6-tuples of floats: for 6-vectors plain Python
arithmetic is about twice as fast as numpy's per-call overhead. ``np.asarray`` of a
result gives an array.
"""

from __future__ import annotations

import math

import numpy as np

from .kinematics import Smtrx


def rigid_body_mass(m: float, r_g: np.ndarray, I_g: np.ndarray) -> np.ndarray:
    """Rigid-body inertia matrix about CO (Fossen 2021, eq. 3.44).

    Parameters
    ----------
    m : float
        Mass (kg).
    r_g : (3,) array
        Centre of gravity in the body frame, relative to CO (m).
    I_g : (3, 3) array
        Inertia tensor about the centre of gravity (kg m^2).
    """
    S = Smtrx(r_g)
    I_o = I_g - m * S @ S  # parallel-axis theorem, eq. 3.37
    M = np.zeros((6, 6))
    M[:3, :3] = m * np.eye(3)
    M[:3, 3:] = -m * S
    M[3:, :3] = m * S
    M[3:, 3:] = I_o
    return M


def m2c(M: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Coriolis-centripetal matrix of a symmetric inertia matrix (Fossen 2021, eq. 3.46).

    The parametrisation is skew-symmetric, so ``nu' C(nu) nu = 0``. It is linear in
    ``M``, hence ``m2c(M_RB + M_A, nu) = C_RB(nu) + C_A(nu)``.
    """
    a = M[:3, :3] @ nu[:3] + M[:3, 3:] @ nu[3:]
    b = M[3:, :3] @ nu[:3] + M[3:, 3:] @ nu[3:]
    C = np.zeros((6, 6))
    C[:3, 3:] = -Smtrx(a)
    C[3:, :3] = -Smtrx(a)
    C[3:, 3:] = -Smtrx(b)
    return C


def coriolis_force(M_rows, nu) -> tuple[float, ...]:
    """``C(nu) nu`` for ``C = m2c(M, nu)``, without forming the 6x6 matrix.

    ``M_rows`` are the rows of ``M``. With ``a = M11 nu1 + M12 nu2`` and
    ``b = M21 nu1 + M22 nu2``, the product of eq. 3.46 is
    ``[-S(a) nu2, -S(a) nu1 - S(b) nu2] = [nu2 x a, nu1 x a + nu2 x b]``.
    Tested against :func:`m2c`.
    """
    u, v, w, p, q, r = nu
    a1, a2, a3, b1, b2, b3 = [m0 * u + m1 * v + m2 * w + m3 * p + m4 * q + m5 * r for m0, m1, m2, m3, m4, m5 in M_rows]
    return (
        q * a3 - r * a2,
        r * a1 - p * a3,
        p * a2 - q * a1,
        v * a3 - w * a2 + q * b3 - r * b2,
        w * a1 - u * a3 + r * b1 - p * b3,
        u * a2 - v * a1 + p * b2 - q * b1,
    )


def damping_force(D_lin, D_quad, nu) -> tuple[float, ...]:
    """``D(nu) nu`` with diagonal linear and quadratic damping (Fossen 2021, eq. 6.58, 6.61)."""
    return tuple((dl + dq * abs(n)) * n for dl, dq, n in zip(D_lin, D_quad, nu))


def gvect(W: float, B: float, theta: float, phi: float, r_g, r_b) -> tuple[float, ...]:
    """Restoring forces and moments ``g(eta)`` (Fossen 2021, eq. 4.6).

    ``W`` is the weight and ``B`` the buoyancy (N); ``r_g``, ``r_b`` the centres of
    gravity and buoyancy relative to CO in the body frame (m), z pointing down.
    """
    sth, cth = math.sin(theta), math.cos(theta)
    sphi, cphi = math.sin(phi), math.cos(phi)
    wb = W - B
    mx, my, mz = r_g[0] * W - r_b[0] * B, r_g[1] * W - r_b[1] * B, r_g[2] * W - r_b[2] * B
    return (
        wb * sth,
        -wb * cth * sphi,
        -wb * cth * cphi,
        -my * cth * cphi + mz * cth * sphi,
        mz * sth + mx * cth * cphi,
        -mx * cth * sphi - my * sth,
    )


def paper_uncertainty(nu) -> tuple[float, ...]:
    """Unmodelled dynamics ``Delta(nu)`` of the paper's section 5 (N, N m).

    ``Delta = [cos(u)^2 + 1, sin(v)^2 + 1, 0.1 w^2 + 1, 1 - cos(p)^2, 1 - sin(q)^2, 0.2 r^2]``
    as read from the extracted text (docs/method.md section 1).
    """
    u, v, w, p, q, r = nu
    return (
        math.cos(u) ** 2 + 1.0,
        math.sin(v) ** 2 + 1.0,
        0.1 * w * w + 1.0,
        1.0 - math.cos(p) ** 2,
        1.0 - math.sin(q) ** 2,
        0.2 * r * r,
    )


def paper_disturbance(t: float) -> tuple[float, ...]:
    """External disturbance ``tau_d(t)`` of the paper's Table 2 (N, N m), body frame."""
    c = math.cos(0.2 * t + math.pi / 4.0)
    return (20.0 + 5.0 * c, 15.0 + 10.0 * math.sin(0.2 * t), 0.0, 5.0 * c, 0.0, 10.0 + 5.0 * math.sin(0.5 * t))
