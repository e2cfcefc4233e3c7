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


# -- auh_formation.performance, observers, learning, rbf (the parts issue 12 rewrote) ---
def ftpf(perf, t):
    """``FiniteTimePerformance.__call__`` before issue 12 (numpy per DOF)."""
    if t >= perf.t_f:
        return perf.beta_inf.copy(), np.zeros_like(perf.beta_inf)
    a = 1.0 - perf.k2
    k1 = perf._atan0 / ((1.0 - perf.k2) * perf.t_f)
    e = np.tan(perf._atan0 * (1.0 - max(t, 0.0) / perf.t_f)) ** (1.0 / a)
    beta_dot = -k1 * (e ** (2.0 - perf.k2) + e**perf.k2)
    return perf.beta_inf + e, beta_dot


def exponential(perf, t):
    decay = (perf.beta_0 - perf.beta_inf) * math.exp(-perf.rate * max(t, 0.0))
    return perf.beta_inf + decay, -perf.rate * decay


def error_transform(e1, beta, beta_dot, ratio_limit):
    ratio = e1 / beta
    violated = np.abs(ratio) >= 1.0
    r = np.clip(ratio, -ratio_limit, ratio_limit)
    one_minus = 1.0 - r * r
    chi = 1.0 / (beta * one_minus)
    return np.arctanh(r), chi, (beta_dot / beta) * chi, r * beta, violated


def alpha_observer_rhs(vt1, vt2, alpha, s1, s2, s3):
    m = vt1 - alpha
    return (vt2 - s1 * np.copysign(np.abs(m) ** (1.0 - 1.0 / s3), m),
            -s2 * np.copysign(np.abs(m) ** (1.0 - 2.0 / s3), m))


def weight_rate(W, S, z2, Gamma, leakage, gamma, neighbour_sum, degree):
    rate = np.outer(Gamma * z2, S)
    rate -= (Gamma * leakage + gamma * degree)[:, None] * W
    if degree != 0.0:
        rate += gamma[:, None] * neighbour_sum
    return rate


def basis(net, x):
    if net._c is not None:
        r2 = (float(x @ x) - 2.0 * float(x.sum()) * net._c) + net._d_c2
    else:
        diff = net.centres - x
        r2 = np.einsum("ij,ij->i", diff, diff)
    return np.exp(-net._inv_w2 * r2)


