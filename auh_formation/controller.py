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

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from . import observers as obs
from .codegen import assignments, compile_function, compiled_for, matrix_vector, render, returned
from .errors import ExperienceError, FunnelError, ParameterError
from .kinematics import body_rate
from .learning import Experience, WeightEuler, WindowAverage
from .performance import ExponentialPerformance, FiniteTimePerformance, first_outside, transform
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


def _floats(values) -> list[float]:
    """A 6-vector (array, list or tuple) as a sequence of Python floats."""
    return values.tolist() if isinstance(values, np.ndarray) else [float(v) for v in values]


@functools.lru_cache(maxsize=8)
def _sig_exponents(s3: float) -> np.ndarray:
    """The exponents ``1 - 1/s3`` (6 times) and ``1 - 2/s3`` (6 times) of eq. 26's two ``sig`` powers."""
    out = np.array([1.0 - 1.0 / s3] * 6 + [1.0 - 2.0 / s3] * 6)
    out.flags.writeable = False
    return out


def _alpha_observer_kernels(n: int, s1: float, s2: float):
    """:data:`~auh_formation.observers.ALPHA_OBSERVER` (eq. 26) on lists of ``n`` floats, its gains as literals.

    Two compiled halves around one numpy call for the two ``sig`` powers of all DOFs (numpy's
    SIMD ``pow`` may differ from ``math``'s in the last bit, and this observer's ``|m|^(1 - 2/s3)``
    amplifies such differences): ``split(vt1, alpha) -> (m, |m| twice)`` and
    ``euler(dt, vt1, vt2, m, powers) -> (vt1, vt2)`` one explicit-Euler step later.
    """
    split = [f"m{j} = vt1[{j}] - alpha[{j}]" for j in range(n)]
    absolutes = ", ".join(f"abs(m{j})" for j in range(n))
    split.append("return [" + ", ".join(f"m{j}" for j in range(n)) + f"], [{absolutes}, {absolutes}]")
    euler = []
    for j in range(n):
        names = {"s1": s1, "s2": s2, "vt2": f"vt2[{j}]", "m": f"m[{j}]", "p1": f"powers[{j}]", "p2": f"powers[{n + j}]"}
        euler += [f"a{j} = vt1[{j}] + dt * ({render(obs.ALPHA_OBSERVER[0], names)})",
                  f"b{j} = vt2[{j}] + dt * ({render(obs.ALPHA_OBSERVER[1], names)})"]
    euler.append(returned(("a", "b"), n))
    return (compile_function("alpha_split", "vt1, alpha", split, {}),
            compile_function("alpha_euler", "dt, vt1, vt2, m, powers", euler, {"copysign": math.copysign}))


#: the control law per DOF (steps 2-5), in order: eq. 24, the virtual-control error, the disturbance
#: estimate (eq. 29 with the DO; the ESO's ``x3_hat - F_hat`` otherwise) and eq. 32/37
LAW = (
    ("alpha", "eta_r_dot + (-K1 * z1 + theta * e1_used) / chi"),
    ("z2", "x2_hat - alpha"),
    ("d_hat", None),  # obs.DO_OUTPUT or ESO_ESTIMATE
    ("v", "-K2 * z2 - chi * z1 + vt2 - F_hat - d_hat"),
)
ESO_ESTIMATE = "x3_hat - F_hat"


def _law_kernel(dof, nnso: bool):
    """Steps 2-5 for every DOF, compiled with the gains of ``dof`` (rows ``(eta_star, K1, K2, L1, L2, l)``)
    as literals: ``law(z1, chi, theta, e1_used, eta_r_dot, x2_hat, vt2, estimate, F_hat) -> (z2, d_hat, v, alpha)``."""
    steps = [(name, expression or (obs.DO_OUTPUT if nnso else ESO_ESTIMATE)) for name, expression in LAW]
    body = []
    for j, (_, K1, K2, _, _, l) in enumerate(dof):
        names = {"K1": K1, "K2": K2, "l": l, "xi": f"estimate[{j}]", "x3_hat": f"estimate[{j}]"}
        names.update({n: f"{n}[{j}]" for n in ("z1", "chi", "theta", "e1_used", "eta_r_dot", "x2_hat", "vt2", "F_hat")})
        body += assignments(steps, names, j)
    body.append(returned(("z2", "d_hat", "v", "alpha"), len(dof), "()"))
    return compile_function("control_law", "z1, chi, theta, e1_used, eta_r_dot, x2_hat, vt2, estimate, F_hat", body, {})


