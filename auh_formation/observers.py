"""Observers of the controller (paper sec. 3.2-3.3), as right-hand sides per DOF.

Every function returns time derivatives of 6-vectors (elementwise gains); the
controller integrates them with explicit Euler at its step. Notation: ``y = x1``
measured pose, ``v = J1 tau`` the commanded acceleration, ``F_hat = W' S(x)``.

* NN state observer, eq. 17 (Luenberger with the NN and DO in the model):
  ``x1_hat_dot = x2_hat + L1 (y - x1_hat)``,
  ``x2_hat_dot = v + d_hat + F_hat + L2 (y - x1_hat)``.
* Linear extended state observer, the paper's ESO baseline (ref. [17]), bandwidth
  ``w0`` (gains ``3 w0, 3 w0^2, w0^3``): ``x3_hat`` estimates the lumped
  ``J1 tau_d + F``.
* ``alpha_dot`` observer, eq. 26: ``vt1_dot = vt2 - s1 sig^(1-1/s3)(vt1 - alpha)``,
  ``vt2_dot = -s2 sig^(1-2/s3)(vt1 - alpha)``, ``sig^a(m) = sign(m) |m|^a``.
* Disturbance observer, eq. 29 with ``p(z2) = l z2``:
  ``xi_dot = -l xi - l (v - vt2 + F_hat + l z2)``, ``d_hat = xi + l z2``.
"""

from __future__ import annotations

import numpy as np

from .codegen import expression_function

# Each equation is written once, as an expression over the names of its arguments. The
# functions below evaluate them as written, on floats or arrays; the controller compiles the
# same expressions per DOF with its gains as literals (codegen.render, docs/deviations.md D57).

#: eq. 17: ``(x1_hat_dot, x2_hat_dot)``; the innovation ``y - x1_hat`` written in place (the same float)
NNSO = ("x2_hat + L1 * (y - x1_hat)", "v + d_hat + F_hat + L2 * (y - x1_hat)")
#: the ESO baseline: ``(x1_hat_dot, x2_hat_dot, x3_hat_dot)``
ESO = ("x2_hat + 3.0 * w0 * (y - x1_hat)", "x3_hat + v + 3.0 * w0 * w0 * (y - x1_hat)", "w0**3 * (y - x1_hat)")
#: eq. 29 with ``p(z2) = l z2``: ``xi_dot``
DO_RHS = "-l * xi - l * (v - vt2 + F_hat + l * z2)"
#: eq. 29: ``d_hat``
DO_OUTPUT = "xi + l * z2"

nnso_rhs = expression_function("nnso_rhs", "x1_hat, x2_hat, y, v, d_hat, F_hat, L1, L2", NNSO,
                               "NN-based Luenberger observer (eq. 17): ``(x1_hat_dot, x2_hat_dot)``.")
eso_rhs = expression_function("eso_rhs", "x1_hat, x2_hat, x3_hat, y, v, w0", ESO,
                              "Linear ESO with bandwidth ``w0`` (1/s): ``(x1_hat_dot, x2_hat_dot, x3_hat_dot)``.")
do_rhs = expression_function("do_rhs", "xi, v, vt2, F_hat, z2, l", (DO_RHS,),
                             "Disturbance observer state derivative ``xi_dot`` (eq. 29, ``p(z2) = l z2``).")
do_output = expression_function("do_output", "xi, z2, l", (DO_OUTPUT,), "Disturbance estimate ``d_hat = xi + l z2`` (eq. 29).")


#: eq. 26: ``(vt1_dot, vt2_dot)`` with ``m = vt1 - alpha``, ``p1 = |m|^(1 - 1/s3)`` and ``p2 = |m|^(1 - 2/s3)``
#: (``copysign(p, m)`` is ``sig^a(m)``)
ALPHA_OBSERVER = ("vt2 - s1 * copysign(p1, m)", "-s2 * copysign(p2, m)")

_alpha_rates = expression_function("alpha_rates", "vt2, m, p1, p2, s1, s2", ALPHA_OBSERVER,
                                   "eq. 26's rates from the powers ``p1``, ``p2`` of ``|m|``.", {"copysign": np.copysign})


def sig(m, a):
    """``sign(m) |m|^a``."""
    return np.copysign(np.abs(m) ** a, m)


def alpha_observer_rhs(vt1, vt2, alpha, s1, s2, s3):
    """Nonlinear observer of ``alpha_dot`` (eq. 26): ``(vt1_dot, vt2_dot)``."""
    m = vt1 - alpha
    return _alpha_rates(vt2, m, np.abs(m) ** (1.0 - 1.0 / s3), np.abs(m) ** (1.0 - 2.0 / s3), s1, s2)
