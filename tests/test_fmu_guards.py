"""The FMUs against hosts that break the FMI 2.0 rules (a review drove each of these through fmpy).

Every FMI call a slave answers lets no Python exception reach pythonfmu's C++ layer but through
``fmi_ports.fail`` (an unguarded one crashed the process a few calls later); fmi2DoStep refuses a
step before initialization, a step size that is not a positive finite number and a time that is not
where the last step ended (sec. 4.2.2), each as fmi2Discard naming the argument; a host may set
inputs at any time and parameters only before fmi2ExitInitializationMode (sec. 2.2.7), never
outputs; the controller refuses inputs that are not finite, naming the first one, and the leader
parameters that are not.
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from conftest import ROOT

pytestmark = pytest.mark.fmu

DISCARD, FATAL = 2, 4


def status(call, *args) -> int:
    """The FMI status of ``call(*args)``: 0 for OK, else what fmpy's exception carries."""
    try:
        call(*args)
        return 0
    except FMICallException as err:
        return err.status


def weights(inst, name: str) -> list[int]:
    """The value references of a 6 x 200 matrix port (``name[j,k]``), row-major."""
    return [inst.vars[f"{name}[{j},{k}]"].valueReference for j in range(1, 7) for k in range(1, 201)]


def last_message(inst) -> str:
    return inst.messages[-1][1] if inst.messages else ""