def _observer_kernel(dof, nnso: bool, w0: float):
    """Step 6's explicit Euler step of the state observer and the DO (or the ESO) for every DOF, compiled
    with the gains as literals: ``advance(h, x1, x2, estimate, y, v, d_hat, F_hat, vt2, z2)`` returns the
    new ``(x1_hat, x2_hat, xi or x3_hat)``."""
    body = []
    for j, (_, _, _, L1, L2, l) in enumerate(dof):
        names = {"L1": L1, "L2": L2, "l": l, "w0": w0, "x1_hat": f"x1[{j}]", "x2_hat": f"x2[{j}]",
                 "xi": f"estimate[{j}]", "x3_hat": f"estimate[{j}]"}
        names.update({n: f"{n}[{j}]" for n in ("y", "v", "d_hat", "F_hat", "vt2", "z2")})
        rates = (*obs.NNSO, obs.DO_RHS) if nnso else obs.ESO
        for state, old, rate in zip(("x1n", "x2n", "en"), ("x1_hat", "x2_hat", "xi" if nnso else "x3_hat"), rates):
            body.append(f"{state}{j} = {names[old]} + h * ({render(rate, names)})")
    body.append(returned(("x1n", "x2n", "en"), len(dof)))
    return compile_function("advance_observers", "h, x1, x2, estimate, y, v, d_hat, F_hat, vt2, z2", body, {})


