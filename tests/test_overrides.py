"""with_overrides: the one typed way to change a scenario (dotted paths into the TOML)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import ROOT
from orchestrator.formation.scenario import ScenarioError, load_scenario, with_overrides

PAPER = ROOT / "scenarios" / "paper_lozenge.toml"


@pytest.fixture(scope="module")
def paper():
    return load_scenario(PAPER)


def _stop(s):
    return s.stop_time


def _steps(s):
    return (s.step_size, s.exchange_period, s.steps)


def _window(s):
    return (s.learning_parameters["t_a"], s.learning_parameters["t_b"])


def _eta0(s):
    return tuple(s.agents[1].eta0)


def _agent_l(s):
    return s.agents[0].controller_parameters["l"]


def _mass(s):
    return s.controller_parameters["M[1,1]"]


@pytest.mark.parametrize("overrides, read, expected", [
    ({"simulation.stop_time": 50.0}, _stop, 50.0),
    ({"simulation.step_size": 0.005, "simulation.exchange_period": 0.005}, _steps, (0.005, 0.005, 200.0 / 0.005)),
    ({"learning.window": (10.0, 30.0)}, _window, (10.0, 30.0)),
    ({"learning.window": np.array([10.0, 30.0])}, _window, (10.0, 30.0)),
    ({"agents[1].eta0": [1.0, 2.0, 3.0, 0.0, 0.0, 0.5]}, _eta0, (1.0, 2.0, 3.0, 0.0, 0.0, 0.5)),
    ({"agents[0].controller_parameters.l": 4.0}, _agent_l, 4.0),  # the table is created
    ({"controller.parameters.M[1,1]": 300.0}, _mass, 300.0),  # not name[i]: a literal key
])
def test_override_sets_the_value_and_reparses(paper, overrides, read, expected):
    changed = with_overrides(paper, overrides)
    assert_allclose(read(changed), expected)
    assert changed.hash != paper.hash
    assert changed.source == paper.source


@pytest.mark.parametrize("path, value", [
    ("controller.parameters.observer", "eso"),
    ("controller.parameters.performance", "ppc"),
    ("learning.mode", "adaptive"),
])
def test_a_string_override_reaches_the_controller_parameters(paper, path, value):
    changed = with_overrides(paper, {path: value})
    merged = {**changed.controller_parameters, **changed.learning_parameters}
    assert merged[path.rsplit(".", 1)[1].replace("mode", "learning")] == value


def test_the_original_scenario_is_left_unchanged(paper):
    before = (paper.hash, paper.stop_time, tuple(paper.agents[1].eta0))
    with_overrides(paper, {"simulation.stop_time": 50.0, "agents[1].eta0": [0.0] * 6})
    assert (paper.hash, paper.stop_time, tuple(paper.agents[1].eta0)) == before


def test_no_override_reproduces_the_scenario(paper):
    assert with_overrides(paper, {}).hash == paper.hash


def test_with_stop_time_is_the_stop_time_override(paper):
    assert paper.with_stop_time(30.0).hash == with_overrides(paper, {"simulation.stop_time": 30.0}).hash
    assert_allclose(paper.with_stop_time(30.0).stop_time, 30.0)


@pytest.mark.parametrize("overrides, message", [
    ({"simulation.stop_time.value": 1.0}, r"'simulation\.stop_time\.value'.*simulation\.stop_time is a value, not a table"),
    ({"agents[9].eta0": [0.0] * 6}, r"'agents\[9\]\.eta0'.*agents\[9\] does not exist \(the array has 4 items\)"),
    ({"scenario[0].name": "x"}, r"'scenario\[0\]\.name'.*scenario is not an array"),
    ({"simulation..stop_time": 1.0}, r"'simulation\.\.stop_time'.*expected a dotted path"),
    ({"": 1.0}, r"override '': expected a dotted path"),
    ({"simulation.stop_tme": 1.0}, r"simulation\.stop_tme: unknown key"),  # the re-parse names it
    ({"simulation.stop_time": "soon"}, r"simulation\.stop_time: expected a number"),
    ({"learning.window": [30.0, 10.0]}, r"learning\.window: needs 0 <= t_a < t_b"),
])
def test_a_bad_override_names_the_path(paper, overrides, message):
    with pytest.raises(ScenarioError, match=message):
        with_overrides(paper, overrides)


def test_overrides_must_be_a_mapping(paper):
    with pytest.raises(ScenarioError, match=r"overrides: expected a mapping"):
        with_overrides(paper, [("simulation.stop_time", 1.0)])
