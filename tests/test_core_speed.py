"""The fast core maths (issue 12) against the frozen previous formulation (tests/reference_core.py).

The plant's reformulation (unrolled RK4 stages, fused force terms, one disturbance for the
two mid-point stages) keeps every floating-point operation and its order, so it equals the
old one bit for bit. Trajectories are the closed loop of the paper's controller, so the
states, loads and velocities have realistic sizes.
"""

import linecache
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from reference_core import ReferencePlantStep

from auh_formation.controller import ControllerParameters, FormationController
from auh_formation.plant import PlantModel
from auh_formation.trajectories import paper_orbit
from auh_formation.vehicles import VEHICLES, vehicle

H = 0.01


def closed_loop(plant, steps, start=(20.0, -29.0, 0.0, 0.05, -0.03, 0.1), substeps=1):
    """``(t, x, tau)`` along a closed loop of the paper's controller and ``plant``."""
    leader = paper_orbit()
    ctrl = FormationController(ControllerParameters(eta_star=np.array([0.0, 5.0, 0.0, 0.0, 0.0, 0.0]),
                                                    learning="adaptive"))
    x = np.r_[start, np.zeros(6)]
    eta_d, eta_d_dot, _ = leader(0.0)
    ctrl.initialize(0.0, x[:6], eta_d, eta_d_dot)
    for k in range(steps):
        t = k * H
        eta_d, eta_d_dot, _ = leader(t)
        tau = ctrl.step(t, H, x[:6], eta_d, eta_d_dot, np.zeros((6, 200)), 0.0)
        yield t, x, tau
        x = plant.step(t, x, tau, H, substeps)


@pytest.mark.parametrize(
    "name, uncertainty_gain, disturbance_gain, substeps",
    [
        ("paper_disc", 1.0, 1.0, 1),
        ("paper_disc", 0.0, 0.0, 1),
        ("paper_disc", 2.0, 0.5, 3),
        ("disc_unstabilised", 1.0, 1.0, 1),
        ("bluerov2_heavy", 1.0, 1.0, 2),
    ],
)
def test_plant_step_equals_the_previous_formulation_bit_for_bit(name, uncertainty_gain, disturbance_gain, substeps):
    assert name in VEHICLES
    v = vehicle(name)
    new = PlantModel(v, uncertainty_gain=uncertainty_gain, disturbance_gain=disturbance_gain)
    old = ReferencePlantStep(v, uncertainty_gain, disturbance_gain)
    moved = 0.0
    for t, x, tau in closed_loop(new, 300, substeps=substeps):
        assert_array_equal(new.step(t, x, tau, H, substeps), old.step(t, x, tau, H, substeps))
        moved = max(moved, float(np.abs(x[6:]).max()))
    assert moved > 0.1  # the loop really moved the vehicle (m/s, rad/s)


def test_plant_open_loop_trajectory_equals_the_previous_formulation():
    """1,000 steps under a varying load: the two formulations never part."""
    v = vehicle()
    new, old = PlantModel(v), ReferencePlantStep(v)
    x_new = x_old = np.r_[0.0, 0.0, 0.0, 0.1, -0.1, 0.3, 1.5, 0.3, -0.2, 0.05, 0.02, 0.2]
    for k in range(1000):
        tau = np.array([200.0 * np.sin(0.01 * k), -50.0, 30.0 * np.cos(0.02 * k), 5.0, -3.0, 8.0])
        x_new, x_old = new.step(k * H, x_new, tau, H), old.step(k * H, x_old, tau, H)
    assert_array_equal(x_new, x_old)


# -- the plant's right-hand side compiled per vehicle (auh_formation.codegen) ----------
from auh_formation import hydrodynamics as hd  # noqa: E402
from auh_formation.plant import compile_rhs  # noqa: E402
from auh_formation.errors import ParameterError  # noqa: E402
from auh_formation.kinematics import PitchSingularityError  # noqa: E402
from auh_formation.vehicles import Vehicle  # noqa: E402


def dense_vehicle(zeros: bool) -> Vehicle:
    """A vehicle with every constant non-zero (``zeros=False``) or with some damping set to 0."""
    v = vehicle()
    v.r_g, v.r_b, v.B = np.array([0.02, -0.01, 0.05]), np.array([-0.01, 0.015, -0.02]), v.W * 1.01
    if zeros:
        v.D_lin, v.D_quad = v.D_lin * np.array([1, 0, 1, 0, 1, 1]), v.D_quad * np.array([0, 1, 1, 0, 1, 0])
    return v


