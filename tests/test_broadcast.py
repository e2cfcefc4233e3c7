"""Event-triggered broadcasting (issue 11): the rule, the FMU ports and its state."""

import tomllib

import numpy as np
import pytest
import tomlw
from fmpy.fmi1 import FMICallException
from numpy.testing import assert_allclose

from conftest import ROOT

from auh_formation.broadcast import EventTrigger, TriggerParameters, broadcast_due, make_trigger
from auh_formation.controller import ControllerParameters, FormationController
from auh_formation.errors import ParameterError
from auh_formation.trajectories import paper_orbit
from orchestrator.cli import main
from orchestrator.formation.direct import run_direct

H = 0.01
START = np.array([20.0, -29.0, 0, 0, 0, 0])
OFFSET = np.array([0.0, 5.0, 0, 0, 0, 0])


# W - W_b = [[3, 4]] (||.||_F = 5 by hand) and ||W||_F = ||[[3, 4]]|| = 5 or ||[[6, 8]]|| = 10.
@pytest.mark.parametrize(
    "W, W_b, elapsed, abs_, rel, min_interval, due",
    [
        ([[3.0, 4.0]], [[0.0, 0.0]], 1.0, 1.0, 0.5, 0.0, True),  # 5 >= 1 + 0.5 * 5 = 3.5
        ([[3.0, 4.0]], [[0.0, 0.0]], 1.0, 3.0, 0.5, 0.0, False),  # 5 < 3 + 2.5 = 5.5
        ([[3.0, 4.0]], [[0.0, 0.0]], 1.0, 2.5, 0.5, 0.0, True),  # 5 >= 2.5 + 2.5: the boundary counts
        ([[6.0, 8.0]], [[3.0, 4.0]], 1.0, 0.0, 0.5, 0.0, True),  # 5 >= 0.5 * 10
        ([[6.0, 8.0]], [[3.0, 4.0]], 1.0, 0.0, 0.51, 0.0, False),  # 5 < 0.51 * 10 = 5.1
        ([[6.0, 8.0]], [[3.0, 4.0]], 1.0, 5.0, 0.0, 0.0, True),  # absolute only: 5 >= 5
        ([[6.0, 8.0]], [[3.0, 4.0]], 0.2, 1.0, 0.0, 0.25, False),  # due by size, but 0.2 s < 0.25 s
        ([[6.0, 8.0]], [[3.0, 4.0]], 0.25, 1.0, 0.0, 0.25, True),  # exactly min_interval later
        ([[6.0, 8.0]], [[3.0, 4.0]], 0.25 - 1e-12, 1.0, 0.0, 0.25, True),  # a rounding short of it
        ([[0.0, 0.0]], [[0.0, 0.0]], 1.0, 0.0, 0.5, 0.0, False),  # 0 >= 0, but nothing changed
        ([[1.0, 2.0]], [[1.0, 2.0]], 9.0, 0.0, 0.0, 0.0, False),  # an unchanged value is never re-sent
    ],
)
def test_trigger_rule_against_a_hand_computation(W, W_b, elapsed, abs_, rel, min_interval, due):
    params = TriggerParameters(abs_, rel, min_interval)
    assert broadcast_due(np.array(W), np.array(W_b), elapsed, params) is due


@pytest.mark.parametrize(
    "abs_, min_interval, expected",
    [
        # W(t) = t U with ||U||_F = 1: ||W - W_b|| = t - t_b. With trigger_abs = 0.245 the next
        # broadcast is on the first 0.01-s step at least 0.245 s later, i.e. 0.25 s later ...
        (0.245, 0.0, [0.0, 0.25, 0.5, 0.75, 1.0]),
        # ... unless min_interval is longer: then every 0.4 s.
        (0.245, 0.4, [0.0, 0.4, 0.8]),
        # a tiny threshold: every step, until min_interval caps it at one per 0.1 s
        (1e-9, 0.1, [round(0.1 * i, 10) for i in range(11)]),
    ],
)
def test_broadcast_instants_of_a_ramp(abs_, min_interval, expected):
    U = np.full((6, 4), 1.0 / np.sqrt(24.0))
    trigger = EventTrigger(TriggerParameters(abs_, 0.0, min_interval), 0.0, 0.0 * U)
    instants = [0.0]
    for k in range(1, 101):
        t = k * H
        if trigger.update(t, t * U):
            instants.append(t)
            assert_allclose(trigger.W_b, t * U, rtol=0, atol=0)
    assert_allclose(instants, expected, atol=1e-12)
    assert trigger.broadcasts == len(expected)


