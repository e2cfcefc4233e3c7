"""Frozen copy of the core maths as it was before the speed work (issue 12), for reference.

The fast formulations in ``auh_formation`` (fused plain-float right-hand sides, unrolled
RK4 stages, preallocated weight buffers) change the order of some floating-point
operations. This module keeps the previous formulation verbatim, so that
tests/test_core_speed.py can check the new one against it over realistic trajectories
(agreement within 1e-12 relative). Do not "improve" this file: it is the reference.
"""

from __future__ import annotations

import math

import numpy as np

from auh_formation import hydrodynamics as hd
from auh_formation.kinematics import THETA_LIMIT, _rzyx_rows, _tzyx_rows  # unchanged by issue 12


# -- auh_formation.hydrodynamics (force terms) ----------------------------------------
def coriolis_force(M_rows, nu):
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


def damping_force(D_lin, D_quad, nu):
    return tuple((dl + dq * abs(n)) * n for dl, dq, n in zip(D_lin, D_quad, nu))


def gvect(W, B, theta, phi, r_g, r_b):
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


def paper_uncertainty(nu):
    u, v, w, p, q, r = nu
    return (
        math.cos(u) ** 2 + 1.0,
        math.sin(v) ** 2 + 1.0,
        0.1 * w * w + 1.0,
        1.0 - math.cos(p) ** 2,
        1.0 - math.sin(q) ** 2,
        0.2 * r * r,
    )


# -- auh_formation.kinematics.pose_rate (now written out in PlantModel._rhs) --------------
def pose_rate(eta, nu, theta_limit=THETA_LIMIT):
    phi, theta = eta[3], eta[4]
    R = _rzyx_rows(phi, theta, eta[5])
    T = _tzyx_rows(phi, theta, theta_limit)
    u, v, w, p, q, r = nu
    return [R[0][0] * u + R[0][1] * v + R[0][2] * w, R[1][0] * u + R[1][1] * v + R[1][2] * w,
            R[2][0] * u + R[2][1] * v + R[2][2] * w, p + T[0][1] * q + T[0][2] * r,
            T[1][1] * q + T[1][2] * r, T[2][1] * q + T[2][2] * r]


# -- auh_formation.plant.PlantModel.step --------------------------------------------------
class ReferencePlantStep:
    """``PlantModel.step`` before issue 12 (RK4 over lists of floats, one rhs per stage)."""

    def __init__(self, vehicle, uncertainty_gain=1.0, disturbance_gain=1.0, theta_limit=THETA_LIMIT):
        v = vehicle
        self.uncertainty_gain, self.disturbance_gain, self.theta_limit = uncertainty_gain, disturbance_gain, theta_limit
        self.M_inv = np.linalg.inv(v.M)
        self._M_rows = [tuple(row) for row in v.M.tolist()]
        self._M_inv_rows = [tuple(row) for row in self.M_inv.tolist()]
        self._damping = (v.D_lin.tolist(), v.D_quad.tolist())
        self._restoring = (float(v.W), float(v.B), v.r_g.tolist(), v.r_b.tolist())

    def _disturbance(self, t):
        k = self.disturbance_gain
        return (0.0,) * 6 if k == 0.0 else tuple(k * d for d in hd.paper_disturbance(t))

    def _internal_forces(self, eta, nu):
        W, B, r_g, r_b = self._restoring
        c = coriolis_force(self._M_rows, nu)
        d = damping_force(*self._damping, nu)
        g = gvect(W, B, eta[4], eta[3], r_g, r_b)
        k = self.uncertainty_gain
        if k == 0.0:
            return [ci + di + gi for ci, di, gi in zip(c, d, g)]
        delta = paper_uncertainty(nu)
        return [ci + di + gi + k * ui for ci, di, gi, ui in zip(c, d, g, delta)]

    def _rhs(self, t, x, tau):
        eta, nu = x[:6], x[6:]
        f = [ti + di - fi for ti, di, fi in zip(tau, self._disturbance(t), self._internal_forces(eta, nu))]
        nu_dot = [m0 * f[0] + m1 * f[1] + m2 * f[2] + m3 * f[3] + m4 * f[4] + m5 * f[5]
                  for m0, m1, m2, m3, m4, m5 in self._M_inv_rows]
        return pose_rate(eta, nu, self.theta_limit) + nu_dot

    def step(self, t, x, tau, h, substeps=1):
        dt = h / substeps
        half = 0.5 * dt
        xs = np.asarray(x, float).tolist()
        tau = np.asarray(tau, float).tolist()
        rhs = self._rhs
        for k in range(substeps):
            tk = t + k * dt
            k1 = rhs(tk, xs, tau)
            k2 = rhs(tk + half, [a + half * b for a, b in zip(xs, k1)], tau)
            k3 = rhs(tk + half, [a + half * b for a, b in zip(xs, k2)], tau)
            k4 = rhs(tk + dt, [a + dt * b for a, b in zip(xs, k3)], tau)
            xs = [a + dt / 6.0 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(xs, k1, k2, k3, k4)]
        return np.array(xs)