@pytest.mark.parametrize("vehicle_name, k_u", [
    ("paper_disc", 1.0), ("paper_disc", 0.0), ("paper_disc", 2.5), ("paper_disc", -0.5), ("bluerov2_heavy", 1.0),
    ("dense", 1.0), ("dense with zero damping", 0.0), ("dense with zero damping", 0.7),
])
def test_folding_the_constants_keeps_every_bit(vehicle_name, k_u):
    """Leaving out the products by zero constants gives the full expression's values exactly."""
    v = dense_vehicle("zero" in vehicle_name) if vehicle_name.startswith("dense") else vehicle(vehicle_name)
    plant = PlantModel(v, uncertainty_gain=k_u)
    folded, full = (compile_rhs(plant._forces, plant._M_inv_flat, k_u, plant.theta_limit, fold)
                    for fold in (True, False))
    rng = np.random.default_rng(12)
    for _ in range(500):
        eta = rng.uniform(-1.2, 1.2, 6).tolist()
        nu = (rng.normal(size=6) * rng.choice([0.01, 1.0, 5.0])).tolist()
        loads = (rng.normal(size=6) * 100.0).tolist()
        assert folded(eta, nu, loads) == full(eta, nu, loads)


def test_the_paper_vehicle_compiles_without_products_by_zero():
    """Its M has 10 non-zero entries of 36 and W = B: the folded right-hand side multiplies by none of the zeros."""
    plant = PlantModel(vehicle())
    source = plant._rhs_function().source
    assert " 0.0 *" not in source and "-0.0 *" not in source
    full = compile_rhs(plant._forces, plant._M_inv_flat, 1.0, plant.theta_limit, fold=False).source
    zeros = plant._forces[:36].count(0.0) + plant._M_inv_flat.count(0.0)
    assert zeros == 52 and full.count(" * ") - source.count(" * ") >= zeros