@pytest.mark.parametrize("min_interval", [0.05, 0.1, 0.37])
def test_no_broadcast_before_min_interval(min_interval):
    # weights that jump by a lot every step: only min_interval limits the broadcasts
    rng = np.random.default_rng(3)
    trigger = EventTrigger(TriggerParameters(1e-6, 0.0, min_interval), 0.0, np.zeros((6, 5)))
    last = 0.0
    for k in range(1, 400):
        t = k * H
        if trigger.update(t, rng.normal(size=(6, 5))):
            assert t - last >= min_interval - 1e-9
            # and it is the first step at or after min_interval
            assert t - last < min_interval + H - 1e-9
            last = t
    spacing = int(np.ceil(min_interval / H - 1e-9))  # steps between broadcasts, by hand: 5, 10, 37
    assert trigger.broadcasts == 1 + 399 // spacing


@pytest.mark.parametrize(
    "name, value",
    [("trigger_abs", -1e-3), ("trigger_rel", -0.1), ("min_interval", -0.01), ("trigger_rel", float("nan")),
     ("min_interval", float("inf"))],
)
def test_bad_trigger_parameters_are_refused_naming_the_parameter(name, value):
    with pytest.raises(ParameterError, match=f"^{name}: "):
        TriggerParameters(**{name: value}).validate()


def test_triggering_is_off_by_default():
    assert make_trigger(TriggerParameters(), 0.0, np.zeros(3)) is None
    assert make_trigger(TriggerParameters(min_interval=1.0), 0.0, np.zeros(3)) is None


# -- the controller FMU ------------------------------------------------------------------


def drive(ctrl_fmu, core, trigger, steps, start=0, initialize=True):
    """Step the FMU and the core controller with the same inputs; yield what both publish."""
    leader = paper_orbit()
    names = [ctrl_fmu.vars[f"W_hat[{j + 1},{k + 1}]"].valueReference for j in range(6) for k in range(200)]
    if initialize:
        eta_d, eta_d_dot, _ = leader(0.0)
        ctrl_fmu.set_vector("eta", START)
        ctrl_fmu.set_vector("eta_d", eta_d)
        ctrl_fmu.set_vector("eta_d_dot", eta_d_dot)
        ctrl_fmu.initialize()
        if core is not None:
            core.initialize(0.0, START, eta_d, eta_d_dot)
    rows = []
    for k in range(start, start + steps):
        t = k * H
        eta_d, eta_d_dot, _ = leader(t)
        eta = eta_d + OFFSET + np.array([0.2, -0.3, 0.1, 0.01, -0.02, 0.03]) * np.cos(0.7 * t)
        ctrl_fmu.set_vector("eta", eta)
        ctrl_fmu.set_vector("eta_d", eta_d)
        ctrl_fmu.set_vector("eta_d_dot", eta_d_dot)
        ctrl_fmu.fmu.doStep(t, H)
        W_out = np.array(ctrl_fmu.fmu.getReal(names)).reshape(6, 200)
        row = {"tau": ctrl_fmu.vector("tau"), "W": W_out, "broadcasts": ctrl_fmu.get("broadcasts")}
        if core is not None:
            row["core_tau"] = core.step(t, H, eta, eta_d, eta_d_dot)
            if trigger is not None:
                trigger.update(t + H, core.weights)
            row["core_W"] = (core.weights if trigger is None else trigger.W_b).copy()
        rows.append(row)
    return rows


def controller_fmu(instance, trigger=None, name="ctrl"):
    inst = instance("formation_controller", name)
    inst.set_vector("eta_star", OFFSET)
    inst.set_value("learning", "adaptive")
    for key, value in (trigger or {}).items():
        inst.set_value(key, value)
    return inst


def core_controller():
    return FormationController(ControllerParameters(eta_star=OFFSET, learning="adaptive"))


