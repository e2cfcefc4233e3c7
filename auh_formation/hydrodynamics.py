"""Rigid-body and hydrodynamic terms of the 6-DOF model (paper eq. 1; Fossen 2021, ch. 3-7).

    M nu_dot + C(nu) nu + D(nu) nu + Delta(eta, nu) + g(eta) = tau_d(t) + tau

All vectors are body-fixed, forces in N and moments in N m, about the body origin CO.

The force terms are evaluated four times per RK4 step on the plant's hot path, so
:func:`internal_forces` takes floats and returns a 6-tuple of floats, written out element
by element (issue 12): for 6-vectors that is several times faster than numpy's per-call
overhead or comprehensions. ``np.asarray`` of a result gives an array.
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


def force_constants(M: np.ndarray, D_lin, D_quad, W: float, B: float, r_g, r_b) -> tuple[float, ...]:
    """The constants of :func:`internal_forces` as one flat tuple of 52 floats.

    ``M`` (6x6, row-major), ``D_lin``, ``D_quad`` (6 each), then ``W - B`` and the moment
    arms ``r_g W - r_b B`` (3) of the restoring forces.
    """
    W, B = float(W), float(B)
    r_g, r_b = [float(v) for v in r_g], [float(v) for v in r_b]
    arms = [r_g[i] * W - r_b[i] * B for i in range(3)]
    return (*np.asarray(M, float).ravel().tolist(), *map(float, D_lin), *map(float, D_quad), W - B, *arms)


def internal_forces(c: tuple[float, ...], phi: float, theta: float, nu, k_u: float) -> tuple[float, ...]:
    """``C(nu) nu + D(nu) nu + g(eta) + k_u Delta(nu)`` (body frame, N and N m).

    Parameters
    ----------
    c : tuple
        :func:`force_constants` of the vehicle.
    phi, theta : float
        Roll and pitch (rad); ``g`` depends on no other part of ``eta``.
    nu : sequence of 6 floats
        Body velocity (m/s, rad/s).
    k_u : float
        Scale of the paper's ``Delta(nu)``; 0 leaves it out.

    The four terms, summed per component in this order:

    * Coriolis-centripetal ``C(nu) nu`` for ``C = m2c(M, nu)`` (Fossen 2021, eq. 3.46) without
      forming the matrix: with ``a = M11 nu1 + M12 nu2`` and ``b = M21 nu1 + M22 nu2`` it is
      ``[nu2 x a, nu1 x a + nu2 x b]`` (tested against :func:`m2c`);
    * diagonal linear and quadratic damping ``(D_lin + D_quad |nu|) nu`` (eq. 6.58, 6.61);
    * restoring forces ``g(eta)`` (eq. 4.6) with ``W - B`` and the arms ``r_g W - r_b B``;
    * the unmodelled dynamics of the paper's section 5 (docs/method.md section 1),
      ``Delta = [cos(u)^2 + 1, sin(v)^2 + 1, 0.1 w^2 + 1, 1 - cos(p)^2, 1 - sin(q)^2, 0.2 r^2]``.

    Written out on plain floats (one function, no temporaries): this runs four times per
    RK4 step, and unrolled arithmetic is several times faster than numpy or comprehensions
    on 6-vectors.
    """
    (m00, m01, m02, m03, m04, m05, m10, m11, m12, m13, m14, m15, m20, m21, m22, m23, m24, m25,
     m30, m31, m32, m33, m34, m35, m40, m41, m42, m43, m44, m45, m50, m51, m52, m53, m54, m55,
     l1, l2, l3, l4, l5, l6, q1, q2, q3, q4, q5, q6, wb, mx, my, mz) = c
    u, v, w, p, q, r = nu
    a1 = m00 * u + m01 * v + m02 * w + m03 * p + m04 * q + m05 * r
    a2 = m10 * u + m11 * v + m12 * w + m13 * p + m14 * q + m15 * r
    a3 = m20 * u + m21 * v + m22 * w + m23 * p + m24 * q + m25 * r
    b1 = m30 * u + m31 * v + m32 * w + m33 * p + m34 * q + m35 * r
    b2 = m40 * u + m41 * v + m42 * w + m43 * p + m44 * q + m45 * r
    b3 = m50 * u + m51 * v + m52 * w + m53 * p + m54 * q + m55 * r
    sth, cth = math.sin(theta), math.cos(theta)
    sphi, cphi = math.sin(phi), math.cos(phi)
    f1 = q * a3 - r * a2 + (l1 + q1 * abs(u)) * u + wb * sth
    f2 = r * a1 - p * a3 + (l2 + q2 * abs(v)) * v + -wb * cth * sphi
    f3 = p * a2 - q * a1 + (l3 + q3 * abs(w)) * w + -wb * cth * cphi
    f4 = v * a3 - w * a2 + q * b3 - r * b2 + (l4 + q4 * abs(p)) * p + (-my * cth * cphi + mz * cth * sphi)
    f5 = w * a1 - u * a3 + r * b1 - p * b3 + (l5 + q5 * abs(q)) * q + (mz * sth + mx * cth * cphi)
    f6 = u * a2 - v * a1 + p * b2 - q * b1 + (l6 + q6 * abs(r)) * r + (-mx * cth * sphi - my * sth)
    if k_u == 0.0:
        return f1, f2, f3, f4, f5, f6
    return (f1 + k_u * (math.cos(u) ** 2 + 1.0), f2 + k_u * (math.sin(v) ** 2 + 1.0), f3 + k_u * (0.1 * w * w + 1.0),
            f4 + k_u * (1.0 - math.cos(p) ** 2), f5 + k_u * (1.0 - math.sin(q) ** 2), f6 + k_u * (0.2 * r * r))


def paper_disturbance(t: float) -> tuple[float, ...]:
    """External disturbance ``tau_d(t)`` of the paper's Table 2 (N, N m), body frame."""
    c = math.cos(0.2 * t + math.pi / 4.0)
    return (20.0 + 5.0 * c, 15.0 + 10.0 * math.sin(0.2 * t), 0.0, 5.0 * c, 0.0, 10.0 + 5.0 * math.sin(0.5 * t))
