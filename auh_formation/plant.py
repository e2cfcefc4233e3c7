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
from .codegen import CACHE_SIZE, compile_function, kernels, key_of, linear_combination, literal
from .errors import ParameterError
from .kinematics import THETA_LIMIT, check_pitch
from .vehicles import VECTOR_FIELDS, Vehicle


#: ``(id(constants), compile) -> (constants, k_u, theta_limit, kernel)``: a model's compiled functions
#: by the identity of its constants (:meth:`PlantModel._kernel`), so the model itself holds only data.
_BOUND: dict[tuple, tuple] = {}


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
        # the constants its compiled functions are built from, and only from (D56)
        self._constants = (hd.force_constants(self.M, v.D_lin, v.D_quad, v.W, v.B, v.r_g, v.r_b),
                           tuple(self.M_inv.ravel().tolist()))
        for name in ("uncertainty_gain", "disturbance_gain", "theta_limit"):
            if not math.isfinite(getattr(self, name)):
                raise ParameterError(f"{name}: {getattr(self, name)} must be finite")

    def disturbance(self, t: float) -> np.ndarray:
        """Applied disturbance ``k_d tau_d(t)`` (body frame, N and N m)."""
        return np.array(self._disturbance(t))

    def _disturbance(self, t: float):
        k = self.disturbance_gain
        return (0.0,) * 6 if k == 0.0 else tuple(k * d for d in hd.paper_disturbance(t))

    _forces = property(lambda self: self._constants[0], doc=":func:`~auh_formation.hydrodynamics.force_constants`")
    _M_inv_flat = property(lambda self: self._constants[1], doc="``M^-1`` row-major")

    def _internal_forces(self, eta, nu) -> tuple[float, ...]:
        return hd.internal_forces(self._forces, eta[3], eta[4], nu, self.uncertainty_gain)  # not on the step's path

    def internal_forces(self, eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
        """``C(nu) nu + D(nu) nu + k_u Delta(nu) + g(eta)`` (body frame)."""
        return np.array(self._internal_forces(np.asarray(eta, float).tolist(), np.asarray(nu, float).tolist()))

    def _rhs_function(self):
        """``rhs(eta, nu, loads) -> [eta_dot, nu_dot]`` (12 floats), compiled for this vehicle (D56).

        Looked up by the key of the vehicle's constants, ``uncertainty_gain`` and ``theta_limit``
        (all written into it as literals, so a changed value finds another function); the
        model itself holds only data.
        """
        return self._kernel(compile_rhs)

    def _kernel(self, compile):
        """``compile(*constants, k_u, theta_limit)``, looked up by the key of what it is built from, and
        remembered for this very ``_constants`` tuple (a step asks for it: one dictionary lookup)."""
        k_u, limit, constants = self.uncertainty_gain, self.theta_limit, self._constants
        bound = (id(constants), compile)
        entry = _BOUND.get(bound)
        if entry is None or entry[0] is not constants or entry[1] != k_u or entry[2] != limit:
            if len(_BOUND) >= CACHE_SIZE and bound not in _BOUND:
                _BOUND.pop(next(iter(_BOUND)))
            kernel = kernels.get((compile.__name__, key_of(constants), k_u, limit),
                                 lambda: compile(*constants, k_u, limit))
            entry = _BOUND[bound] = (constants, k_u, limit, kernel)  # holds the tuple: its id is not reused
        return entry[3]

    def _loads(self, t: float, tau) -> tuple[float, ...]:
        """``tau + k_d tau_d(t)`` as floats."""
        k = self.disturbance_gain
        t1, t2, t3, t4, t5, t6 = tau
        if k == 0.0:
            return t1 + 0.0, t2 + 0.0, t3 + 0.0, t4 + 0.0, t5 + 0.0, t6 + 0.0
        d1, d2, d3, d4, d5, d6 = hd.paper_disturbance(t)
        return t1 + k * d1, t2 + k * d2, t3 + k * d3, t4 + k * d4, t5 + k * d5, t6 + k * d6

    def rhs(self, t: float, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """State derivative ``[eta_dot, nu_dot]`` for the applied load ``tau`` (+ tau_ext)."""
        x = np.asarray(x, float).tolist()
        return np.array(self._rhs_function()(x[:6], x[6:], self._loads(t, np.asarray(tau, float).tolist())))

    def lumped_uncertainty(self, eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
        """``F`` of paper eq. 3 in the earth frame (m/s^2, rad/s^2)."""
        return self.diagnostics(0.0, eta, nu, (0.0,) * 6)[1]

    def diagnostics(self, t: float, eta, nu, tau_ext) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(eta_dot, F, tau_d, a_d)`` at time ``t`` (s) for the pose ``eta`` and velocity ``nu``.

        ``eta_dot = J(eta) nu`` (m/s, rad/s), ``F`` as :meth:`lumped_uncertainty`, ``tau_d`` the
        applied disturbance (:meth:`disturbance`, N and N m) and ``a_d = J(eta) M^-1 (tau_d +
        tau_ext)``, the acceleration of the external loads (m/s^2, rad/s^2): the plant FMU's
        diagnostic outputs, from one compiled function (:func:`diagnostics_source`).
        """
        values = self.diagnostic_values(t, eta, nu, tau_ext)
        return np.array(values[:6]), np.array(values[6:12]), np.array(values[12:18]), np.array(values[18:])

    def diagnostic_values(self, t: float, eta, nu, tau_ext) -> list[float]:
        """:meth:`diagnostics` as 24 floats, ``eta_dot, F, tau_d, a_d`` one after the other (the plant
        FMU writes them into its ports at once)."""
        tau_d = self._disturbance(t)
        extra = [d + e for d, e in zip(tau_d, np.asarray(tau_ext, float).tolist())]
        out = self._kernel(compile_diagnostics)(np.asarray(eta, float).tolist(), np.asarray(nu, float).tolist(), extra)
        return [*out[:12], *tau_d, *out[12:]]

    def step(self, t: float, x: np.ndarray, tau, h: float, substeps: int = 1) -> np.ndarray:
        """Advance ``x`` from ``t`` to ``t + h`` by ``substeps`` classical RK4 steps, ``tau`` held
        (6 floats: an array or a sequence).

        Raises :class:`~auh_formation.kinematics.PitchSingularityError` if any stage
        reaches the pitch limit and :class:`FloatingPointError` if the state stops being
        finite; ``x`` itself is never modified.
        """
        dt = h / substeps
        half = 0.5 * dt
        sixth = dt / 6.0
        tau = np.asarray(tau, float).tolist()
        x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11, x12 = np.asarray(x, float).tolist()
        rhs, loads = self._rhs_function(), self._loads
        # The stages are written out on 12 named floats: a comprehension per stage would cost
        # as much as a right-hand side. The two mid-point stages share one disturbance.
        for k in range(substeps):
            tk = t + k * dt
            mid = loads(tk + half, tau)
            a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12 = rhs(
                (x1, x2, x3, x4, x5, x6), (x7, x8, x9, x10, x11, x12), loads(tk, tau))
            b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11, b12 = rhs(
                (x1 + half * a1, x2 + half * a2, x3 + half * a3, x4 + half * a4, x5 + half * a5, x6 + half * a6),
                (x7 + half * a7, x8 + half * a8, x9 + half * a9, x10 + half * a10, x11 + half * a11,
                 x12 + half * a12), mid)
            c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12 = rhs(
                (x1 + half * b1, x2 + half * b2, x3 + half * b3, x4 + half * b4, x5 + half * b5, x6 + half * b6),
                (x7 + half * b7, x8 + half * b8, x9 + half * b9, x10 + half * b10, x11 + half * b11,
                 x12 + half * b12), mid)
            d1, d2, d3, d4, d5, d6, d7, d8, d9, d10, d11, d12 = rhs(
                (x1 + dt * c1, x2 + dt * c2, x3 + dt * c3, x4 + dt * c4, x5 + dt * c5, x6 + dt * c6),
                (x7 + dt * c7, x8 + dt * c8, x9 + dt * c9, x10 + dt * c10, x11 + dt * c11, x12 + dt * c12),
                loads(tk + dt, tau))
            x1, x2, x3 = x1 + sixth * (a1 + 2.0 * (b1 + c1) + d1), x2 + sixth * (a2 + 2.0 * (b2 + c2) + d2), \
                x3 + sixth * (a3 + 2.0 * (b3 + c3) + d3)
            x4, x5, x6 = x4 + sixth * (a4 + 2.0 * (b4 + c4) + d4), x5 + sixth * (a5 + 2.0 * (b5 + c5) + d5), \
                x6 + sixth * (a6 + 2.0 * (b6 + c6) + d6)
            x7, x8, x9 = x7 + sixth * (a7 + 2.0 * (b7 + c7) + d7), x8 + sixth * (a8 + 2.0 * (b8 + c8) + d8), \
                x9 + sixth * (a9 + 2.0 * (b9 + c9) + d9)
            x10, x11, x12 = x10 + sixth * (a10 + 2.0 * (b10 + c10) + d10), \
                x11 + sixth * (a11 + 2.0 * (b11 + c11) + d11), x12 + sixth * (a12 + 2.0 * (b12 + c12) + d12)
        xs = [x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11, x12]
        if not math.isfinite(sum(xs)) and not all(map(math.isfinite, xs)):  # (a sum of finite values can overflow)
            raise FloatingPointError(f"plant state is not finite at t = {t + h:.6g} s: {np.array(xs)}")
        check_pitch(x5, self.theta_limit)
        return np.array(xs)


def rhs_source(forces: tuple[float, ...], M_inv_flat: tuple[float, ...], k_u: float, theta_limit: float,
               fold: bool = True) -> list[str]:
    """Body of ``rhs(eta, nu, loads)``: ``[eta_dot, nu_dot]`` for the applied ``loads = tau + k_d tau_d(t)``.

    ``eta_dot = J(eta) nu`` (the entries of :func:`~auh_formation.kinematics.J`, Fossen 2021,
    eq. 2.53) and ``nu_dot = M^-1 (loads - forces)`` with the forces of
    :func:`~auh_formation.hydrodynamics.forces_source`, written out on plain floats (the sums of
    a row-by-row product, in order): on 6-vectors several times faster than numpy calls,
    comprehensions or helper calls, and this runs four times per RK4 step. ``M^-1``, the
    force constants and the pitch limit ``theta_limit`` (rad) are literals; with ``fold`` the
    products by zero constants are left out.
    """
    f = ("f1", "f2", "f3", "f4", "f5", "f6")
    return [
        "l1, l2, l3, l4, l5, l6 = loads",
        *_preamble(theta_limit),
        *hd.forces_source(forces, k_u, fold),
        "f1, f2, f3, f4, f5, f6 = l1 - c1, l2 - c2, l3 - c3, l4 - c4, l5 - c5, l6 - c6",
        "return (",
        *(f"        {e}," for e in pose_rate(NU)),
        *(f"        {linear_combination(M_inv_flat[6 * i:6 * i + 6], f, fold)}," for i in range(6)),
        ")",
    ]


NU = ("u", "v", "w", "p", "q", "r")


def _preamble(theta_limit: float) -> list[str]:
    """Lines unpacking ``nu`` and ``eta``'s angles, refusing the pitch limit, and the trigonometry
    that :func:`pose_rate` and :func:`~auh_formation.hydrodynamics.forces_source` read."""
    return [
        "u, v, w, p, q, r = nu",
        "phi, theta, psi = eta[3], eta[4], eta[5]",
        f"check_pitch(theta, {literal(theta_limit)})",
        "cphi, sphi = cos(phi), sin(phi)",
        "cth, sth, tth = cos(theta), sin(theta), tan(theta)",
        "cpsi, spsi = cos(psi), sin(psi)",
    ]


def pose_rate(x: tuple[str, ...]) -> list[str]:
    """``J(eta) x`` (Fossen 2021, eq. 2.53) as six expressions in the float names ``x``, reading the
    trigonometry of :func:`_preamble`: :func:`rotation` of the first three, :func:`euler_rate` of the last."""
    return rotation(x[:3]) + euler_rate(x[3:])


def rotation(x: tuple[str, ...]) -> list[str]:
    """``R_zyx(phi, theta, psi) x`` (Fossen 2021, eq. 2.18) as three expressions."""
    a, b, c = x
    return [f"cpsi * cth * {a} + (-spsi * cphi + cpsi * sth * sphi) * {b} + (spsi * sphi + cpsi * cphi * sth) * {c}",
            f"spsi * cth * {a} + (cpsi * cphi + sphi * sth * spsi) * {b} + (-cpsi * sphi + sth * spsi * cphi) * {c}",
            f"-sth * {a} + cth * sphi * {b} + cth * cphi * {c}"]


def euler_rate(x: tuple[str, ...]) -> list[str]:
    """``T_zyx(phi, theta) x`` (Fossen 2021, eq. 2.41) as three expressions."""
    d, e, f = x
    return [f"{d} + sphi * tth * {e} + cphi * tth * {f}", f"cphi * {e} + -sphi * {f}",
            f"sphi / cth * {e} + cphi / cth * {f}"]


def diagnostics_source(forces: tuple[float, ...], M_inv_flat: tuple[float, ...], k_u: float, theta_limit: float,
                       fold: bool = True) -> list[str]:
    """Body of ``diagnostics(eta, nu, extra)``: ``eta_dot``, ``F`` and ``J M^-1 extra`` (18 floats).

    * ``eta_dot = J(eta) nu`` (:func:`pose_rate`, as in the right-hand side);
    * ``F = J_dot(eta, nu) nu - J(eta) M^-1 forces`` (paper eq. 3; the module docstring), with
      ``J_dot nu = [R (omega x nu_1), (dT/dphi phi_dot + dT/dtheta theta_dot) omega]``
      (Fossen 2021, eq. 2.56; :func:`~auh_formation.kinematics.J_dot` is the same as a matrix);
    * ``J(eta) M^-1 extra``: the acceleration a body-frame load ``extra`` gives (``a_d``).

    On floats, the constants folded in, as :func:`rhs_source`: the FMU's diagnostic outputs
    cost a few numpy calls each otherwise, and the recorder reads them every output row.
    """
    m = [f"m{i}" for i in range(1, 7)]
    g = [f"g{i}" for i in range(1, 7)]
    return [
        "x1, x2, x3, x4, x5, x6 = extra",
        *_preamble(theta_limit),
        *hd.forces_source(forces, k_u, fold),
        *(f"{m[i]} = {linear_combination(M_inv_flat[6 * i:6 * i + 6], ('c1', 'c2', 'c3', 'c4', 'c5', 'c6'), fold)}"
          for i in range(6)),
        *(f"{g[i]} = {linear_combination(M_inv_flat[6 * i:6 * i + 6], ('x1', 'x2', 'x3', 'x4', 'x5', 'x6'), fold)}"
          for i in range(6)),
        "e1, e2, e3, e4, e5, e6 = " + ", ".join(pose_rate(NU)),  # eta_dot; e4, e5 are phi_dot, theta_dot
        "y1, y2, y3 = q * w - r * v, r * u - p * w, p * v - q * u",  # omega x nu_1
        "sec2 = 1.0 / (cth * cth)",
        "jd1, jd2, jd3 = " + ", ".join(rotation(("y1", "y2", "y3"))),
        "jd4 = (cphi * tth * q - sphi * tth * r) * e4 + (sphi * sec2 * q + cphi * sec2 * r) * e5",
        "jd5 = (-sphi * q - cphi * r) * e4",
        "jd6 = (cphi / cth * q - sphi / cth * r) * e4 + (sphi * sth * sec2 * q + cphi * sth * sec2 * r) * e5",
        "jm1, jm2, jm3, jm4, jm5, jm6 = " + ", ".join(pose_rate(m)),
        "return (e1, e2, e3, e4, e5, e6, jd1 - jm1, jd2 - jm2, jd3 - jm3, jd4 - jm4, jd5 - jm5, jd6 - jm6,",
        *(f"        {e}," for e in pose_rate(g)),
        ")",
    ]


#: what the compiled plant functions call
_NAMESPACE = {"cos": math.cos, "sin": math.sin, "tan": math.tan, "check_pitch": check_pitch}


def compile_diagnostics(forces, M_inv_flat, k_u: float, theta_limit: float, fold: bool = True):
    """:func:`diagnostics_source` compiled: ``diagnostics(eta, nu, extra)``."""
    return compile_function("plant_diagnostics", "eta, nu, extra",
                            diagnostics_source(forces, M_inv_flat, k_u, theta_limit, fold), _NAMESPACE)


def compile_rhs(forces, M_inv_flat, k_u: float, theta_limit: float, fold: bool = True):
    """:func:`rhs_source` compiled: ``rhs(eta, nu, loads)``, raising at the pitch limit ``theta_limit``."""
    return compile_function("plant_rhs", "eta, nu, loads", rhs_source(forces, M_inv_flat, k_u, theta_limit, fold),
                            _NAMESPACE)


#: RK4 sub-steps per communication step: beyond this a step is better made shorter by the host (a
#: doStep of 10^9 sub-steps ran for minutes)
MAX_SUBSTEPS = 10_000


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
    if not 1 <= substeps <= MAX_SUBSTEPS:
        raise ParameterError(f"substeps: {substeps} must be a whole number from 1 to {MAX_SUBSTEPS} "
                             "(RK4 steps per communication step; shorten the step size instead)")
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
