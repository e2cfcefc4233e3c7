"""Prescribed-performance functions and the error transformation (paper sec. 3.1).

Finite-time performance function (FTPF), paper eq. 7, per DOF:

    beta_dot = -k1 [(beta - beta_inf)^(2 - k2) + (beta - beta_inf)^k2]   (t <= t_f),  0 after
    k1 = atan((beta_0 - beta_inf)^(1 - k2)) / ((1 - k2) t_f)

whose closed form (substitute ``x = (beta - beta_inf)^(1 - k2)``, then
``x_dot = -(1 - k2) k1 (1 + x^2)``) is

    beta(t) = beta_inf + tan(atan((beta_0 - beta_inf)^(1 - k2)) - (1 - k2) k1 t)^(1 / (1 - k2))

so ``beta(t_f) = beta_inf`` exactly. Baseline "PPC" (paper ref. [18]):
``beta = (beta_0 - beta_inf) exp(-l t) + beta_inf``.

Error transformation, paper eq. 14-16 and 21: ``z1 = atanh(e1 / beta)`` and

    z1_dot = Y (x2 - eta_r_dot) - Theta e1,
    chi = beta / (beta^2 - e1^2),   theta = (beta_dot / beta) chi.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .codegen import assignments, compile_function, kernels, returned
from .errors import ParameterError


@dataclass(frozen=True)
class FiniteTimePerformance:
    """FTPF of paper eq. 7 (arrays broadcast per DOF); times in s, values in m or rad."""

    beta_0: np.ndarray
    beta_inf: np.ndarray
    k2: float
    t_f: float

    def __post_init__(self):
        b0, binf = np.asarray(self.beta_0, float), np.asarray(self.beta_inf, float)
        object.__setattr__(self, "beta_0", b0)
        object.__setattr__(self, "beta_inf", binf)
        if not 0.0 < self.k2 < 1.0:
            raise ParameterError(f"k2: {self.k2} must lie in (0, 1) (paper eq. 7)")
        if not self.t_f > 0.0:
            raise ParameterError(f"t_f: {self.t_f} s must be positive")
        _check_funnel_bounds(b0, binf)
        a = 1.0 - self.k2
        object.__setattr__(self, "_atan0", np.arctan((b0 - binf) ** a))
        object.__setattr__(self, "_final", (binf.tolist(), [0.0] * binf.size))  # t >= t_f, for at()
        object.__setattr__(self, "_minus_k1", -self.k1)

    @property
    def k1(self) -> np.ndarray:
        return self._atan0 / ((1.0 - self.k2) * self.t_f)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(beta(t), beta_dot(t))``."""
        beta, beta_dot = self.at(t)
        return np.array(beta), np.array(beta_dot)

    def at(self, t: float) -> tuple[list[float], list[float]]:
        """``(beta(t), beta_dot(t))`` as lists of floats (for ``t >= t_f`` shared: do not modify).

        numpy for the transcendental functions (its SIMD ``tan`` and ``pow`` may differ from
        ``math``'s in the last bit, and the controller must not change its rounding).
        """
        if t >= self.t_f:
            return self._final
        a = 1.0 - self.k2
        e = np.tan(self._atan0 * (1.0 - max(t, 0.0) / self.t_f)) ** (1.0 / a)
        beta_dot = self._minus_k1 * (e ** (2.0 - self.k2) + e**self.k2)
        return (self.beta_inf + e).tolist(), beta_dot.tolist()

    def rhs(self, beta: np.ndarray) -> np.ndarray:
        """Right-hand side of eq. 7 for ``t <= t_f`` (used to check the closed form)."""
        e = np.maximum(np.asarray(beta, float) - self.beta_inf, 0.0)
        return -self.k1 * (e ** (2.0 - self.k2) + e**self.k2)


@dataclass(frozen=True)
class ExponentialPerformance:
    """Exponential prescribed performance (paper's PPC baseline, ref. [18]); rate in 1/s."""

    beta_0: np.ndarray
    beta_inf: np.ndarray
    rate: float

    def __post_init__(self):
        object.__setattr__(self, "beta_0", np.asarray(self.beta_0, float))
        object.__setattr__(self, "beta_inf", np.asarray(self.beta_inf, float))
        if not self.rate > 0.0:
            raise ParameterError(f"ppc_rate: {self.rate} 1/s must be positive")
        _check_funnel_bounds(self.beta_0, self.beta_inf)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        beta, beta_dot = self.at(t)
        return np.array(beta), np.array(beta_dot)

    def at(self, t: float) -> tuple[list[float], list[float]]:
        """``(beta(t), beta_dot(t))`` as lists of floats."""
        g = math.exp(-self.rate * max(t, 0.0))
        decay = [(b0 - binf) * g for b0, binf in zip(self.beta_0.tolist(), self.beta_inf.tolist())]
        return [binf + d for binf, d in zip(self.beta_inf.tolist(), decay)], [-self.rate * d for d in decay]


