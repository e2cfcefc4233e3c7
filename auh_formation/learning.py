"""Cooperative weight learning and experience (paper eq. 31, 35).

Weight update of AUH ``i``, sub-network ``j`` (eq. 31; sign from the Lyapunov proof with
``W_tilde = W* - W_hat``):

    W_hat_ij_dot = Gamma_j (S(x) z2_ij - sigma_j W_hat_ij) - gamma_j sum_k a_ik (W_hat_ij - W_hat_kj)

The controller does not know the graph: the master hands it the neighbour sum
``sum_k a_ik W_hat_k`` and the degree ``sum_k a_ik``, and the consensus term is
``-gamma_j (degree W_hat_ij - neighbour_sum_j)``.

Experience (eq. 35): ``W_bar_ij = mean of W_hat_ij(t)`` over ``[t_a, t_b]``, stored in a
JSON file whose header records the network shape, so that a later run can check that
the weights mean the same thing before using them.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ExperienceError
from .files import atomic_write_text
from .rbf import NetworkShape

EXPERIENCE_FORMAT = "auh-formation experience"
EXPERIENCE_VERSION = 1


def weight_rate(W, S, z2, Gamma, leakage, gamma, neighbour_sum, degree):
    """``W_hat_dot`` of eq. 31 for one AUH; ``W`` and ``neighbour_sum`` have shape ``(6, q)``.

    ``Gamma``, ``leakage`` (the paper's sigma) and ``gamma`` are per sub-network,
    shape ``(6,)``; ``degree`` is a scalar. ``z2`` is the signal that multiplies
    ``S(x)``: the paper's ``z2``, or with composite learning the DO's ``d_hat``.
    """
    # Gamma (S z2 - sigma W) - gamma (degree W - neighbour_sum), grouped by operand.
    rate = np.outer(Gamma * z2, S)
    rate -= (Gamma * leakage + gamma * degree)[:, None] * W
    if degree != 0.0:
        rate += gamma[:, None] * neighbour_sum
    return rate


class WeightEuler:
    """``W += h weight_rate(...)`` (explicit Euler of eq. 31), in place, as one matrix product.

    With ``keep = 1 - h (Gamma sigma + gamma degree)`` the step is
    ``W keep + (h Gamma z2) S' + h gamma neighbour_sum``, row by row; stacked:

        W_new = [diag(keep) | diag(h gamma) | h Gamma z2] @ [W; neighbour_sum; S']

    a ``(6, 13)`` coefficient matrix times a ``(13, q)`` stack, both buffers of this object, so the
    product is written straight into ``W``: one BLAS call where the grouped form took five numpy
    passes over the weights (13.8 -> 7.1 us at q = 200, issue 12). The coefficients change only
    with ``h`` and ``degree`` (:meth:`prepare`); with ``degree = 0`` the consensus rows are zeros.
    Equal to ``W + h weight_rate(...)`` up to rounding: the product sums each weight's three terms
    in BLAS's order (tests/test_core_speed.py: within 1e-14 relative, each weight).
    """

    def __init__(self, q: int):
        self.key = (math.nan, math.nan)  # (h, degree) of the coefficients
        self.coefficients = np.zeros((6, 13))
        self.stack = np.zeros((13, q))
        self.h_Gamma = [0.0] * 6

    def prepare(self, h: float, Gamma, leakage, gamma, degree: float) -> None:
        """The coefficients for step size ``h`` (s) and ``degree``; ``Gamma``, ``leakage`` (the paper's
        sigma) and ``gamma`` per sub-network, shape ``(6,)``. Nothing to do if neither changed."""
        if self.key == (h, degree):
            return
        self.key = (float(h), float(degree))
        self.coefficients[:, :6] = np.diag(1.0 - h * (Gamma * leakage + gamma * degree))
        if degree != 0.0:
            self.coefficients[:, 6:12] = np.diag(h * gamma)
        else:  # no neighbour sum comes: no term
            self.coefficients[:, 6:12] = self.stack[6:12] = 0.0
        self.h_Gamma = (h * Gamma).tolist()

    def __call__(self, W: np.ndarray, S: np.ndarray, z2, neighbour_sum) -> np.ndarray:
        """Step ``W`` (shape ``(6, q)``) in place; ``z2`` the 6 signals that multiply ``S(x)`` (the
        paper's ``z2``, or the DO's ``d_hat``), ``neighbour_sum`` ``sum_k a_ik W_hat_k`` (unused when
        the degree is 0)."""
        stack, coefficients = self.stack, self.coefficients
        stack[:6] = W
        if self.key[1] != 0.0:  # the degree
            stack[6:12] = neighbour_sum
        stack[12] = S
        coefficients[:, 12] = [a * z for a, z in zip(self.h_Gamma, z2)]
        return np.matmul(coefficients, stack, out=W)


class WindowAverage:
    """Running time average of ``W_hat`` over ``[t_a, t_b]`` (eq. 35).

    Each step ``[t, t + h]`` contributes the weight held over it (``W`` at ``t``, the
    explicit-Euler value) times its overlap with the window, so the result is the
    exact time average of the piecewise-constant weight history.
    """

    def __init__(self, t_a: float, t_b: float, shape: tuple[int, int]):
        self.t_a, self.t_b = t_a, t_b
        self.total = np.zeros(shape)
        self.covered = 0.0
        self._scratch = np.empty(shape)  # overlap * W, without a new array every step

    def add(self, t: float, h: float, W: np.ndarray) -> None:
        overlap = min(t + h, self.t_b) - max(t, self.t_a)
        if overlap > 0.0:
            self.total += np.multiply(W, overlap, out=self._scratch)
            self.covered += overlap

    def mean(self) -> np.ndarray:
        if self.covered <= 0.0:
            raise ExperienceError(f"learning window [{self.t_a}, {self.t_b}] s was never reached")
        return self.total / self.covered


@dataclass
class Experience:
    """Learned weights ``W_bar`` (shape ``(6, q)``) and what they were learned with."""

    W_bar: np.ndarray
    shape: NetworkShape
    window: tuple[float, float]
    source: str = ""

    def save(self, path: str | Path) -> Path:
        """Write the experience file atomically (JSON; floats round-trip exactly)."""
        document = {
            "format": EXPERIENCE_FORMAT,
            "version": EXPERIENCE_VERSION,
            "network": self.shape.as_dict(),
            "rows": "sub-network j = 1..6 (x, y, z, phi, theta, psi); columns: nodes k = 1..q",
            "window": list(self.window),
            "source": self.source,
            "W_bar": self.W_bar.tolist(),
        }
        return atomic_write_text(path, json.dumps(document, indent=1))

    @classmethod
    def load(cls, path: str | Path, expected: NetworkShape | None = None) -> "Experience":
        """Read an experience file; with ``expected``, refuse one whose network differs."""
        path = Path(path)
        try:
            document = json.loads(path.read_text())
        except OSError as err:
            raise ExperienceError(f"experience_file: cannot read {path}: {err.strerror}") from None
        except json.JSONDecodeError as err:
            raise ExperienceError(f"experience_file: {path} is not an experience file ({err})") from None
        if not isinstance(document, dict) or document.get("format") != EXPERIENCE_FORMAT:
            raise ExperienceError(f"experience_file: {path} is not an {EXPERIENCE_FORMAT!r} file")
        if document.get("version") != EXPERIENCE_VERSION:
            raise ExperienceError(f"experience_file: {path} has version {document.get('version')}, expected {EXPERIENCE_VERSION}")
        net = document.get("network", {})
        try:
            shape = NetworkShape(
                q=int(net["q"]),
                nn_input=str(net["nn_input"]),
                layout=str(net["centre_layout"]),
                centre_min=float(net["centre_min"]),
                centre_max=float(net["centre_max"]),
                width=float(net["width"]),
            )
            W_bar = np.array(document["W_bar"], dtype=float)
        except (KeyError, TypeError, ValueError) as err:
            raise ExperienceError(f"experience_file: {path} has a malformed header or weights ({err})") from None
        if W_bar.shape != (6, shape.q):
            raise ExperienceError(f"experience_file: {path}: W_bar has shape {W_bar.shape}, header says (6, {shape.q})")
        if not np.all(np.isfinite(W_bar)):
            raise ExperienceError(f"experience_file: {path}: W_bar contains non-finite values")
        if expected is not None:
            mine, theirs = expected.as_dict(), shape.as_dict()
            for key in mine:
                same = math.isclose(mine[key], theirs[key], rel_tol=0, abs_tol=1e-12) if isinstance(mine[key], float) else mine[key] == theirs[key]
                if not same:
                    raise ExperienceError(
                        f"experience_file: {path} was learned with {key} = {theirs[key]!r}, this controller "
                        f"has {key} = {mine[key]!r}; use a file learned with the same network or set {key} to match"
                    )
        return cls(W_bar, shape, tuple(document.get("window", (math.nan, math.nan))), str(document.get("source", "")))
