"""Formation controller of one AUH (paper sec. 3-4, docs/method.md sec. 3-5).

Per step, with ``y = eta`` measured and the leader's ``eta_d``, ``eta_d_dot``:

1. ``eta_r = eta_d + eta_star``, ``e1 = y - eta_r``; ``(beta, beta_dot)`` from the
   performance function; ``z1 = atanh(e1 / beta)``, ``Y = diag(chi)``, ``Theta``.
2. Virtual control (eq. 24): ``alpha = eta_r_dot + Y^-1 (-K1 z1 + Theta e1)``,
   ``z2 = x2_hat - alpha``.
3. ``F_hat = W' S(x)`` with ``W = W_hat`` (adaptive) or ``W_bar`` (experience).
4. ``d_hat`` from the disturbance observer (eq. 29/36) or, with the ESO baseline,
   ``x3_hat - F_hat``.
5. Control law (eq. 32/37): ``v = -K2 z2 - Y z1 + vt2 - F_hat - d_hat``,
   ``tau = J1^-1 v = M J^-1(y) v``. Since ``J1 tau = v`` exactly, the observers use ``v``.
6. Advance the observers, the ``alpha_dot`` observer (``alpha_substeps`` Euler
   sub-steps) and, in adaptive mode, the weights (eq. 31) by explicit Euler over ``h``.
7. Accumulate ``W_bar`` over ``[t_a, t_b]``; in ``learn_then_experience`` mode switch to
   experience at ``t_b``: no weight update (and no exchange) afterwards.

The output ``tau`` of a step is computed from the inputs sampled at the start of the
step and held over it (zero-order hold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import observers as obs
from .errors import ExperienceError, FunnelError, ParameterError
from .kinematics import body_rate
from .learning import Experience, WindowAverage, weight_rate
from .performance import ExponentialPerformance, FiniteTimePerformance, error_transform
from .rbf import NetworkShape, RBFNetwork
from .vehicles import vehicle

PERFORMANCE = ("ftppc", "ppc")
STATE_OBSERVERS = ("nnso", "eso")
LEARNING = ("adaptive", "learn_then_experience", "experience", "off")
LEARNING_SIGNALS = ("z2", "d_hat")

MODE_OFF, MODE_ADAPTIVE, MODE_EXPERIENCE = 0, 1, 2
MODE_NAMES = {MODE_OFF: "off", MODE_ADAPTIVE: "adaptive", MODE_EXPERIENCE: "experience"}

_six = lambda value: field(default_factory=lambda: np.full(6, value, dtype=float))  # noqa: E731


@dataclass
class ControllerParameters:
    """Parameters of :class:`FormationController` (paper sec. 5 values by default).

    Vectors are per DOF ``(x, y, z, phi, theta, psi)``; see docs/fmus/formation_controller.md
    for units. ``l``, ``Gamma``, ``leakage`` and ``gamma`` are not given by the paper;
    their defaults are documented in docs/deviations.md.
    """

    eta_star: np.ndarray = _six(0.0)
    M: np.ndarray = field(default_factory=lambda: vehicle().M)
    K1: np.ndarray = _six(5.0)
    K2: np.ndarray = _six(4.0)
    L1: np.ndarray = _six(15.0)
    L2: np.ndarray = _six(50.0)
    l: np.ndarray = _six(5.0)
    s1: float = 4.0
    s2: float = 4.0
    s3: float = 2.5
    alpha_substeps: int = 1
    performance: str = "ftppc"
    beta_0: np.ndarray = _six(5.0)
    beta_inf: np.ndarray = _six(0.03)
    k2: float = 0.8
    t_f: float = 20.0
    ppc_rate: float = 0.2
    ratio_limit: float = 0.999
    observer: str = "nnso"
    eso_bandwidth: float = 5.0
    network: NetworkShape = field(default_factory=NetworkShape)
    learning: str = "learn_then_experience"
    Gamma: np.ndarray = _six(0.01)
    leakage: np.ndarray = _six(1e-3)
    gamma: np.ndarray = _six(0.1)
    learning_signal: str = "z2"
    t_a: float = 20.0
    t_b: float = 20.0 + 20.0 * math.pi
    x2_hat0: np.ndarray = _six(0.0)

    def __post_init__(self):
        for name in VECTORS:
            setattr(self, name, np.array(getattr(self, name), dtype=float).reshape(6))
        self.M = np.array(self.M, dtype=float).reshape(6, 6)

    def validate(self) -> None:
        """Raise :class:`ParameterError` naming the first invalid parameter."""
        for name in VECTORS + ("M",):
            value = getattr(self, name)
            if not np.all(np.isfinite(value)):
                raise ParameterError(f"{name}: contains a non-finite value")
        for name in ("K1", "K2", "L1", "L2", "l", "Gamma"):
            _positive(name, getattr(self, name))
        for name in ("leakage", "gamma"):
            value = getattr(self, name)
            if np.any(value < 0.0):
                raise ParameterError(f"{name}[{int(np.argmin(value)) + 1}]: {value.min()} must be >= 0")
        bad = np.flatnonzero(self.l >= self.L1)
        if self.observer == "nnso" and bad.size:
            i = int(bad[0])
            raise ParameterError(
                f"l[{i + 1}]: {self.l[i]} must be below L1[{i + 1}] = {self.L1[i]}: the output-error loop "
                "s^3 + L1 s^2 + L2 s + l L2 is stable only for l < L1 (Routh; docs/method.md sec. 4)"
            )
        for name in ("s1", "s2"):
            if not getattr(self, name) > 0.0:
                raise ParameterError(f"{name}: {getattr(self, name)} must be positive (paper eq. 26)")
        if not self.s3 > 2.0:
            raise ParameterError(f"s3: {self.s3} must exceed 2 (paper eq. 26)")
        if self.alpha_substeps < 1:
            raise ParameterError(f"alpha_substeps: {self.alpha_substeps} must be >= 1")
        _choice("performance", self.performance, PERFORMANCE)
        _choice("observer", self.observer, STATE_OBSERVERS)
        _choice("learning", self.learning, LEARNING)
        _choice("learning_signal", self.learning_signal, LEARNING_SIGNALS)
        if not 0.0 < self.ratio_limit < 1.0:
            raise ParameterError(f"ratio_limit: {self.ratio_limit} must lie in (0, 1)")
        if not self.eso_bandwidth > 0.0:
            raise ParameterError(f"eso_bandwidth: {self.eso_bandwidth} 1/s must be positive")
        if not self.t_b > self.t_a >= 0.0:
            raise ParameterError(f"t_a, t_b: the learning window [{self.t_a}, {self.t_b}] s needs 0 <= t_a < t_b")
        self.network.validate()
        M = self.M
        if not np.allclose(M, M.T, rtol=1e-9, atol=1e-9 * np.abs(M).max()):
            raise ParameterError("M: the nominal inertia matrix must be symmetric")
        if np.linalg.eigvalsh(M)[0] <= 0.0:
            raise ParameterError("M: the nominal inertia matrix must be positive definite")
        self.performance_function()  # checks beta_0, beta_inf, k2, t_f / ppc_rate

    def performance_function(self):
        if self.performance == "ftppc":
            return FiniteTimePerformance(self.beta_0, self.beta_inf, self.k2, self.t_f)
        return ExponentialPerformance(self.beta_0, self.beta_inf, self.ppc_rate)


_POSE = ("m", "m", "m", "rad", "rad", "rad")
_VEL = ("m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s")

#: Unit(s) and description of each :class:`ControllerParameters` field, for the FMU and docs.
PARAMETER_INFO: dict[str, tuple] = {
    "eta_star": (_POSE, "formation offset eta_i* of this AUH from the leader (paper eq. 4)"),
    "M": (None, "controller's nominal inertia matrix M = M_RB + M_A (kg, kg m, kg m^2)"),
    "K1": ("1/s", "virtual-control gain K1 (eq. 24)"),
    "K2": ("1/s", "control gain K2 (eq. 32)"),
    "L1": ("1/s", "state-observer gain L1 (eq. 17)"),
    "L2": ("1/s2", "state-observer gain L2 (eq. 17)"),
    "l": ("1/s", "disturbance-observer gain l, p(z2) = l z2 (eq. 29); must be < L1"),
    "s1": (None, "alpha_dot observer gain varsigma_1 (eq. 26)"),
    "s2": (None, "alpha_dot observer gain varsigma_2 (eq. 26)"),
    "s3": (None, "alpha_dot observer exponent varsigma_3 > 2 (eq. 26)"),
    "alpha_substeps": (None, "explicit-Euler sub-steps of the alpha_dot observer per step"),
    "performance": (None, "performance function: ftppc (finite-time, eq. 7) | ppc (exponential)"),
    "beta_0": (_POSE, "funnel width at t = 0 (the paper's rho_0)"),
    "beta_inf": (_POSE, "final funnel width (the paper's rho_inf)"),
    "k2": ("1", "FTPF exponent, 0 < k2 < 1"),
    "t_f": ("s", "FTPF convergence time"),
    "ppc_rate": ("1/s", "decay rate l of the exponential PPC baseline"),
    "ratio_limit": ("1", "|e1/beta| is saturated here (< 1) when the error leaves the funnel"),
    "observer": (None, "state observer: nnso (NN-based, eq. 17) | eso (linear ESO baseline)"),
    "eso_bandwidth": ("1/s", "ESO bandwidth w0 (gains 3 w0, 3 w0^2, w0^3)"),
    "learning": (None, "adaptive | learn_then_experience | experience | off"),
    "Gamma": (None, "adaptation gain Gamma of each sub-network (eq. 31)"),
    "leakage": (None, "sigma-modification gain of each sub-network (the paper's sigma in eq. 31)"),
    "gamma": (None, "consensus gain gamma of each sub-network (eq. 31)"),
    "learning_signal": (None, "what drives S(x) in the weight law: z2 (paper eq. 31) | d_hat (the DO's estimate of "
                              "the remaining lumped uncertainty: composite learning, docs/deviations.md D22)"),
    "t_a": ("s", "start of the learning window (eq. 35)"),
    "t_b": ("s", "end of the learning window; switch to experience (eq. 35)"),
    "x2_hat0": (_VEL, "initial velocity estimate x2_hat(0), earth frame"),
}

VECTORS = ("eta_star", "K1", "K2", "L1", "L2", "l", "beta_0", "beta_inf", "Gamma", "leakage", "gamma", "x2_hat0")


def _positive(name: str, value: np.ndarray) -> None:
    if np.any(~(value > 0.0)):
        i = int(np.flatnonzero(~(value > 0.0))[0])
        raise ParameterError(f"{name}[{i + 1}]: {value[i]} must be positive")


def _choice(name: str, value: str, options) -> None:
    if value not in options:
        raise ParameterError(f"{name}: {value!r} is not one of {', '.join(options)}")


class FormationController:
    """The paper's controller for one AUH (see the module docstring for the step).

    Parameters
    ----------
    params : ControllerParameters
        Validated on construction.
    experience : Experience, optional
        Learned weights; required for ``learning = "experience"``, and checked
        against ``params.network``.
    """

    def __init__(self, params: ControllerParameters, experience: Experience | None = None):
        params.validate()
        p = self.params = params
        self.performance = p.performance_function()
        self.network = RBFNetwork(p.network)
        q = p.network.q
        self.M = p.M
        self.M_inv = np.linalg.inv(p.M)
        self.W_hat = np.zeros((6, q))
        self.W_bar = np.zeros((6, q))
        if p.learning == "experience":
            if experience is None:
                raise ExperienceError("experience_file: learning = 'experience' needs an experience file")
        if experience is not None:
            if experience.shape != p.network:
                raise ExperienceError(f"experience_file: learned with {experience.shape}, controller has {p.network}")
            self.W_bar = np.array(experience.W_bar, dtype=float)
        self.window = WindowAverage(p.t_a, p.t_b, (6, q))
        self.mode = {"off": MODE_OFF, "experience": MODE_EXPERIENCE}.get(p.learning, MODE_ADAPTIVE)
        self.switch_time = math.nan
        self.x1_hat = np.zeros(6)
        self.x2_hat = p.x2_hat0.copy()
        self.x3_hat = np.zeros(6)
        self.vt1 = np.zeros(6)
        self.vt2 = np.zeros(6)
        self.xi = np.zeros(6)
        self.violations = 0
        # diagnostics of the last evaluation
        self.e1 = np.zeros(6)
        self.z1 = np.zeros(6)
        self.z2 = np.zeros(6)
        self.beta = np.zeros(6)
        self.d_hat = np.zeros(6)
        self.F_hat = np.zeros(6)
        self.tau = np.zeros(6)
        self.violated = np.zeros(6, dtype=bool)
        self._S = np.zeros(q)
        self._v = np.zeros(6)
        self._alpha = np.zeros(6)

    @property
    def weights(self) -> np.ndarray:
        """The weights in use: ``W_hat`` while adapting, ``W_bar`` with experience."""
        return self.W_bar if self.mode == MODE_EXPERIENCE else self.W_hat

    def initialize(self, t0: float, y, eta_d, eta_d_dot) -> np.ndarray:
        """Set the observers from the first measurement and return ``tau(t0)``.

        Raises :class:`FunnelError` if the initial error is not strictly inside the funnel.
        """
        y = np.asarray(y, dtype=float)
        self.x1_hat = y.copy()
        self.x2_hat = self.params.x2_hat0.copy()
        beta, _ = self.performance(t0)
        e1 = y - (np.asarray(eta_d, float) + self.params.eta_star)
        outside = np.flatnonzero(~(np.abs(e1) < beta))
        if outside.size:
            j = int(outside[0])
            raise FunnelError(
                f"eta, eta_d, eta_star: initial error e1[{j + 1}] = {e1[j]:.6g} is not strictly inside the "
                f"funnel |e1| < beta_0[{j + 1}] = {beta[j]:.6g}; start the vehicle closer to its slot or raise beta_0"
            )
        self._evaluate(t0, y, eta_d, eta_d_dot)
        self.vt1 = self._alpha.copy()
        self.vt2[:] = 0.0
        self.xi = -self.params.l * self.z2  # so that d_hat(t0) = 0
        return self._evaluate(t0, y, eta_d, eta_d_dot)

    def _evaluate(self, t, y, eta_d, eta_d_dot) -> np.ndarray:
        """Steps 1-5: the control law at ``t`` from the current states and inputs."""
        p = self.params
        beta, beta_dot = self.performance(t)
        e1 = y - (eta_d + p.eta_star)
        tr = error_transform(e1, beta, beta_dot, p.ratio_limit)
        alpha = eta_d_dot + (-p.K1 * tr.z1 + tr.theta * tr.e1) / tr.chi
        z2 = self.x2_hat - alpha
        if self.mode == MODE_OFF:
            F_hat = np.zeros(6)
        else:
            self._S = self.network.basis(self.network.select_input(y, self.x2_hat, eta_d_dot))
            F_hat = self.weights @ self._S
        if p.observer == "nnso":
            d_hat = obs.do_output(self.xi, z2, p.l)
        else:
            d_hat = self.x3_hat - F_hat
        v = -p.K2 * z2 - tr.chi * tr.z1 + self.vt2 - F_hat - d_hat
        self.tau = self.M @ np.array(body_rate(y, v))  # tau = J1^-1 v = M J^-1 v
        self.e1, self.z1, self.z2, self.beta = e1, tr.z1, z2, beta
        self.d_hat, self.F_hat, self.violated = d_hat, F_hat, tr.violated
        self._v, self._alpha = v, alpha
        return self.tau

    def step(self, t: float, h: float, y, eta_d, eta_d_dot, neighbour_sum=None, degree: float = 0.0) -> np.ndarray:
        """Compute ``tau(t)`` from the inputs at ``t``, then advance every state to ``t + h``."""
        p = self.params
        tau = self._evaluate(t, y, eta_d, eta_d_dot)
        if not np.all(np.isfinite(tau)):  # before any state moves: the step is not taken
            raise FloatingPointError(f"tau is not finite at t = {t:.6g} s (inputs eta = {y}, eta_d = {eta_d})")
        if self.violated.any():
            self.violations += 1
        v, z2, F_hat, d_hat = self._v, self.z2, self.F_hat, self.d_hat
        if p.observer == "nnso":
            dx1, dx2 = obs.nnso_rhs(self.x1_hat, self.x2_hat, y, v, d_hat, F_hat, p.L1, p.L2)
            self.xi = self.xi + h * obs.do_rhs(self.xi, v, self.vt2, F_hat, z2, p.l)
        else:
            dx1, dx2, dx3 = obs.eso_rhs(self.x1_hat, self.x2_hat, self.x3_hat, y, v, p.eso_bandwidth)
            self.x3_hat = self.x3_hat + h * dx3
        self.x1_hat = self.x1_hat + h * dx1
        self.x2_hat = self.x2_hat + h * dx2
        dt = h / p.alpha_substeps
        vt1, vt2 = self.vt1, self.vt2
        for _ in range(p.alpha_substeps):
            d1, d2 = obs.alpha_observer_rhs(vt1, vt2, self._alpha, p.s1, p.s2, p.s3)
            vt1, vt2 = vt1 + dt * d1, vt2 + dt * d2
        self.vt1, self.vt2 = vt1, vt2
        if self.mode == MODE_ADAPTIVE:
            if p.learning == "learn_then_experience":
                self.window.add(t, h, self.W_hat)
            signal = z2 if p.learning_signal == "z2" else d_hat
            self.W_hat += h * weight_rate(self.W_hat, self._S, signal, p.Gamma, p.leakage, p.gamma, neighbour_sum, degree)
            if p.learning == "learn_then_experience" and t + h >= p.t_b - 1e-9 * h:
                self.W_bar = self.window.mean()
                self.mode = MODE_EXPERIENCE
                self.switch_time = t + h
        return tau

    def experience(self, source: str = "") -> Experience:
        """The learned ``W_bar`` with its network shape and window."""
        return Experience(self.W_bar.copy(), self.params.network, (self.params.t_a, self.params.t_b), source)


def controller_from_parameters(p) -> tuple[ControllerParameters, str]:
    """``(parameters, experience_file)`` from the controller FMU's parameters grouped by name.

    ``p`` holds every :class:`ControllerParameters` field except ``network``, the network
    shape (``q``, ``nn_input``, ``centre_layout``, ``centre_min``, ``centre_max``,
    ``width``) and ``experience_file`` ('' for none).
    """
    from dataclasses import fields

    values = {f.name: p[f.name] for f in fields(ControllerParameters) if f.name != "network"}
    values["M"] = np.asarray(values["M"], dtype=float).reshape(6, 6)
    for name in ("alpha_substeps",):
        values[name] = int(values[name])
    values["network"] = NetworkShape(int(p["q"]), str(p["nn_input"]), str(p["centre_layout"]),
                                     float(p["centre_min"]), float(p["centre_max"]), float(p["width"]))
    return ControllerParameters(**values), str(p.get("experience_file", ""))