def first_outside(e1, beta) -> int | None:
    """Index of the first DOF with ``|e1| >= beta`` (or a non-finite error), None if all are strictly inside."""
    outside = np.flatnonzero(~(np.abs(np.asarray(e1, float)) < np.asarray(beta, float)))
    return int(outside[0]) if outside.size else None


def _check_funnel_bounds(beta_0: np.ndarray, beta_inf: np.ndarray) -> None:
    if np.any(~(beta_inf > 0.0)):
        i = int(np.flatnonzero(~(beta_inf > 0.0))[0])
        raise ParameterError(f"beta_inf[{i + 1}]: {beta_inf.flat[i]} must be positive")
    if np.any(~(beta_0 > beta_inf)):
        i = int(np.flatnonzero(~(beta_0 > beta_inf))[0])
        raise ParameterError(
            f"beta_0[{i + 1}]: {beta_0.flat[i]} must exceed beta_inf[{i + 1}] = {beta_inf.flat[i]}"
        )


@dataclass
class Transformed:
    """Result of :func:`error_transform` (all per DOF)."""

    z1: np.ndarray
    chi: np.ndarray
    theta: np.ndarray
    e1: np.ndarray  # the error actually used: e1 with |e1/beta| saturated at ratio_limit
    violated: np.ndarray  # |e1| >= beta


#: eq. 16 and 21 per DOF, in order: each name is set from the ones before (``ratio_limit`` < 1
#: saturates ``e1 / beta`` outside the funnel; ``chi = beta / (beta^2 - e1^2)``)
TRANSFORM = (
    ("ratio", "e1 / beta"),
    ("r", "ratio_limit if ratio > ratio_limit else -ratio_limit if ratio < -ratio_limit else ratio"),  # clip
    ("chi", "1.0 / (beta * (1.0 - r * r))"),
    ("theta", "(beta_dot / beta) * chi"),
    ("e1_used", "r * beta"),
    ("violated", "abs(ratio) >= 1.0"),
)


def _compiled_transform(n: int):
    body = [line for j in range(n) for line in assignments(
        TRANSFORM, {"e1": f"e1[{j}]", "beta": f"beta[{j}]", "beta_dot": f"beta_dot[{j}]"}, j)]
    body.append(returned(("r", "chi", "theta", "e1_used", "violated"), n, "()"))
    return compile_function("transform", "e1, beta, beta_dot, ratio_limit", body, {})


def transform(e1: list[float], beta: list[float], beta_dot: list[float], ratio_limit: float):
    """:func:`error_transform` on floats: ``(z1, chi, theta, e1_used, violated)``, each a sequence of floats.

    :data:`TRANSFORM` compiled for ``len(e1)`` DOFs (plain floats: numpy's per-call cost
    dominates on 6 elements), then one ``np.arctanh`` (numpy's SIMD ``atanh`` may differ from
    ``math.atanh`` in the last bit).
    """
    n = len(e1)
    r, chi, theta, e1_used, violated = kernels.get(("transform", n), lambda: _compiled_transform(n))(
        e1, beta, beta_dot, ratio_limit)
    return np.arctanh(r).tolist(), chi, theta, e1_used, violated


def error_transform(e1: np.ndarray, beta: np.ndarray, beta_dot: np.ndarray, ratio_limit: float) -> Transformed:
    """``z1 = atanh(e1 / beta)`` with ``Y = diag(chi)``, ``Theta = diag(theta)`` (eq. 16, 21).

    Outside the funnel (``|e1| >= beta``) the transformation is undefined; the ratio
    ``e1 / beta`` is then saturated at ``+-ratio_limit`` (< 1), so every output stays
    finite, and ``violated`` flags the DOF. Arrays in and out; :func:`transform` does the work.
    """
    z1, chi, theta, e1_used, violated = transform(*(np.ravel(v).tolist() for v in (e1, beta, beta_dot)), ratio_limit)
    return Transformed(np.array(z1), np.array(chi), np.array(theta), np.array(e1_used), np.array(violated, dtype=bool))
