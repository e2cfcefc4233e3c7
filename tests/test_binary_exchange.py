"""The master's binary (OSMP pointer) transfer of a function's ports (issue 12, phase 2).

The formation declares the controllers' ``W_hat.base.*`` / ``W_sum.base.*`` pointer variables
on the weight exchange; the master then reads ``W_hat`` through a view of the FMU's buffer
and hands each controller its row of ``Y = A X`` once. The reference is the same run with
the Real ports (the declaration switched off): every recorded value equal, bit for bit, and
no ``W_sum`` Real value set once attached.
"""

import collections
import tomllib

import numpy as np
import pytest
import tomlw

from conftest import ROOT
from orchestrator.formation import structure as formation_structure
from orchestrator.master.slave import RealBlock
from orchestrator.runner import prepare, run_scenario
from orchestrator.formation.scenario import load_scenario

pytestmark = pytest.mark.scenario

TRIGGER = {"trigger_abs": 1e-4, "trigger_rel": 0.05, "min_interval": 0.05}  # as tests/test_direct.py


def scenario_file(tmp_path, algorithm: str, trigger: dict):
    raw = tomllib.loads((ROOT / "scenarios" / "two_auh.toml").read_text())
    raw["simulation"].update(stop_time=2.0, algorithm=algorithm)
    raw["controller"]["parameters"].update(trigger)
    path = tmp_path / "s.toml"
    path.write_text(tomlw.dumps(raw))
    return path


def counted_run(path, out_dir, monkeypatch):
    """Run a scenario; returns its results table and the fmi2SetReal calls per block (its first variable)."""
    calls = collections.Counter()
    real_set = RealBlock.set

    def counting_set(block, t, values=None):
        calls[block.names[0]] += 1
        real_set(block, t, values)

    monkeypatch.setattr(RealBlock, "set", counting_set)
    result = run_scenario(path, out_dir)
    monkeypatch.setattr(RealBlock, "set", real_set)
    assert result.summary["error"] is None, result.summary["error"]
    return result.table(), calls


def test_formation_declares_the_pointer_variables(tmp_path):
    form = prepare(load_scenario(scenario_file(tmp_path, "jacobi", {})))
    assert [c.binary for c in form.structure.function_inputs] == ["W_hat", "W_hat"]
    assert [c.binary for c in form.structure.function_outputs] == ["W_sum", "W_sum"]
    assert [(c.source_binary, c.target_binary) for c in form.structure.connections] == \
        [("reference", "reference"), ("eta", "eta"), ("tau", "tau")] * 2


@pytest.mark.parametrize(
    "algorithm, trigger",
    [
        ("gauss-seidel", {}),
        ("jacobi", {}),
        ("gauss-seidel", TRIGGER),  # sparse broadcasts: some rows of Y recomputed but not reported
        ("jacobi", TRIGGER),
    ],
    ids=["gauss-seidel", "jacobi", "gauss-seidel-triggered", "jacobi-triggered"],
)
def test_pointer_exchange_equals_the_real_ports(tmp_path, monkeypatch, algorithm, trigger):
    """The weights, the per-step signals (reference, eta, tau) and the recorded outputs (``record``)
    through the pointers: the same table bit for bit, and no fmi2SetReal once the run steps (the inputs are set once, in
    Initialization Mode; W_sum not at all)."""
    path = scenario_file(tmp_path, algorithm, trigger)
    steps = load_scenario(path).steps
    pointer, pointer_sets = counted_run(path, tmp_path / "pointer", monkeypatch)
    with monkeypatch.context() as m:
        m.setattr(formation_structure, "BINARY", ("no_such_binary", "no_such_binary"))  # -> the Real ports
        m.setattr(formation_structure, "SIGNAL_BINARY", {"controller": ("none",) * 3, "plant": ("none",) * 2,
                                                         "leader": ("none",)})
        m.setattr(formation_structure, "RECORD_BINARY", {})  # the recorder through fmi2GetReal too
        real, real_sets = counted_run(path, tmp_path / "real", monkeypatch)
    assert pointer_sets["W_sum[1,1]"] == 0 and real_sets["W_sum[1,1]"] > 0, (pointer_sets, real_sets)
    # per agent, pointers: one set of each input block at initialization; Real ports: the controller's
    # inputs in one block (eta_d, eta_d_dot, eta) and the plant's tau, set at every step
    assert {first: pointer_sets[first] for first in ("eta_d[1]", "eta[1]", "tau[1]")} == \
        {"eta_d[1]": 2, "eta[1]": 2, "tau[1]": 2}, pointer_sets
    assert real_sets["eta_d[1]"] == real_sets["tau[1]"] == 2 * (steps + 1) and not real_sets["eta[1]"], real_sets
    assert list(pointer) == list(real)
    for name in real:
        np.testing.assert_array_equal(pointer[name], real[name], err_msg=name)