@pytest.mark.parametrize("fmu", ["leader", "auh_plant", "formation_controller"])
def test_repeated_refused_calls_never_crash_the_host(fmus, fmu):
    """Three doSteps before initialization, then a normal run, in a process of its own: the leader
    crashed (SIGSEGV) on the third before its do_step was guarded."""
    script = textwrap.dedent(f"""
        import sys
        sys.path[:0] = [{str(ROOT / "tests")!r}]
        from conftest import FmuInstance
        from fmpy.fmi1 import FMICallException
        inst = FmuInstance({str(fmus[fmu])!r})
        for _ in range(3):
            try:
                inst.fmu.doStep(0.0, 0.01)
            except FMICallException as err:
                print("refused", err.status)
        inst.initialize()
        for k in range(3):
            inst.fmu.doStep(0.01 * k, 0.01)
        print("stepped")
        print(inst.messages[0][1])
        inst.close()
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[:4] == ["refused 2"] * 3 + ["stepped"]
    assert "fmi2DoStep before fmi2ExitInitializationMode" in lines[4]


@pytest.mark.parametrize("fmu", ["leader", "auh_plant", "formation_controller"])
@pytest.mark.parametrize("t, h, message", [
    (0.0, 0.0, "communicationStepSize = 0.0 s must be a positive finite number"),
    (0.0, -0.01, "communicationStepSize = -0.01 s must be a positive finite number"),
    (0.0, math.nan, "communicationStepSize = nan s must be a positive finite number"),
    (0.0, math.inf, "communicationStepSize = inf s must be a positive finite number"),
    (7.0, 0.01, "currentCommunicationPoint = 7.0 s, but the last step ended at t = 0.0 s"),
    (math.inf, 0.01, "currentCommunicationPoint = inf s"),
    (0.01, 0.01, "currentCommunicationPoint = 0.01 s, but the last step ended at t = 0.0 s"),
])
def test_a_step_with_a_bad_time_or_size_is_refused_and_the_next_good_one_taken(instance, fmu, t, h, message):
    inst = instance(fmu)
    inst.initialize()
    assert status(inst.fmu.doStep, t, h) == DISCARD
    assert message in last_message(inst) and "the step was not taken" in last_message(inst)
    assert status(inst.fmu.doStep, 0.0, 0.01) == 0
    assert status(inst.fmu.doStep, 0.01 + 1e-12, 0.01) == 0  # a master's rounding is no jump
    assert status(inst.fmu.doStep, 0.02 + 2e-15, 1e-15) == 0  # nor a host's last step of a rounding residue


FIXED = "is a fixed parameter: set it before fmi2ExitInitializationMode, it cannot change during a run"
OUTPUT = "is an output: only inputs and parameters can be set"


@pytest.mark.parametrize("fmu, name, value, refusal", [
    ("leader", "omega", 0.2, FIXED),
    ("auh_plant", "m", 10.0, FIXED),
    ("auh_plant", "eta0[1]", 1.0, FIXED),
    ("auh_plant", "substeps", -2, FIXED),  # (once applied: the vehicle froze)
    ("formation_controller", "K1[1]", 1.0, FIXED),
    ("formation_controller", "learning", "bogus", FIXED),
    ("formation_controller", "mode", 2, OUTPUT),
    ("formation_controller", "broadcasts", 99, OUTPUT),
    ("formation_controller", "funnel_violation", True, OUTPUT),
    ("formation_controller", "switch_time", 5.0, OUTPUT),
    ("formation_controller", "tau[1]", 1.0, OUTPUT),
    ("auh_plant", "eta[1]", 1.0, OUTPUT),
    ("leader", "eta_d[1]", 1.0, OUTPUT),
])
def test_after_initialization_a_host_sets_inputs_only(instance, fmu, name, value, refusal):
    inst = instance(fmu)
    inst.initialize()
    before = inst.get(name)
    assert status(inst.set_value, name, value) == FATAL  # pythonfmu's only refusal from a setter
    assert f"{name} {refusal}" in inst.messages[-2][1]
    assert inst.get(name) == before


@pytest.mark.parametrize("set_input, message", [
    (lambda i: i.set_value("degree", math.nan), "input degree = nan is not finite"),
    (lambda i: i.set_value("W_sum[1,1]", math.nan), "input W_sum[1,1] = nan is not finite"),
    (lambda i: i.set_value("W_sum[6,200]", -math.inf), "input W_sum[6,200] = -inf is not finite"),
    (lambda i: i.set_value("eta_d[2]", math.inf), "input eta_d[2] = inf is not finite"),
    (lambda i: i.set_value("eta[6]", math.nan), "input eta[6] = nan is not finite"),
    (lambda i: i.set_value("eta_d_dot[1]", math.nan), "input eta_d_dot[1] = nan is not finite"),
])
def test_the_controller_refuses_an_input_that_is_not_finite_and_takes_the_next_good_step(instance, set_input, message):
    inst = instance("formation_controller")
    inst.set_vector("eta_star", [0.0, 5.0, 0.0, 0.0, 0.0, 0.0])
    inst.set_vector("eta", [0.0, 4.0, 0.0, 0.0, 0.0, 0.0])
    inst.initialize()
    good = {name: inst.vector(name) for name in ("eta", "eta_d", "eta_d_dot")}
    W_sum, degree, W_hat = inst.fmu.getReal(weights(inst, "W_sum")), inst.get("degree"), inst.fmu.getReal(weights(inst, "W_hat"))
    set_input(inst)
    assert status(inst.fmu.doStep, 0.0, 0.01) == DISCARD
    assert f"{message} at t = 0 s; the step was not taken" in last_message(inst)
    assert inst.fmu.getReal(weights(inst, "W_hat")) == W_hat  # nothing moved
    for name, values in good.items():
        inst.set_vector(name, values)
    inst.fmu.setReal(weights(inst, "W_sum"), W_sum)
    inst.set_value("degree", degree)
    assert status(inst.fmu.doStep, 0.0, 0.01) == 0
    assert np.all(np.isfinite(inst.fmu.getReal(weights(inst, "W_hat")))) and np.all(np.isfinite(inst.vector("tau")))


@pytest.mark.parametrize("fmu, name, value, message", [
    ("leader", "centre[1]", math.inf, "centre[1]: inf must be finite"),
    ("leader", "theta", math.nan, "theta: nan must be finite"),
    ("leader", "psi_rate", math.nan, "psi_rate: nan must be finite"),
    ("leader", "omega", 1e300, "omega: 1e+300 rad/s makes the acceleration omega^2 x amplitude overflow"),
    ("auh_plant", "substeps", 10 ** 9, "substeps: 1000000000 must be a whole number from 1 to 10000"),
    ("auh_plant", "substeps", 0, "substeps: 0 must be a whole number from 1 to 10000"),
])
def test_parameters_that_cannot_make_finite_outputs_are_refused_at_initialization(instance, fmu, name, value, message):
    inst = instance(fmu)
    inst.set_value(name, value)
    inst.fmu.enterInitializationMode()
    assert status(inst.fmu.exitInitializationMode) == FATAL
    assert any(message in m for _, m in inst.messages), inst.messages


@pytest.mark.parametrize("fmu", ["leader", "auh_plant", "formation_controller"])
def test_a_state_from_before_initialization_restored_later_refuses_to_step(instance, fmu):
    """The FMU state holds whether the instance was initialized: restoring one taken in
    Initialization Mode makes fmi2DoStep refuse (it once crashed the process), and restoring a later
    one lets it step again."""
    inst = instance(fmu)
    inst.fmu.enterInitializationMode()
    early = inst.fmu.getFMUstate()
    inst.fmu.exitInitializationMode()
    inst.initialized = True
    assert status(inst.fmu.doStep, 0.0, 0.01) == 0
    later = inst.fmu.getFMUstate()
    inst.fmu.setFMUstate(early)
    assert status(inst.fmu.doStep, 0.01, 0.01) == DISCARD
    assert "fmi2DoStep before fmi2ExitInitializationMode (or after restoring a state taken before it)" in last_message(inst)
    inst.fmu.setFMUstate(later)
    assert status(inst.fmu.doStep, 0.01, 0.01) == 0
    inst.fmu.freeFMUstate(early)
    inst.fmu.freeFMUstate(later)