@pytest.mark.fmu
def test_fmu_without_triggering_publishes_the_core_weights_bit_for_bit(instance):
    # the core controller never had the feature: the FMU with triggering off must equal it
    rows = drive(controller_fmu(instance), core_controller(), None, 60)
    for k, row in enumerate(rows):
        np.testing.assert_array_equal(row["tau"], row["core_tau"])
        np.testing.assert_array_equal(row["W"], row["core_W"])
        assert row["broadcasts"] == k + 2  # t0, then every step
    assert np.abs(rows[-1]["W"]).max() > 0  # the weights did move


@pytest.mark.fmu
def test_fmu_with_triggering_publishes_the_last_broadcast(instance):
    params = TriggerParameters(trigger_abs=0.0, trigger_rel=0.2, min_interval=0.05)
    rows = drive(controller_fmu(instance, vars(params)), core_controller(), EventTrigger(params, 0.0, np.zeros((6, 200))), 80)
    counts = [row["broadcasts"] for row in rows]
    for row in rows:
        np.testing.assert_array_equal(row["tau"], row["core_tau"])  # triggering does not touch the own loop
        np.testing.assert_array_equal(row["W"], row["core_W"])
    assert 2 < counts[-1] < 80 // 5  # triggered, and at most one per min_interval = 5 steps
    changed = [k for k in range(1, len(rows)) if counts[k] != counts[k - 1]]
    for k in range(1, len(rows)):  # between broadcasts the outputs hold
        if k not in changed:
            np.testing.assert_array_equal(rows[k]["W"], rows[k - 1]["W"])


@pytest.mark.fmu
def test_fmu_state_includes_the_trigger(instance):
    inst = controller_fmu(instance, {"trigger_rel": 0.2, "min_interval": 0.05})
    drive(inst, None, None, 40)
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    first = drive(inst, None, None, 40, start=40, initialize=False)
    inst.fmu.setFMUstate(state)
    second = drive(inst, None, None, 40, start=40, initialize=False)
    inst.fmu.setFMUstate(inst.fmu.deSerializeFMUstate(blob))
    third = drive(inst, None, None, 40, start=40, initialize=False)
    inst.fmu.freeFMUstate(state)
    assert first[-1]["broadcasts"] > first[0]["broadcasts"]  # broadcasts happen in the replayed part
    for a, b, c in zip(first, second, third):
        np.testing.assert_array_equal(a["W"], b["W"])
        np.testing.assert_array_equal(a["W"], c["W"])
        assert a["broadcasts"] == b["broadcasts"] == c["broadcasts"]


@pytest.mark.fmu
@pytest.mark.parametrize("name, value", [("trigger_abs", -1.0), ("trigger_rel", -0.5), ("min_interval", -0.1)])
def test_fmu_refuses_a_negative_trigger_parameter(instance, name, value):
    inst = controller_fmu(instance, {name: value})
    inst.set_vector("eta", START)
    inst.set_vector("eta_d", paper_orbit()(0.0)[0])
    inst.fmu.enterInitializationMode()
    with pytest.raises(FMICallException):
        inst.fmu.exitInitializationMode()
    assert any(f"{name}: {value}" in text and ">= 0" in text for status, text in inst.messages if status >= 3), inst.messages


@pytest.mark.fmu
def test_a_negative_trigger_parameter_in_a_scenario_is_bad_input(tmp_path, capsys):
    raw = tomllib.loads((ROOT / "scenarios" / "event_triggered.toml").read_text())
    raw["controller"]["parameters"]["min_interval"] = -0.1
    path = tmp_path / "s.toml"
    path.write_text(tomlw.dumps(raw))
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "min_interval: -0.1 must be a finite number >= 0" in err and "Traceback" not in err


@pytest.mark.scenario
def test_event_triggered_scenario_meets_its_target():
    # the target: every error below 0.03 after t_f, at most 10 % of the steps broadcasting
    run = run_direct(ROOT / "scenarios" / "event_triggered.toml")
    assert run.maxima.max_after_tf.max() < 0.03
    counts = np.array([b.broadcasts for b in run.triggers])
    assert np.all(counts <= 0.1 * run.steps), counts
    assert np.all(counts > 10), counts  # and the weights are exchanged, not frozen at t0