def refs(inst, names):
    return [inst.vars[n].valueReference for n in names]


def names_of(*vectors):
    return [f"{v}[{i}]" for v in vectors for i in range(1, 7)]


@pytest.mark.fmu
@pytest.mark.parametrize(
    "inputs, outputs",
    [
        (("eta_d", "eta_d_dot"), ("tau", "e1")),  # the leader connection's two vectors; two outputs
        (("eta", "eta_d", "eta_d_dot"), ("e1", "beta", "z1", "z2", "x2_hat", "d_hat", "F_hat")),
        (("eta_d_dot",), ("tau",)),  # one vector
    ],
)
def test_several_vectors_in_one_call_equal_one_value_at_a_time(instance, inputs, outputs):
    """One fmi2SetReal / fmi2GetReal over several port vectors (PortMap's block plan) against
    per-variable calls (PortMap's per-value path)."""
    inst = instance("formation_controller")
    values = np.linspace(-0.05, 0.04, 6 * len(inputs))  # small: inside the initial funnel
    inst.fmu.setReal(refs(inst, names_of(*inputs)), values.tolist())
    np.testing.assert_array_equal([inst.get(n) for n in names_of(*inputs)], values)
    inst.initialize()
    inst.fmu.doStep(0.0, 0.01)
    together = inst.fmu.getReal(refs(inst, names_of(*outputs)))
    one_by_one = [inst.get(n) for n in names_of(*outputs)]
    np.testing.assert_array_equal(together, one_by_one)
    assert np.all(np.isfinite(together)) and np.any(np.asarray(together) != 0.0)


@pytest.mark.fmu
def test_setting_outputs_with_inputs_is_refused(instance):
    inst = instance("formation_controller")
    with pytest.raises(Exception):
        inst.fmu.setReal(refs(inst, names_of("eta_d", "tau")), [0.0] * 12)
    assert any("tau[1] is an output: only inputs and parameters can be set" in text for _, text in inst.messages), inst.messages


@pytest.mark.fmu
@pytest.mark.parametrize("side", ["function input", "function output", "connection source", "connection target"])
def test_a_binary_variable_the_fmu_lacks_is_a_structure_error(fmus, side):
    from orchestrator.master.algorithm import FixedStepAlgorithm
    from orchestrator.master.execution import Execution
    from orchestrator.master.functions import VectorSum
    from orchestrator.master.structure import (Connection, FunctionInput, FunctionOutput, Simulator, StructureError,
                                               SystemStructure)

    eta, tau_ext = tuple(f"eta[{i}]" for i in range(1, 7)), tuple(f"tau_ext[{i}]" for i in range(1, 7))
    tau = tuple(f"tau[{i}]" for i in range(1, 7))  # (an input has one source: the connection writes tau_ext)
    structure = SystemStructure(
        [Simulator("plant", fmus["auh_plant"]), Simulator("other", fmus["auh_plant"])],
        connections=[Connection("other", eta, "plant", tau_ext, source_binary="nu" if side == "connection source"
                                else None, target_binary="tau_ext" if side == "connection target" else None)],
        functions=[VectorSum("sum", 1, 6)],
        function_inputs=[FunctionInput("plant", eta, "sum", "in[0]", binary="nu" if side == "function input" else None)],
        function_outputs=[FunctionOutput("sum", "out", "plant", tau,
                                         binary="tau_ext" if side == "function output" else None)])
    with Execution(structure, FixedStepAlgorithm(0.01)) as execution:
        with pytest.raises(StructureError, match=r"(plant|other): no binary variable (nu|tau_ext)\.base\.lo"):
            execution.initialize()


@pytest.mark.parametrize("workers", [1, 2])
def test_recorded_outputs_read_every_step_through_the_pointer_equal_the_real_ports(tmp_path, monkeypatch, workers):
    """An output row at every step: the ``record`` pointer then joins the per-step Integer read (and,
    with 2 processes, the worker publishes through it); the table equals the Real ports' bit for bit."""
    raw = tomllib.loads((ROOT / "scenarios" / "two_auh.toml").read_text())
    raw["simulation"].update(stop_time=0.5, output_interval=raw["simulation"]["step_size"], workers=workers)
    path = tmp_path / "s.toml"
    path.write_text(tomlw.dumps(raw))
    pointer = run_scenario(path, tmp_path / "pointer").table()
    with monkeypatch.context() as m:
        m.setattr(formation_structure, "RECORD_BINARY", {})
        real = run_scenario(path, tmp_path / "real").table()
    assert len(pointer["time"]) == 51 and list(pointer) == list(real)
    for name in real:
        np.testing.assert_array_equal(pointer[name], real[name], err_msg=name)
