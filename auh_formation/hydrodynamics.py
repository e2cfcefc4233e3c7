"""Rigid-body and hydrodynamic terms of the 6-DOF model (paper eq. 1; Fossen 2021, ch. 3-7).

    M nu_dot + C(nu) nu + D(nu) nu + Delta(eta, nu) + g(eta) = tau_d(t) + tau

All vectors are body-fixed, forces in N and moments in N m, about the body origin CO.

The force terms are evaluated four times per RK4 step on the plant's hot path, so they are
written out element by element on floats (issue 12: for 6-vectors several times faster than
numpy's per-call overhead or comprehensions), once, as the template :func:`forces_source`,
which is compiled per vehicle with its constants folded in (:mod:`auh_formation.codegen`).
:func:`internal_forces` returns a 6-tuple of floats; ``np.asarray`` of it gives an array.
"""

from __future__ import annotations

import math

import numpy as np

from .codegen import compile_function, kernels, linear_combination, literal, product, total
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


NU = ("u", "v", "w", "p", "q", "r")


def forces_source(c: tuple[float, ...], k_u: float, fold: bool = True) -> list[str]:
    """Source lines that set ``c1 .. c6`` to ``C(nu) nu + D(nu) nu + g(eta) + k_u Delta(nu)``.

    The lines read the floats ``u, v, w, p, q, r`` (body velocity) and ``sth, cth, sphi, cphi``
    (sine and cosine of pitch and roll), and ``cos`` and ``sin``; the vehicle's constants ``c``
    (:func:`force_constants`) and ``k_u`` are written in as literals, and with ``fold`` every
    product by a zero constant is left out (:mod:`auh_formation.codegen`). The one
    implementation of these terms: :func:`internal_forces` and the plant's right-hand side
    both compile it.

    The four terms, summed per component in this order:

    * Coriolis-centripetal ``C(nu) nu`` for ``C = m2c(M, nu)`` (Fossen 2021, eq. 3.46) without
      forming the matrix: with ``a = M11 nu1 + M12 nu2`` and ``b = M21 nu1 + M22 nu2`` it is
      ``[nu2 x a, nu1 x a + nu2 x b]`` (tested against :func:`m2c`);
    * diagonal linear and quadratic damping ``(D_lin + D_quad |nu|) nu`` (eq. 6.58, 6.61);
    * restoring forces ``g(eta)`` (eq. 4.6) with ``W - B`` and the arms ``r_g W - r_b B``;
    * the unmodelled dynamics of the paper's section 5 (docs/method.md section 1),
      ``Delta = [cos(u)^2 + 1, sin(v)^2 + 1, 0.1 w^2 + 1, 1 - cos(p)^2, 1 - sin(q)^2, 0.2 r^2]``.
    """
    M, l, quad, (wb, mx, my, mz) = c[:36], c[36:42], c[42:48], c[48:52]
    lines = [f"{a} = {linear_combination(M[6 * i:6 * i + 6], NU, fold)}"
             for i, a in enumerate(("a1", "a2", "a3", "b1", "b2", "b3"))]

    def damping(j: int) -> str | None:  # (l + q |x|) x, a zero part left out
        x, linear, quadratic = NU[j], l[j] != 0.0 or not fold, quad[j] != 0.0 or not fold
        if linear and quadratic:
            return f"({literal(l[j])} + {literal(quad[j])} * abs({x})) * {x}"
        if quadratic:
            return f"{literal(quad[j])} * abs({x}) * {x}"
        return f"{literal(l[j])} * {x}" if linear else None

    def restoring(*terms) -> str | None:
        kept = total(terms)
        return None if kept == "0.0" else f"({kept})"

    rows = (
        ("q * a3 - r * a2", damping(0), product(wb, "sth", fold)),
        ("r * a1 - p * a3", damping(1), product(-wb, "cth * sphi", fold)),
        ("p * a2 - q * a1", damping(2), product(-wb, "cth * cphi", fold)),
        ("v * a3 - w * a2 + q * b3 - r * b2", damping(3),
         restoring(product(-my, "cth * cphi", fold), product(mz, "cth * sphi", fold))),
        ("w * a1 - u * a3 + r * b1 - p * b3", damping(4),
         restoring(product(mz, "sth", fold), product(mx, "cth * cphi", fold))),
        ("u * a2 - v * a1 + p * b2 - q * b1", damping(5),
         restoring(product(-mx, "cth * sphi", fold), product(-my, "sth", fold))),
    )
    lines += [f"c{j + 1} = {total(row)}" for j, row in enumerate(rows)]
    if k_u != 0.0 or not fold:
        delta = ("cos(u) ** 2 + 1.0", "sin(v) ** 2 + 1.0", "0.1 * w * w + 1.0", "1.0 - cos(p) ** 2",
                 "1.0 - sin(q) ** 2", "0.2 * r * r")
        scale = "" if fold and k_u == 1.0 else f"{literal(k_u)} * "  # 1.0 * x is x
        lines += [f"c{j + 1} = c{j + 1} + {scale}({d})" for j, d in enumerate(delta)]
    return lines


def compiled_forces(c: tuple[float, ...], k_u: float):
    """``forces(phi, theta, nu) -> (c1, .., c6)``: :func:`forces_source` compiled for ``c`` and ``k_u``."""
    body = ["u, v, w, p, q, r = nu", "sth, cth, sphi, cphi = sin(theta), cos(theta), sin(phi), cos(phi)",
            *forces_source(c, k_u), "return c1, c2, c3, c4, c5, c6"]
    return compile_function("internal_forces", "phi, theta, nu", body, {"cos": math.cos, "sin": math.sin})


def internal_forces(c: tuple[float, ...], phi: float, theta: float, nu, k_u: float) -> tuple[float, ...]:
    """``C(nu) nu + D(nu) nu + g(eta) + k_u Delta(nu)`` (body frame, N and N m): :func:`forces_source`.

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

    Compiled once per vehicle and ``k_u`` (cached), with the vehicle's constants folded in;
    :class:`~auh_formation.plant.PlantModel` keeps a shorter key to the same function.
    """
    c, k_u = tuple(map(float, c)), float(k_u)
    return kernels.get(("forces", c, k_u), lambda: compiled_forces(c, k_u))(phi, theta, nu)


def paper_disturbance(t: float) -> tuple[float, ...]:
    """External disturbance ``tau_d(t)`` of the paper's Table 2 (N, N m), body frame."""
    c = math.cos(0.2 * t + math.pi / 4.0)
    return (20.0 + 5.0 * c, 15.0 + 10.0 * math.sin(0.2 * t), 0.0, 5.0 * c, 0.0, 10.0 + 5.0 * math.sin(0.5 * t))
