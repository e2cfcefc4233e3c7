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


def weight_euler_factors(h, Gamma, leakage, gamma, degree):
    """``(keep, h gamma)`` of :func:`weight_step`, columns of shape ``(6, 1)``: they change only with ``degree``."""
    return (1.0 - h * (Gamma * leakage + gamma * degree))[:, None], (h * gamma)[:, None]


def weight_step(W, h, S, z2, h_Gamma, factors, neighbour_sum, degree, scratch):
    """``W += h weight_rate(...)`` in place (explicit Euler of eq. 31), regrouped by operand.

    ``W (1 - h (Gamma sigma + gamma degree)) + (h Gamma z2) S' + h gamma neighbour_sum`` with
    ``factors = weight_euler_factors(h, Gamma, leakage, gamma, degree)`` and ``h_Gamma = h Gamma``
    (6 floats; ``z2`` 6 floats too): three passes over the ``(6, q)`` weights instead of seven,
    into the preallocated ``scratch`` (same shape). Equal to ``W + h weight_rate(...)`` up to
    rounding (tests/test_core_speed.py).
    """
    keep, h_gamma = factors
    W *= keep
    # np.outer's own arithmetic (a column times a row) without its Python wrapper
    W += np.multiply(np.array([a * z for a, z in zip(h_Gamma, z2)])[:, None], S, out=scratch)
    if degree != 0.0:
        W += np.multiply(h_gamma, neighbour_sum, out=scratch)
    return W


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
