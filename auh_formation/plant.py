"""The AUH plant: 6-DOF equations of motion and their fixed-step integration.

    eta_dot = J(eta) nu                                                    (paper eq. 1)
    M nu_dot = tau + tau_ext + k_d tau_d(t) - C(nu) nu - D(nu) nu - k_u Delta(nu) - g(eta)

``k_d`` and ``k_u`` scale (0 switches off) the paper's disturbance and uncertainty.
In the second-order form of paper eq. 3, with ``x1 = eta`` and ``x2 = eta_dot``,

    x2_dot = J1 (tau + tau_ext + k_d tau_d) + F,   J1 = J M^-1
    F = J_dot nu - J M^-1 (C(nu) nu + D(nu) nu + k_u Delta(nu) + g(eta))

so ``F`` is everything in ``eta_ddot`` except the applied loads (docs/method.md 1.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import hydrodynamics as hd
from .errors import ParameterError
from .kinematics import THETA_LIMIT, J, J_dot, check_pitch, pose_rate
from .vehicles import VECTOR_FIELDS, Vehicle


@dataclass
class PlantModel:
    """Equations of motion of one vehicle.

    Parameters
    ----------
    vehicle : Vehicle
        Physical parameters (validated on construction).
    uncertainty_gain : float
        Scale ``k_u`` of the paper's ``Delta(nu)``; 0 switches it off.
    disturbance_gain : float
        Scale ``k_d`` of the paper's ``tau_d(t)`` (Table 2); 0 switches it off.
    theta_limit : float
        Pitch angle (rad) beyond which the model refuses to evaluate (``T_zyx`` singular).

    The state ``x = [eta, nu]`` is handled as plain floats inside :meth:`step` (see
    :mod:`auh_formation.hydrodynamics` for why); the public methods take and return arrays.
    """

    vehicle: Vehicle
    uncertainty_gain: float = 1.0
    disturbance_gain: float = 1.0
    theta_limit: float = THETA_LIMIT

    def __post_init__(self):
        self.vehicle.validate()
        v = self.vehicle
        self.M = v.M
        self.M_inv = np.linalg.inv(self.M)
        self._M_rows = [tuple(row) for row in self.M.tolist()]
        self._M_inv_rows = [tuple(row) for row in self.M_inv.tolist()]
        self._damping = (v.D_lin.tolist(), v.D_quad.tolist())
        self._restoring = (float(v.W), float(v.B), v.r_g.tolist(), v.r_b.tolist())

    def disturbance(self, t: float) -> np.ndarray:
        """Applied disturbance ``k_d tau_d(t)`` (body frame, N and N m)."""
        return np.array(self._disturbance(t))

    def _disturbance(self, t: float):
        k = self.disturbance_gain
        return (0.0,) * 6 if k == 0.0 else tuple(k * d for d in hd.paper_disturbance(t))

    def _internal_forces(self, eta, nu) -> list[float]:
        W, B, r_g, r_b = self._restoring
        c = hd.coriolis_force(self._M_rows, nu)
        d = hd.damping_force(*self._damping, nu)
        g = hd.gvect(W, B, eta[4], eta[3], r_g, r_b)
        k = self.uncertainty_gain
        if k == 0.0:
            return [ci + di + gi for ci, di, gi in zip(c, d, g)]
        delta = hd.paper_uncertainty(nu)
        return [ci + di + gi + k * ui for ci, di, gi, ui in zip(c, d, g, delta)]

    def internal_forces(self, eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
        """``C(nu) nu + D(nu) nu + k_u Delta(nu) + g(eta)`` (body frame)."""
        return np.array(self._internal_forces(np.asarray(eta, float).tolist(), np.asarray(nu, float).tolist()))

    def _rhs(self, t: float, x: list[float], tau) -> list[float]:
        eta, nu = x[:6], x[6:]
        f = [ti + di - fi for ti, di, fi in zip(tau, self._disturbance(t), self._internal_forces(eta, nu))]
        nu_dot = [m0 * f[0] + m1 * f[1] + m2 * f[2] + m3 * f[3] + m4 * f[4] + m5 * f[5] for m0, m1, m2, m3, m4, m5 in self._M_inv_rows]
        return pose_rate(eta, nu, self.theta_limit) + nu_dot

    def rhs(self, t: float, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """State derivative ``[eta_dot, nu_dot]`` for the applied load ``tau`` (+ tau_ext)."""
        return np.array(self._rhs(t, np.asarray(x, float).tolist(), np.asarray(tau, float).tolist()))

    def lumped_uncertainty(self, eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
        """``F`` of paper eq. 3 in the earth frame (m/s^2, rad/s^2)."""
        Jm = J(eta, self.theta_limit)
        return J_dot(eta, nu, self.theta_limit) @ nu - Jm @ (self.M_inv @ self.internal_forces(eta, nu))

    def step(self, t: float, x: np.ndarray, tau: np.ndarray, h: float, substeps: int = 1) -> np.ndarray:
        """Advance ``x`` from ``t`` to ``t + h`` by ``substeps`` classical RK4 steps, ``tau`` held.

        Raises :class:`~auh_formation.kinematics.PitchSingularityError` if any stage
        reaches the pitch limit and :class:`FloatingPointError` if the state stops being
        finite; ``x`` itself is never modified.
        """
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
        out = np.array(xs)
        if not np.all(np.isfinite(out)):
            raise FloatingPointError(f"plant state is not finite at t = {t + h:.6g} s: {out}")
        check_pitch(out[4], self.theta_limit)
        return out


def plant_from_parameters(p) -> tuple[PlantModel, np.ndarray, int]:
    """``(model, x0, substeps)`` from the plant FMU's parameters grouped by name.

    ``p`` holds every :class:`Vehicle` field, ``uncertainty_enabled``, ``uncertainty_gain``,
    ``disturbance_enabled``, ``disturbance_gain``, ``substeps``, ``theta_limit``, ``eta0``
    and ``nu0`` (see :func:`auh_formation.parameters.group`).
    """
    from dataclasses import fields

    vehicle_values = {f.name: np.array(p[f.name], dtype=float) if f.name in VECTOR_FIELDS else float(p[f.name])
                      for f in fields(Vehicle)}
    substeps, theta_limit = int(p["substeps"]), float(p["theta_limit"])
    x0 = np.concatenate([np.asarray(p["eta0"], float), np.asarray(p["nu0"], float)])
    if substeps < 1:
        raise ParameterError(f"substeps: {substeps} must be >= 1")
    if not 0.0 < theta_limit < np.pi / 2:
        raise ParameterError(f"theta_limit: {theta_limit} rad must lie in (0, pi/2)")
    if not np.all(np.isfinite(x0)):
        raise ParameterError("eta0, nu0: the initial state must be finite")
    for name in ("uncertainty_gain", "disturbance_gain"):  # scales: 0 switches off, a sign would flip the model
        if not (math.isfinite(float(p[name])) and float(p[name]) >= 0.0):
            raise ParameterError(f"{name}: {p[name]} must be a finite number >= 0 (0 switches it off)")
    if abs(x0[4]) >= theta_limit:
        raise ParameterError(f"eta0[5]: initial pitch {x0[4]} rad is beyond theta_limit = {theta_limit}")
    model = PlantModel(
        Vehicle(**vehicle_values),
        uncertainty_gain=float(p["uncertainty_gain"]) if p["uncertainty_enabled"] else 0.0,
        disturbance_gain=float(p["disturbance_gain"]) if p["disturbance_enabled"] else 0.0,
        theta_limit=theta_limit,
    )
    return model, x0, substeps
