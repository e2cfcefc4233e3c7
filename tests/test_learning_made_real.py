"""Issue 6: learning that approximates F, and the options behind it."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from auh_formation.controller import ControllerParameters, FormationController
from auh_formation.errors import ParameterError
from auh_formation.rbf import NetworkShape, RBFNetwork
from auh_formation.trajectories import paper_orbit
from conftest import ROOT
from orchestrator.tooling.build import build_specs, controller_spec
from orchestrator.formation.direct import run_direct
from orchestrator.formation.scenario import ScenarioError, parse_scenario

LEARNING = ROOT / "scenarios" / "learning_lozenge.toml"


def nrms(F, F_hat):
    """Normalised RMS error per DOF: RMS(F - F_hat) / RMS(F)."""
    return np.sqrt(((F - F_hat) ** 2).mean(axis=0)) / np.sqrt((F**2).mean(axis=0))


@pytest.mark.scenario
def test_experience_weights_approximate_F_while_tracking_within_3cm():
    """Target of issue 6, on the learning scenario run without FMI (bit-identical to the FMUs)."""
    result = run_direct(LEARNING, record=True)
    h = result.history
    t_b = 20.0 + 40.0 * math.pi
    experience = h["time"] > t_b
    assert result.maxima.max_after_tf.max() < 0.03
    for i in range(4):
        error = nrms(h["F"][experience, i], h["F_hat"][experience, i])
        assert np.all(error[:3] <= 0.3), (i, error)  # translational DOFs
    assert all(c.mode == 2 for c in result.controllers)


def test_composite_learning_drives_the_weights_with_d_hat():
    offset = np.array([0.0, 5.0, 0, 0, 0, 0])
    shape = NetworkShape(q=49, nn_input="x2_hat_xy", layout="lattice", width=1.0)
    p = ControllerParameters(eta_star=offset, network=shape, learning_signal="d_hat", learning="adaptive",
                             Gamma=np.full(6, 0.5), leakage=np.full(6, 0.01))
    ctrl = FormationController(p)
    eta_d, eta_d_dot, _ = paper_orbit()(0.0)
    y = np.array([20.0, -29.0, 0, 0, 0, 0])
    ctrl.initialize(0.0, y, eta_d, eta_d_dot)
    ctrl.x2_hat = np.array([1.0, -0.5, 0, 0, 0, 0])
    ctrl.xi = np.full(6, 0.3)
    W0 = ctrl.W_hat.copy()
    ctrl.step(0.0, 0.01, y, eta_d, eta_d_dot)
    S = RBFNetwork(shape).basis(np.array([1.0, -0.5]))
    expected = W0 + 0.01 * p.Gamma[:, None] * (np.outer(ctrl.d_hat, S) - p.leakage[:, None] * W0)
    assert_allclose(ctrl.W_hat, expected, atol=1e-15)
    assert np.abs(ctrl.d_hat).max() > 0.1


def test_reference_velocity_input_is_exogenous():
    net = RBFNetwork(NetworkShape(q=16, nn_input="eta_r_dot_xy", layout="lattice", width=1.0))
    x = net.select_input(np.zeros(6), np.full(6, 9.0), np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]))
    assert_allclose(x, [1.0, 2.0])
    assert NetworkShape(nn_input="x2_hat_xy").input_size == 2


def test_bad_learning_signal_is_refused():
    with pytest.raises(ParameterError, match="learning_signal"):
        FormationController(ControllerParameters(learning_signal="tau"))


@pytest.mark.fmu
def test_controller_variant_with_other_nodes_builds_and_loads_beside_the_default(fmus, instance):
    built = build_specs(fmus["formation_controller"].parent, [controller_spec(16)], log=lambda *a: None)
    path = built["formation_controller_q16"]
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(path)) == []
    import conftest

    variant = conftest.FmuInstance(path, "variant")
    default = instance("formation_controller", "default")
    try:
        assert variant.get("q") == 16 and default.get("q") == 200
        assert "W_hat[6,16]" in variant.vars and "W_hat[6,17]" not in variant.vars
    finally:
        variant.close()


def test_controller_nodes_only_for_the_builtin_controller(tmp_path):
    import tomllib

    raw = tomllib.loads(LEARNING.read_text())
    raw["fmus"]["controller_nodes"] = 2.5
    with pytest.raises(ScenarioError, match="controller_nodes"):
        parse_scenario(raw, LEARNING)