def _controller_kernels(spec):
    """``(control law, observers' step, alpha_dot observer halves, tau = M x)`` compiled from a
    controller's spec ``(gains per DOF, observer, eso_bandwidth, s1, s2, M)``."""
    dof, observer, w0, s1, s2, M = spec
    nnso = observer == "nnso"
    return (_law_kernel(dof, nnso), _observer_kernel(dof, nnso, w0), _alpha_observer_kernels(len(dof), s1, s2),
            matrix_vector(M))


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
        # The 6-vector maths runs per DOF on plain floats (issue 12: numpy's per-call cost
        # dominates on 6 elements); the (6, q) weight maths stays in numpy, in preallocated
        # buffers. The states and diagnostics are lists; the properties below give arrays.
        self._dof = list(zip(*(getattr(p, name).tolist() for name in ("eta_star", "K1", "K2", "L1", "L2", "l"))))
        # what the per-DOF law, the observers and tau = M x are compiled from, and only from (D56, D57):
        # the parameters are read when the controller is built, as the gains in _dof always were
        # (rows copied: the FMU state restores an object met twice from the receiving instance)
        self._spec = (tuple(tuple(float(g) for g in row) for row in self._dof), p.observer, p.eso_bandwidth,
                      p.s1, p.s2, tuple(map(tuple, self.M.tolist())))
        self._x1, self._x2, self._x3 = [0.0] * 6, p.x2_hat0.tolist(), [0.0] * 6
        self._vt1, self._vt2, self._xi = [0.0] * 6, [0.0] * 6, [0.0] * 6
        self.violations = 0
        self._e1 = self._z1 = self._z2 = self._beta = self._d_hat = self._F_hat = [0.0] * 6
        self._violated = [False] * 6
        self.funnel_violated = False  # any DOF of the last evaluation outside the funnel
        self.tau = np.zeros(6)
        self._S = np.zeros(q)
        self._v = self._alpha = self._y = [0.0] * 6
        # eq. 31's Euler step, its coefficients set per (h, degree) at the first step (built here: an FMU
        # state taken before the first step must restore into a controller that has stepped, and back)
        self._weight_euler = WeightEuler(q)

    # -- states and diagnostics as arrays ---------------------------------------------
    x1_hat = property(lambda self: np.array(self._x1), lambda self, v: setattr(self, "_x1", _floats(v)))
    x2_hat = property(lambda self: np.array(self._x2), lambda self, v: setattr(self, "_x2", _floats(v)))
    x3_hat = property(lambda self: np.array(self._x3), lambda self, v: setattr(self, "_x3", _floats(v)))
    vt1 = property(lambda self: np.array(self._vt1), lambda self, v: setattr(self, "_vt1", _floats(v)))
    vt2 = property(lambda self: np.array(self._vt2), lambda self, v: setattr(self, "_vt2", _floats(v)))
    xi = property(lambda self: np.array(self._xi), lambda self, v: setattr(self, "_xi", _floats(v)))
    e1 = property(lambda self: np.array(self._e1), doc="tracking error of the last evaluation (m, rad)")
    z1 = property(lambda self: np.array(self._z1), doc="transformed error atanh(e1 / beta)")
    z2 = property(lambda self: np.array(self._z2), doc="virtual-control error x2_hat - alpha")
    beta = property(lambda self: np.array(self._beta), doc="funnel width (m, rad)")
    d_hat = property(lambda self: np.array(self._d_hat), doc="disturbance estimate")
    F_hat = property(lambda self: np.array(self._F_hat), doc="NN estimate W' S(x)")
    violated = property(lambda self: np.array(self._violated, dtype=bool), doc="|e1| >= beta, per DOF")

    def diagnostics(self) -> list[float]:
        """``e1, z1, z2, beta``, the current ``x2_hat``, then ``d_hat, F_hat``, of the last evaluation,
        one after the other (42 floats): what the FMU's diagnostic outputs hold."""
        return [*self._e1, *self._z1, *self._z2, *self._beta, *self._x2, *self._d_hat, *self._F_hat]

    @property
    def weights(self) -> np.ndarray:
        """The weights in use: ``W_hat`` while adapting, ``W_bar`` with experience."""
        return self.W_bar if self.mode == MODE_EXPERIENCE else self.W_hat

    def initialize(self, t0: float, y, eta_d, eta_d_dot) -> np.ndarray:
        """Set the observers from the first measurement and return ``tau(t0)``.

        Raises :class:`FunnelError` if the initial error is not strictly inside the funnel.
        """
        y = np.asarray(y, dtype=float)
        self._x1 = y.tolist()
        self._x2 = self.params.x2_hat0.tolist()
        beta, _ = self.performance(t0)
        e1 = y - (np.asarray(eta_d, float) + self.params.eta_star)
        j = first_outside(e1, beta)
        if j is not None:
            raise FunnelError(
                f"eta, eta_d, eta_star: initial error e1[{j + 1}] = {e1[j]:.6g} is not strictly inside the "
                f"funnel |e1| < beta_0[{j + 1}] = {beta[j]:.6g}; start the vehicle closer to its slot or raise beta_0"
            )
        self._evaluate(t0, y, eta_d, eta_d_dot)
        self._vt1 = list(self._alpha)
        self._vt2 = [0.0] * 6
        self._xi = [-d[5] * z2 for d, z2 in zip(self._dof, self._z2)]  # so that d_hat(t0) = 0
        return self._evaluate(t0, y, eta_d, eta_d_dot)

    def _evaluate(self, t, y, eta_d, eta_d_dot) -> np.ndarray:
        """Steps 1-5: the control law at ``t`` from the current states and inputs."""
        p = self.params
        if self.mode == MODE_OFF:
            F_hat = [0.0] * 6
        else:
            x = self.network.select_input(y, self._x2, eta_d_dot)
            self._S = self.network.basis(x)
            F_hat = (self.weights @ self._S).tolist()
        y, eta_d, eta_d_dot = _floats(y), _floats(eta_d), _floats(eta_d_dot)
        beta, beta_dot = self.performance.at(t)
        spec, x2_hat, vt2 = self._spec, self._x2, self._vt2
        law, _, _, M_times = compiled_for(spec, _controller_kernels)
        estimate = self._xi if spec[1] == "nnso" else self._x3  # DO state xi (eq. 29) or ESO state x3_hat
        e1s = [yj - (dj + d[0]) for yj, dj, d in zip(y, eta_d, spec[0])]
        z1s, chis, thetas, e1_used, violated = transform(e1s, beta, beta_dot, p.ratio_limit)
        # eta_r_dot = eta_d_dot: the formation offset eta_star is constant
        z2s, d_hats, vs, alphas = law(z1s, chis, thetas, e1_used, eta_d_dot, x2_hat, vt2, estimate, F_hat)
        self.tau = np.array(M_times(body_rate(y, vs)))  # tau = J1^-1 v = M J^-1 v
        self._e1, self._z1, self._z2, self._beta = e1s, z1s, z2s, beta
        self._d_hat, self._F_hat, self._violated = d_hats, F_hat, violated
        self.funnel_violated = True in violated
        self._v, self._alpha, self._y = vs, alphas, y
        return self.tau

    def step(self, t: float, h: float, y, eta_d, eta_d_dot, neighbour_sum=None, degree: float = 0.0) -> np.ndarray:
        """Compute ``tau(t)`` from the inputs at ``t``, then advance every state to ``t + h``."""
        p = self.params
        tau = self._evaluate(t, y, eta_d, eta_d_dot)
        if not all(map(math.isfinite, tau.tolist())):  # before any state moves: the step is not taken
            raise FloatingPointError(f"tau is not finite at t = {t:.6g} s (inputs eta = {y}, eta_d = {eta_d})")
        if self.funnel_violated:
            self.violations += 1
        self._advance_observers(h, self._y)  # the measurement as floats, from _evaluate
        if self.mode == MODE_ADAPTIVE:
            if p.learning == "learn_then_experience":
                self.window.add(t, h, self.W_hat)
            self._update_weights(h, self._z2 if p.learning_signal == "z2" else self._d_hat, neighbour_sum, degree)
            if p.learning == "learn_then_experience" and t + h >= p.t_b - 1e-9 * h:
                self.W_bar = self.window.mean()
                self.mode = MODE_EXPERIENCE
                self.switch_time = t + h
        return tau

    def _advance_observers(self, h: float, y: list[float]) -> None:
        """Step 6: explicit Euler over ``h`` of the state, disturbance and ``alpha_dot`` observers."""
        p, spec = self.params, self._spec
        _, advance, (split, euler), _ = compiled_for(spec, _controller_kernels)
        nnso, vt2, alpha = spec[1] == "nnso", self._vt2, self._alpha
        self._x1, self._x2, estimates = advance(h, self._x1, self._x2, self._xi if nnso else self._x3, y, self._v,
                                                self._d_hat, self._F_hat, vt2, self._z2)
        if nnso:
            self._xi = estimates
        else:
            self._x3 = estimates
        exponents, dt, vt1 = _sig_exponents(p.s3), h / p.alpha_substeps, self._vt1
        for _ in range(p.alpha_substeps):
            m, am = split(vt1, alpha)
            vt1, vt2 = euler(dt, vt1, vt2, m, np.power(am, exponents).tolist())
        self._vt1, self._vt2 = vt1, vt2

    def _update_weights(self, h: float, signal: list[float], neighbour_sum, degree: float) -> None:
        """``W_hat += h W_hat_dot`` (eq. 31), in place (:class:`~auh_formation.learning.WeightEuler`)."""
        p, euler = self.params, self._weight_euler
        euler.prepare(h, p.Gamma, p.leakage, p.gamma, degree)
        euler(self.W_hat, self._S, signal, neighbour_sum)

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
