"""Gaussian RBF network of the controller (paper sec. 2.3, eq. 5-6).

Six sub-networks of identical shape (one per DOF) share the regressor
``S_k(x) = exp(-|x - mu_k|^2 / width^2)``, ``k = 1..q``; sub-network ``j`` outputs
``W_j' S(x)``, so ``F_hat = W S(x)`` with ``W`` of shape ``(6, q)``.

Centre layouts:

* ``diagonal`` (the paper's "200 nodes with the centres evenly spaced on [-4, 4]"):
  ``mu_k = c_k (1, .., 1)`` with ``c = linspace(centre_min, centre_max, q)``. A lattice of
  200 points in 6 or 12 dimensions is impossible, so this is the reading of the paper
  (docs/method.md sec. 4); it resolves only the mean of the input's components.
* ``lattice``: a regular grid of ``n`` points per axis over ``[centre_min, centre_max]`` in
  each of the selected input components (``q = n^d``), the lattice of Lemma 2.

Inputs (``nn_input``): ``x2_hat`` (estimated earth-frame velocity, paper sec. 5),
``x`` (``[x1, x2_hat]``, paper sec. 2.3), ``nu_hat`` (estimated body velocity
``J^-1 x2_hat``), their ``_planar`` variants (components x, y and yaw rate) and
``x2_hat_xy`` (the horizontal earth-frame velocity only: the components that vary along a
horizontal orbit, so a 2-D lattice resolves where on the orbit the vehicle is), and
``eta_r_dot`` / ``eta_r_dot_xy``, the reference velocity (exogenous, so the learned map
does not feed back through the state observer; docs/deviations.md D23).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .kinematics import body_rate

#: Network inputs: the source vector and the components taken from it (None = all).
INPUT_COMPONENTS = {
    "x2_hat": ("x2_hat", None),
    "x": ("x", None),
    "nu_hat": ("nu_hat", None),
    "x2_hat_planar": ("x2_hat", [0, 1, 5]),
    "nu_hat_planar": ("nu_hat", [0, 1, 5]),
    "x2_hat_xy": ("x2_hat", [0, 1]),
    "eta_r_dot": ("eta_r_dot", None),
    "eta_r_dot_xy": ("eta_r_dot", [0, 1]),
}
INPUTS = tuple(INPUT_COMPONENTS)
LAYOUTS = ("diagonal", "lattice")


#: FMU parameters of the network shape: default, unit, description (``q`` is fixed at build).
NETWORK_INFO = {
    "nn_input": ("x2_hat", None, "network input: " + " | ".join(INPUTS)),
    "centre_layout": ("diagonal", None, "centres: diagonal (paper, mu_k = c_k 1) | lattice (grid over the input)"),
    "centre_min": (-4.0, None, "lowest centre coordinate (units of the input)"),
    "centre_max": (4.0, None, "highest centre coordinate (units of the input)"),
    "width": (6.0, None, "Gaussian width of every node (units of the input)"),
}


@dataclass(frozen=True)
class NetworkShape:
    """Everything that fixes what a weight means; stored in experience files."""

    q: int = 200
    nn_input: str = "x2_hat"
    layout: str = "diagonal"
    centre_min: float = -4.0
    centre_max: float = 4.0
    width: float = 6.0

    def validate(self) -> None:
        if self.nn_input not in INPUTS:
            raise ParameterError(f"nn_input: {self.nn_input!r} is not one of {', '.join(INPUTS)}")
        if self.layout not in LAYOUTS:
            raise ParameterError(f"centre_layout: {self.layout!r} is not one of {', '.join(LAYOUTS)}")
        if self.q < 1:
            raise ParameterError(f"q: {self.q} nodes must be >= 1")
        if not self.width > 0.0:
            raise ParameterError(f"width: {self.width} must be positive")
        if not self.centre_max > self.centre_min:
            raise ParameterError(f"centre_max: {self.centre_max} must exceed centre_min = {self.centre_min}")
        if self.layout == "lattice":
            n = round(self.q ** (1.0 / self.input_size))
            if n**self.input_size != self.q or n < 2:
                raise ParameterError(
                    f"q: a lattice over the {self.input_size} components of {self.nn_input} needs "
                    f"q = n^{self.input_size} with n >= 2, got q = {self.q}"
                )

    @property
    def input_size(self) -> int:
        source, components = INPUT_COMPONENTS[self.nn_input]
        return len(components) if components is not None else (12 if source == "x" else 6)

    def centres(self) -> np.ndarray:
        """Centre matrix of shape ``(q, input_size)``."""
        d = self.input_size
        if self.layout == "diagonal":
            c = np.linspace(self.centre_min, self.centre_max, self.q)
            return np.repeat(c[:, None], d, axis=1)
        n = round(self.q ** (1.0 / d))
        axis = np.linspace(self.centre_min, self.centre_max, n)
        grid = np.meshgrid(*([axis] * d), indexing="ij")
        return np.column_stack([g.ravel() for g in grid])

    def as_dict(self) -> dict:
        return {
            "q": self.q,
            "nn_input": self.nn_input,
            "centre_layout": self.layout,
            "centre_min": self.centre_min,
            "centre_max": self.centre_max,
            "width": self.width,
        }


class RBFNetwork:
    """Regressor ``S(x)`` of a :class:`NetworkShape`."""

    def __init__(self, shape: NetworkShape):
        shape.validate()
        self.shape = shape
        self.centres = shape.centres()
        self._inv_w2 = 1.0 / shape.width**2
        # For the diagonal layout |x - c_k 1|^2 = |x|^2 - 2 c_k sum(x) + d c_k^2: O(q), not O(q d).
        self._c = self.centres[:, 0].copy() if shape.layout == "diagonal" else None
        self._d_c2 = shape.input_size * self._c**2 if self._c is not None else None
        self._r2 = np.empty(shape.q)  # scratch of basis()

    def select_input(self, x1: np.ndarray, x2_hat: np.ndarray, eta_r_dot: np.ndarray) -> np.ndarray:
        """The network input named by the shape's ``nn_input``.

        ``x1`` is the measured pose, ``x2_hat`` the estimated velocity and ``eta_r_dot``
        the reference velocity (exogenous: an input of the network that does not feed
        back through the observer); arrays or lists of floats (a whole source is returned
        as given, :meth:`basis` takes both).
        """
        source, components = INPUT_COMPONENTS[self.shape.nn_input]
        if source == "nu_hat":
            x = np.array(body_rate(x1, x2_hat))
        elif source == "x":
            x = np.concatenate([x1, x2_hat])
        elif source == "eta_r_dot":
            x = eta_r_dot
        else:
            x = x2_hat
        return x if components is None else np.asarray(x)[components]

    def basis(self, x: np.ndarray) -> np.ndarray:
        """``S(x)``, shape ``(q,)``."""
        if self._c is not None:
            # |x|^2 and sum(x) as plain float sums (numpy's per-call cost dominates on 6
            # elements), then in place: exp(-(|x|^2 - 2 c_k sum(x) + d c_k^2) / width^2)
            xs = x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]
            r2 = np.multiply(self._c, 2.0 * sum(xs), out=self._r2)
            np.subtract(sum([v * v for v in xs]), r2, out=r2)
            r2 += self._d_c2
        else:
            diff = self.centres - x
            r2 = np.einsum("ij,ij->i", diff, diff)
        r2 *= -self._inv_w2
        return np.exp(r2)