class ReferenceController:
    """``FormationController`` before issue 12: numpy 6-vectors, one call per equation.

    Built from the same :class:`ControllerParameters`; the network shape, centres and the
    learning window come from :mod:`auh_formation` (unchanged by issue 12).
    """

    def __init__(self, params, experience=None):
        from auh_formation.controller import MODE_ADAPTIVE, MODE_EXPERIENCE, MODE_OFF
        from auh_formation.learning import WindowAverage
        from auh_formation.rbf import RBFNetwork

        params.validate()
        p = self.params = params
        self.MODES = MODE_OFF, MODE_ADAPTIVE, MODE_EXPERIENCE
        self.performance = p.performance_function()
        self.network = RBFNetwork(p.network)
        q = p.network.q
        self.M = p.M
        self.W_hat = np.zeros((6, q))
        self.W_bar = np.zeros((6, q)) if experience is None else np.array(experience.W_bar, dtype=float)
        self.window = WindowAverage(p.t_a, p.t_b, (6, q))
        self.mode = {"off": MODE_OFF, "experience": MODE_EXPERIENCE}.get(p.learning, MODE_ADAPTIVE)
        self.switch_time = math.nan
        self.x1_hat, self.x2_hat, self.x3_hat = np.zeros(6), p.x2_hat0.copy(), np.zeros(6)
        self.vt1, self.vt2, self.xi = np.zeros(6), np.zeros(6), np.zeros(6)
        self.violations = 0
        self._S = np.zeros(q)

    @property
    def weights(self):
        return self.W_bar if self.mode == self.MODES[2] else self.W_hat

    def initialize(self, t0, y, eta_d, eta_d_dot):
        y = np.asarray(y, dtype=float)
        self.x1_hat = y.copy()
        self.x2_hat = self.params.x2_hat0.copy()
        self._evaluate(t0, y, eta_d, eta_d_dot)
        self.vt1 = self._alpha.copy()
        self.vt2[:] = 0.0
        self.xi = -self.params.l * self.z2
        return self._evaluate(t0, y, eta_d, eta_d_dot)

    def _evaluate(self, t, y, eta_d, eta_d_dot):
        from auh_formation.kinematics import body_rate
        from auh_formation.performance import FiniteTimePerformance

        p = self.params
        perf = self.performance
        beta, beta_dot = ftpf(perf, t) if isinstance(perf, FiniteTimePerformance) else exponential(perf, t)
        e1 = y - (eta_d + p.eta_star)
        z1, chi, theta, e1s, violated = error_transform(e1, beta, beta_dot, p.ratio_limit)
        alpha = eta_d_dot + (-p.K1 * z1 + theta * e1s) / chi
        z2 = self.x2_hat - alpha
        if self.mode == self.MODES[0]:
            F_hat = np.zeros(6)
        else:
            self._S = basis(self.network, self.network.select_input(y, self.x2_hat, eta_d_dot))
            F_hat = self.weights @ self._S
        d_hat = self.xi + p.l * z2 if p.observer == "nnso" else self.x3_hat - F_hat
        v = -p.K2 * z2 - chi * z1 + self.vt2 - F_hat - d_hat
        self.tau = self.M @ np.array(body_rate(y, v))
        self.e1, self.z1, self.z2, self.beta = e1, z1, z2, beta
        self.d_hat, self.F_hat, self.violated = d_hat, F_hat, violated
        self._v, self._alpha = v, alpha
        return self.tau

    def step(self, t, h, y, eta_d, eta_d_dot, neighbour_sum=None, degree=0.0):
        p = self.params
        tau = self._evaluate(t, y, eta_d, eta_d_dot)
        if self.violated.any():
            self.violations += 1
        v, z2, F_hat, d_hat = self._v, self.z2, self.F_hat, self.d_hat
        if p.observer == "nnso":
            innovation = y - self.x1_hat
            dx1, dx2 = self.x2_hat + p.L1 * innovation, v + d_hat + F_hat + p.L2 * innovation
            self.xi = self.xi + h * (-p.l * self.xi - p.l * (v - self.vt2 + F_hat + p.l * z2))
        else:
            w0 = p.eso_bandwidth
            innovation = y - self.x1_hat
            dx1, dx2, dx3 = (self.x2_hat + 3.0 * w0 * innovation, self.x3_hat + v + 3.0 * w0 * w0 * innovation,
                             w0**3 * innovation)
            self.x3_hat = self.x3_hat + h * dx3
        self.x1_hat = self.x1_hat + h * dx1
        self.x2_hat = self.x2_hat + h * dx2
        dt = h / p.alpha_substeps
        vt1, vt2 = self.vt1, self.vt2
        for _ in range(p.alpha_substeps):
            d1, d2 = alpha_observer_rhs(vt1, vt2, self._alpha, p.s1, p.s2, p.s3)
            vt1, vt2 = vt1 + dt * d1, vt2 + dt * d2
        self.vt1, self.vt2 = vt1, vt2
        if self.mode == self.MODES[1]:
            if p.learning == "learn_then_experience":
                self.window.add(t, h, self.W_hat)
            signal = z2 if p.learning_signal == "z2" else d_hat
            self.W_hat += h * weight_rate(self.W_hat, self._S, signal, p.Gamma, p.leakage, p.gamma, neighbour_sum, degree)
            if p.learning == "learn_then_experience" and t + h >= p.t_b - 1e-9 * h:
                self.W_bar = self.window.mean()
                self.mode = self.MODES[2]
                self.switch_time = t + h
        return tau