def test_compiled_forces_equal_the_matrix_form():
    """``internal_forces`` (compiled) against ``C(nu) nu + D(nu) nu + g(eta)`` built from matrices."""
    v = dense_vehicle(zeros=True)
    c = hd.force_constants(v.M, v.D_lin, v.D_quad, v.W, v.B, v.r_g, v.r_b)
    rng = np.random.default_rng(3)
    for _ in range(50):
        phi, theta = rng.uniform(-1.0, 1.0, 2)
        nu = rng.normal(size=6)
        D = np.diag(v.D_lin + v.D_quad * np.abs(nu))
        fg = v.W * np.array([-np.sin(theta), np.cos(theta) * np.sin(phi), np.cos(theta) * np.cos(phi)])
        f_b = -v.B / v.W * fg
        g = -np.r_[fg + f_b, np.cross(v.r_g, fg) + np.cross(v.r_b, f_b)]  # Fossen 2021, eq. 4.6
        expected = hd.m2c(v.M, nu) @ nu + D @ nu + g
        assert_allclose(hd.internal_forces(c, phi, theta, nu.tolist(), 0.0), expected, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("vehicle_name, k_u, k_d", [
    ("paper_disc", 1.0, 1.0), ("paper_disc", 0.0, 0.0), ("bluerov2_heavy", 1.0, 0.5), ("dense", 0.7, 1.0),
])
def test_diagnostics_equal_the_matrix_formulas(vehicle_name, k_u, k_d):
    """The plant FMU's diagnostic outputs, compiled: ``J nu``, ``F = J_dot nu - J M^-1 forces``,
    ``tau_d`` and ``J M^-1 (tau_d + tau_ext)``, against numpy's matrices (:func:`J`, :func:`J_dot`)."""
    from auh_formation.kinematics import J, J_dot

    v = dense_vehicle(False) if vehicle_name == "dense" else vehicle(vehicle_name)
    plant = PlantModel(v, uncertainty_gain=k_u, disturbance_gain=k_d)
    rng = np.random.default_rng(7)
    for _ in range(200):
        eta = np.r_[rng.normal(size=3) * 10, rng.uniform(-1.5, 1.5, 3)]
        nu, tau_ext, t = rng.normal(size=6) * 2, rng.normal(size=6) * 50, rng.uniform(0.0, 200.0)
        Jm, tau_d = J(eta), plant.disturbance(t)
        expected = (Jm @ nu, J_dot(eta, nu) @ nu - Jm @ (plant.M_inv @ plant.internal_forces(eta, nu)), tau_d,
                    Jm @ (plant.M_inv @ (tau_d + tau_ext)))
        for got, want in zip(plant.diagnostics(t, eta, nu, tau_ext), expected):
            assert_allclose(got, want, rtol=1e-12, atol=1e-12 * (1 + np.abs(want).max()))
    assert_array_equal(plant.lumped_uncertainty(eta, nu), plant.diagnostics(t, eta, nu, tau_ext)[1])
    with pytest.raises(PitchSingularityError):
        plant.diagnostics(0.0, np.r_[0, 0, 0, 0, plant.theta_limit, 0], nu, tau_ext)


def test_a_changed_uncertainty_gain_or_pitch_limit_finds_its_own_function():
    x = np.r_[0.0, 0.0, 0.0, 0.1, 0.4, 0.3, 1.5, 0.3, -0.2, 0.05, 0.02, 0.2]
    tau = np.array([100.0, -20.0, 5.0, 1.0, -2.0, 3.0])
    plant = PlantModel(vehicle(), uncertainty_gain=0.0)
    plant.step(0.0, x, tau, H)
    plant.uncertainty_gain = 2.0
    assert_array_equal(plant.step(0.0, x, tau, H), PlantModel(vehicle(), uncertainty_gain=2.0).step(0.0, x, tau, H))
    plant.rhs(0.0, x, tau)
    plant.theta_limit = 0.3  # rhs checks the pitch only inside the compiled function
    with pytest.raises(PitchSingularityError, match="limit"):
        plant.rhs(0.0, x, tau)


def test_the_model_holds_data_only_and_its_fmu_state_round_trips():
    """The compiled functions live in a cache, not in the model: a state serialised before the first
    step restores after it (and back), and a deep copy or pickle of the model works."""
    import copy
    import pickle

    from auh_formation.fmi_ports import PortMap, deserialize, serialize

    class Holder:
        def __init__(self, model):
            self.vars, self.model = {}, model

    x = np.r_[0.0, 0.0, 0.0, 0.1, 0.2, 0.3, 1.5, 0.3, -0.2, 0.05, 0.02, 0.2]
    tau = np.array([100.0, -20.0, 5.0, 1.0, -2.0, 3.0])
    fresh = PortMap(Holder(PlantModel(vehicle())))
    before = serialize(fresh.get_state(["model"]))
    stepped = Holder(PlantModel(vehicle(), uncertainty_gain=2.0))
    stepped.model.step(0.0, x, tau, H)
    ports = PortMap(stepped)
    ports.set_state(deserialize(before).into(ports.get_state(["model"])))
    assert stepped.model.uncertainty_gain == 1.0
    assert_array_equal(stepped.model.step(0.0, x, tau, H), PlantModel(vehicle()).step(0.0, x, tau, H))
    fresh.set_state(deserialize(serialize(ports.get_state(["model"]))).into(fresh.get_state(["model"])))
    for clone in (copy.deepcopy(stepped.model), pickle.loads(pickle.dumps(stepped.model)), fresh.slave.model):
        assert_array_equal(clone.step(0.0, x, tau, H), stepped.model.step(0.0, x, tau, H))


def test_non_finite_constants_are_refused_with_the_field_named():
    with pytest.raises(ParameterError, match="uncertainty_gain: inf must be finite"):
        PlantModel(vehicle(), uncertainty_gain=math.inf)
    with pytest.raises(ValueError, match="not finite"):
        compile_rhs((math.nan,) * 52, (1.0,) * 36, 1.0, 1.5)


def test_compiled_matrix_vector_against_numpy():
    from auh_formation.codegen import matrix_vector

    rng = np.random.default_rng(5)
    A = rng.normal(size=(6, 6)) * (rng.random((6, 6)) < 0.5)
    A[2] = 0.0  # a row of zeros gives 0.0
    for _ in range(20):
        x = rng.normal(size=6)
        assert_allclose(matrix_vector(A)(x.tolist()), A @ x, rtol=1e-14, atol=1e-14)
    assert matrix_vector(A)([1.0] * 6)[2] == 0.0


def test_the_caches_stay_bounded():
    from auh_formation import codegen

    for k in range(codegen.CACHE_SIZE + 20):
        codegen.matrix_vector([[1.0, float(k)], [0.0, 2.0]])
    assert len(codegen._by_source) == codegen.CACHE_SIZE
    names = [n for n in linecache.cache if n.startswith("<auh_formation.codegen matrix_vector")]
    assert len(names) <= codegen.CACHE_SIZE


# -- the controller: per-DOF floats, regrouped Euler weight step (rounding changes) ----
from reference_core import ReferenceController  # noqa: E402

from auh_formation.learning import WeightEuler, weight_rate  # noqa: E402
from auh_formation.rbf import NetworkShape  # noqa: E402

RTOL = 1e-12  # relative to the largest magnitude of each compared vector (issue 12)


def assert_close_to(new, old, what):
    """``|new - old| <= RTOL max|old|`` elementwise (a vector's own scale, so near-zero entries count too)."""
    old = np.asarray(old, float)
    np.testing.assert_allclose(new, old, rtol=0, atol=RTOL * max(np.abs(old).max(), 1e-300), err_msg=what)


def two_loops(params, steps, degree=2.0):
    """The new and the frozen controller in lockstep on the same plant trajectory (driven by the new one).

    A neighbour sum that moves (a fraction of the weights themselves plus a drift) exercises
    the consensus term. Yields both controllers after every step.
    """
    plant, leader = PlantModel(vehicle()), paper_orbit()
    new, old = FormationController(params), ReferenceController(params)
    x = np.r_[20.0, -29.0, 0.0, 0.0, 0.0, 0.0, np.zeros(6)]
    eta_d, eta_d_dot, _ = leader(0.0)
    assert_close_to(new.initialize(0.0, x[:6], eta_d, eta_d_dot), old.initialize(0.0, x[:6], eta_d, eta_d_dot), "tau0")
    q = params.network.q
    drift = np.linspace(-1e-3, 1e-3, 6 * q).reshape(6, q)
    for k in range(steps):
        t = k * H
        eta_d, eta_d_dot, _ = leader(t)
        nbr = 0.5 * old.W_hat + drift * np.sin(t)
        tau_new = new.step(t, H, x[:6], eta_d, eta_d_dot, nbr.copy(), degree)
        tau_old = old.step(t, H, x[:6], eta_d, eta_d_dot, nbr.copy(), degree)
        yield t, new, old, tau_new, tau_old
        x = plant.step(t, x, tau_new, H)


OFFSET = np.array([0.0, 5.0, 0.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    "label, changes, steps",
    [
        ("paper, FTPF active (t < t_f)", dict(), 400),
        ("adaptive, composite learning", dict(learning="adaptive", learning_signal="d_hat", Gamma=np.full(6, 0.5)), 300),
        ("ESO baseline, exponential PPC", dict(observer="eso", performance="ppc"), 300),
        ("learning window closes", dict(t_a=0.5, t_b=2.0, alpha_substeps=3), 300),
        ("lattice network on x2_hat_xy", dict(network=NetworkShape(q=49, nn_input="x2_hat_xy", layout="lattice",
                                                                  width=1.0)), 300),
        ("after t_f, nu_hat input", dict(t_f=2.0, beta_inf=np.full(6, 0.5), network=NetworkShape(q=60, nn_input="nu_hat")),
         300),
    ],
)
def test_controller_equals_the_previous_formulation_within_1e_12(label, changes, steps):
    params = ControllerParameters(eta_star=OFFSET, **changes)
    moved = 0.0
    for t, new, old, tau_new, tau_old in two_loops(params, steps):
        assert_close_to(tau_new, tau_old, f"{label}: tau at t = {t}")
        for name in ("z1", "z2", "d_hat", "F_hat", "x2_hat", "vt1", "vt2", "beta"):
            assert_close_to(getattr(new, name), getattr(old, name), f"{label}: {name} at t = {t}")
        np.testing.assert_array_equal(new.violated, old.violated)
        moved = max(moved, float(np.abs(new.W_hat).max()))
    assert new.mode == old.mode and new.violations == old.violations
    assert_close_to(new.W_hat, old.W_hat, f"{label}: W_hat")
    assert_close_to(new.W_bar, old.W_bar, f"{label}: W_bar")
    assert moved > 1e-6 or params.learning == "off"  # the weights really learned


@pytest.mark.parametrize("degrees", [[0.0], [1.0], [3.0], [2.0, 0.0, 2.0, 1.0]])
def test_the_weight_euler_step_is_the_euler_step_of_the_weight_rate(degrees):
    """WeightEuler (one product of stacked coefficients and operands) against W + h weight_rate, over
    steps whose degree changes (a node that loses and regains its neighbours: the coefficients follow)."""
    rng = np.random.default_rng(7)
    W, Gamma = rng.normal(size=(6, 50)), rng.uniform(0.01, 1.0, 6)
    leak, gamma, h = rng.uniform(0.0, 0.1, 6), rng.uniform(0.0, 0.5, 6), 0.01
    euler = WeightEuler(50)
    got = W.copy()
    for degree in degrees:
        S, z2, nbr = rng.random(50), rng.normal(size=6), rng.normal(size=(6, 50))
        expected = got + h * weight_rate(got, S, z2, Gamma, leak, gamma, nbr, degree)
        euler.prepare(h, Gamma, leak, gamma, degree)
        assert euler(got, S, z2.tolist(), nbr if degree else None) is got  # in place
        assert_close_to(got, expected, f"degree {degree}")
        np.testing.assert_allclose(got, expected, rtol=1e-14, atol=0)


@pytest.mark.parametrize("degrees", [[0.0], [2.0], [2.0, 0.0, 1.0]])
def test_a_controller_state_taken_before_the_first_step_restores_after_it_and_back(degrees):
    """The weight step's coefficients and buffers (WeightEuler) exist from the start with their types:
    a serialised state of a fresh controller restores into one that has stepped, and a stepped one's
    into a fresh one, and both then step as the controller they came from, bit for bit."""
    import copy

    from auh_formation.fmi_ports import PortMap, deserialize, serialize

    class Holder:
        def __init__(self, core):
            self.vars, self.core = {}, core

    lead, x = paper_orbit(), np.r_[20.0, -29.0, 0.0, 0.0, 0.0, 0.0]

    def make():
        core = FormationController(ControllerParameters(eta_star=np.array([0.0, 5.0, 0.0, 0.0, 0.0, 0.0])))
        core.initialize(0.0, x, *lead(0.0)[:2])
        return core

    def run(core, first, steps):
        taus = []
        for k in range(first, first + steps):
            t, degree = k * H, degrees[k % len(degrees)]
            eta_d, eta_d_dot, _ = lead(t)
            neighbours = 0.3 * np.sin(t) * np.ones((6, core.params.network.q)) if degree else None
            taus.append(core.step(t, H, x, eta_d, eta_d_dot, neighbours, np.float64(degree)).copy())
        return np.array(taus), core.W_hat.copy()

    fresh = PortMap(Holder(make()))
    before = serialize(fresh.get_state(["core"]))
    stepped = PortMap(Holder(make()))
    run(stepped.slave.core, 0, 7)
    after = serialize(stepped.get_state(["core"]))
    going_on = copy.deepcopy(stepped.slave.core)
    stepped.set_state(deserialize(before).into(stepped.get_state(["core"])))  # back to the start
    for got, want in zip(run(stepped.slave.core, 0, 20), run(make(), 0, 20)):
        assert_array_equal(got, want)
    fresh.set_state(deserialize(after).into(fresh.get_state(["core"])))  # on from step 7
    for got, want in zip(run(fresh.slave.core, 7, 20), run(going_on, 7, 20)):
        assert_array_equal(got, want)


# -- the controller's per-DOF equations compiled with its gains (D57) ------------------
from auh_formation import observers as obs  # noqa: E402
from auh_formation.codegen import render  # noqa: E402
from auh_formation.controller import _alpha_observer_kernels, _law_kernel, _observer_kernel  # noqa: E402


@pytest.mark.parametrize("expression, names, expected", [
    ("x2_hat + L1 * (y - x1_hat)", {"x2_hat": "x2[0]", "L1": 15.0, "y": "y[0]", "x1_hat": "x1[0]"},
     "x2[0] + 15.0 * (y[0] - x1[0])"),
    ("-l * xi - l * z2", {"l": -5.0, "xi": "z2", "z2": "w"}, "-(-5.0) * z2 - (-5.0) * w"),  # one pass, signs kept
    ("w0**3 * abs(r) + math.cos(r)", {"w0": -2.0, "r": "r1", "cos": "x"}, "(-2.0)**3 * abs(r1) + math.cos(r1)"),
    ("1e-05 * e1 + e1_used", {"e1": "a[0]"}, "1e-05 * a[0] + e1_used"),
])
def test_render_substitutes_whole_names_once(expression, names, expected):
    assert render(expression, names) == expected
    values = {"x2": [1.0], "y": [2.0], "x1": [0.5], "z2": 3.0, "w": 4.0, "r1": -0.3, "a": [7.0], "e1_used": 1.0}
    original = {"x2_hat": 1.0, "L1": 15.0, "y": 2.0, "x1_hat": 0.5, "l": -5.0, "xi": 3.0, "z2": 4.0, "w0": -2.0,
                "r": -0.3, "e1": 7.0, "e1_used": 1.0, "math": math}
    assert eval(render(expression, names), {"math": math}, values) == eval(expression, {}, original)


def random_dof(rng):
    return [tuple(rng.uniform(0.5, 20.0, 6)) for _ in range(6)]


@pytest.mark.parametrize("nnso", [True, False])
def test_compiled_observer_step_equals_the_observer_equations(nnso):
    rng = np.random.default_rng(8 + nnso)
    dof, w0, h = random_dof(rng), 3.7, 0.01
    advance = _observer_kernel(dof, nnso, w0)
    L1, L2, l = (np.array([d[k] for d in dof]) for k in (3, 4, 5))
    for _ in range(50):
        x1, x2, est, y, v, d_hat, F_hat, vt2, z2 = rng.normal(size=(9, 6)) * rng.choice([0.01, 1.0, 30.0], size=(9, 1))
        got = advance(h, *(a.tolist() for a in (x1, x2, est, y, v, d_hat, F_hat, vt2, z2)))
        if nnso:
            dx1, dx2 = obs.nnso_rhs(x1, x2, y, v, d_hat, F_hat, L1, L2)
            dest = obs.do_rhs(est, v, vt2, F_hat, z2, l)
        else:
            dx1, dx2, dest = obs.eso_rhs(x1, x2, est, y, v, w0)
        for new, old, rate in zip(got, (x1, x2, est), (dx1, dx2, dest)):
            assert_array_equal(new, old + h * rate)


@pytest.mark.parametrize("nnso", [True, False])
def test_compiled_control_law_equals_eq_24_and_32(nnso):
    rng = np.random.default_rng(3 + nnso)
    dof = random_dof(rng)
    K1, K2, l = (np.array([d[k] for d in dof]) for k in (1, 2, 5))
    law = _law_kernel(dof, nnso)
    for _ in range(50):
        z1, theta, e1_used, eta_r_dot, x2_hat, vt2, est, F_hat = rng.normal(size=(8, 6))
        chi = rng.uniform(0.2, 5.0, 6)
        z2, d_hat, v, alpha = law(*(a.tolist() for a in (z1, chi, theta, e1_used, eta_r_dot, x2_hat, vt2, est, F_hat)))
        alpha_ref = eta_r_dot + (-K1 * z1 + theta * e1_used) / chi  # eq. 24
        z2_ref = x2_hat - alpha_ref
        d_ref = obs.do_output(est, z2_ref, l) if nnso else est - F_hat
        for got, ref in ((alpha, alpha_ref), (z2, z2_ref), (d_hat, d_ref), (v, -K2 * z2_ref - chi * z1 + vt2 - F_hat - d_ref)):
            assert_array_equal(got, ref)


def test_compiled_alpha_observer_step_equals_eq_26():
    rng = np.random.default_rng(26)
    s1, s2, s3, dt = 4.0, 3.5, 2.5, 0.01
    split, euler = _alpha_observer_kernels(6, s1, s2)
    exponents = np.array([1.0 - 1.0 / s3] * 6 + [1.0 - 2.0 / s3] * 6)
    for _ in range(50):
        vt1, vt2, alpha = rng.normal(size=(3, 6)) * rng.choice([1e-6, 1e-2, 1.0, 10.0], size=(3, 1))
        m, am = split(vt1.tolist(), alpha.tolist())
        new1, new2 = euler(dt, vt1.tolist(), vt2.tolist(), m, np.power(am, exponents).tolist())
        d1, d2 = obs.alpha_observer_rhs(vt1, vt2, alpha, s1, s2, s3)
        assert_allclose(new1, vt1 + dt * d1, rtol=1e-15, atol=0)
        assert_allclose(new2, vt2 + dt * d2, rtol=1e-15, atol=0)


@pytest.mark.parametrize("e1", [5.0, -5.0, 0.4995, -0.4995, 0.49949, -0.0, 0.0, 1e-300, math.nan, math.inf, -math.inf])
def test_compiled_transform_clips_as_min_max(e1):
    """The ratio's saturation at +-ratio_limit, written as a conditional expression, against min(max(...))."""
    from auh_formation.performance import transform

    limit, beta = 0.999, 0.5
    z1, chi, theta, used, violated = transform([e1], [beta], [-0.1], limit)
    r = min(max(e1 / beta, -limit), limit)
    assert repr(used[0]) == repr(r * beta) and violated[0] == (abs(e1 / beta) >= 1.0)
    assert repr(z1[0]) == repr(float(np.arctanh(r)))


def test_kernels_follow_the_constants_they_are_built_from():
    """A changed parameter after construction cannot put a kernel under another's key, and a state
    restored from another controller uses kernels of the restored gains (key_of follows the spec)."""
    from auh_formation.fmi_ports import PortMap, deserialize, serialize

    class Holder:
        def __init__(self, core):
            self.vars, self.core = {}, core

    inputs = list(closed_loop_inputs_for_kernels())

    def run(ctrl, steps):
        return [ctrl.step(t, H, y, ed, edd, np.zeros((6, 200)), 0.0).copy() for t, y, ed, edd in steps]

    def make(**changes):
        c = FormationController(ControllerParameters(eta_star=np.array([0, 5.0, 0, 0, 0, 0]), **changes))
        c.initialize(0.0, *inputs[0][1:])
        return c

    poisoner = make(K2=np.full(6, 4.0))
    poisoner.params.observer = "eso"  # read when the controller was built: changes nothing
    reference = run(make(), inputs[:50])
    assert_array_equal(run(poisoner, inputs[:50]), reference)
    other = make(K2=np.full(6, 6.0), L1=np.full(6, 20.0))
    assert np.abs(np.array(run(other, inputs[:50])) - np.array(reference)).max() > 1e-6
    # restore `other`'s state (gains included) into a default controller: it then steps as `other`
    target = PortMap(Holder(make()))
    source = PortMap(Holder(other))
    target.set_state(deserialize(serialize(source.get_state(["core"]))).into(target.get_state(["core"])))
    assert_array_equal(run(target.slave.core, inputs[50:80]), run(other, inputs[50:80]))


def closed_loop_inputs_for_kernels():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_core import closed_loop_inputs

    return closed_loop_inputs(80)


def test_a_plant_model_finds_the_kernel_of_its_current_gains():
    """The plant's compiled functions are remembered per constants tuple (one lookup a step), but a
    changed ``uncertainty_gain`` or ``theta_limit`` still gets the function compiled for it."""
    import copy

    model = PlantModel(vehicle("paper_disc"))
    x, tau = np.linspace(0.1, 0.6, 12), np.array([20.0, -5.0, 3.0, 0.5, -0.2, 1.0])
    first = model._rhs_function()
    assert model._rhs_function() is first
    reference = model.rhs(0.3, x, tau)
    model.uncertainty_gain = 0.0
    assert model._rhs_function() is not first
    changed = model.rhs(0.3, x, tau)
    assert not np.array_equal(changed, reference)
    assert_array_equal(changed, PlantModel(vehicle("paper_disc"), uncertainty_gain=0.0).rhs(0.3, x, tau))
    model.uncertainty_gain = 1.0
    assert_array_equal(model.rhs(0.3, x, tau), reference)
    twin = copy.deepcopy(model)  # a restored FMU state: the same function
    assert twin._rhs_function() is first
