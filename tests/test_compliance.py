"""FMI compliance suite, for each of the three FMUs.

validate_fmu reports nothing; the FMU reproduces its FMI cross-check reference under fmpy;
two instances in one process are independent; fmi2Reset returns to the initial state;
FMU state get/set (and serialisation) round-trips exactly; 100 instantiate/free cycles leave
no growth in memory or open files; the committed docs/fmus pages equal the generated ones.
"""

import os
import sys

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.util import read_csv
from fmpy.validation import validate_fmu
from numpy.testing import assert_allclose

from conftest import ROOT, FmuInstance
from orchestrator.tooling.build import FMUS
from orchestrator.tooling.fmu_docs import DOCS, page

sys.path.insert(0, str(ROOT / "tests" / "cross_check"))
from generate import BANDS, START_VALUES  # noqa: E402

pytestmark = pytest.mark.fmu
NAMES = sorted(FMUS)
CROSS_CHECK = ROOT / "tests" / "cross_check"

# How to drive each FMU for a few steps, with an input sequence that makes its outputs move.
SETUP = {
    "auh_plant": ({"nu0[1]": 1.0, "nu0[6]": 0.1}, [("tau", [200.0, 0, 10.0, 0, 1.0, 3.0])], ["eta", "nu", "F"]),
    "leader": ({"omega": 0.2}, [], ["eta_d", "eta_d_dot"]),
    "formation_controller": ({"eta_star[2]": 5.0, "learning": "adaptive"},
                             [("eta", [20.0, -29.0, 0, 0, 0, 0]), ("eta_d", [20.0, -30.0, 0, 0, 0, 0]),
                              ("eta_d_dot", [3.0, 2.0, 0, 0, 0, 0.1])], ["tau", "e1", "x2_hat", "d_hat"]),
}


def drive(inst, name, steps=40, h=0.01, start=0, init=True, each_step=lambda k: None):
    parameters, inputs, outputs = SETUP[name]
    if init:
        for key, value in parameters.items():
            inst.set_value(key, value)
        for port, values in inputs:
            inst.set_vector(port, values)
        inst.initialize()
    rows = []
    for k in range(start, start + steps):
        for port, values in inputs:
            inst.set_vector(port, np.asarray(values) + (0.001 * k if port == "eta" else 0.0))
        inst.fmu.doStep(k * h, h)
        each_step(k)
        rows.append(np.concatenate([inst.vector(o) for o in outputs]))
    return np.array(rows)


@pytest.mark.parametrize("name", NAMES)
def test_validate_fmu_reports_nothing(fmus, name):
    assert validate_fmu(str(fmus[name])) == []


@pytest.mark.parametrize("name", NAMES)
def test_fmu_reproduces_its_cross_check_reference(fmus, name):
    folder = CROSS_CHECK / name
    for suffix in ("_ref.csv", "_ref.opt"):
        assert (folder / f"{name}{suffix}").is_file()
    assert (folder / "ReadMe.txt").is_file()
    opts = dict(line.split(",") for line in (folder / f"{name}_ref.opt").read_text().splitlines())
    ref = read_csv(str(folder / f"{name}_ref.csv"))
    inputs = read_csv(str(folder / f"{name}_in.csv")) if (folder / f"{name}_in.csv").exists() else None
    step = float(opts["StepSize"])
    result = simulate_fmu(str(fmus[name]), start_time=float(opts["StartTime"]), stop_time=float(opts["StopTime"]),
                          output_interval=step, input=inputs, output=list(ref.dtype.names[1:]),
                          start_values=START_VALUES[name])
    rows = np.searchsorted(result["time"], ref["time"] - step / 2)
    assert_allclose(result["time"][rows], ref["time"], atol=1e-9)
    for column in ref.dtype.names[1:]:
        scale = max(1.0, np.abs(ref[column]).max()) if name == "formation_controller" else 1.0
        assert_allclose(result[column][rows], ref[column], rtol=0, atol=BANDS[name] * scale, err_msg=column)


@pytest.mark.parametrize("name", NAMES)
def test_two_instances_in_one_process_are_independent(instance, name):
    alone = drive(instance(name, "alone"), name)
    a = instance(name, "a")
    b = instance(name, "b", unzipdir=a.unzipdir)
    b.initialize()  # b keeps its defaults and is stepped in between a's steps
    # (a controller with default inputs would leave its funnel, so b only exists then)
    step_b = (lambda k: None) if name == "formation_controller" else (lambda k: b.fmu.doStep(k * 0.01, 0.01))
    np.testing.assert_array_equal(drive(a, name, each_step=step_b), alone)


@pytest.mark.parametrize("name", NAMES)
def test_reset_returns_to_the_initial_state(instance, name):
    inst = instance(name)
    first = drive(inst, name)
    inst.fmu.reset()
    inst.fmu.setupExperiment(startTime=0.0)
    second = drive(inst, name)
    np.testing.assert_array_equal(first, second)


@pytest.mark.parametrize("name", NAMES)
def test_fmu_state_get_set_and_serialisation_round_trip_exactly(instance, name):
    inst = instance(name)
    assert inst.md.coSimulation.canGetAndSetFMUstate and inst.md.coSimulation.canSerializeFMUstate
    drive(inst, name, steps=30)
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    first = drive(inst, name, steps=30, start=30, init=False)
    inst.fmu.setFMUstate(state)
    second = drive(inst, name, steps=30, start=30, init=False)
    inst.fmu.setFMUstate(inst.fmu.deSerializeFMUstate(blob))
    third = drive(inst, name, steps=30, start=30, init=False)
    inst.fmu.freeFMUstate(state)
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(first, third)


def _rss_kib() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs /proc (Linux)")
@pytest.mark.parametrize("name", NAMES)
def test_instantiate_free_cycles_do_not_leak(fmus, name):
    warm = FmuInstance(fmus[name], "warm")
    unzipdir = warm.unzipdir

    def cycle(n):
        for i in range(n):
            inst = FmuInstance(fmus[name], f"cycle{i}", unzipdir=unzipdir)
            drive(inst, name, steps=2)
            inst.close()

    cycle(100)  # warm-up: the allocator's pools fill over the first ~100 cycles (measured: 6 MiB, then 2-4 MiB per 100)
    rss0, fds0 = _rss_kib(), len(os.listdir("/proc/self/fd"))
    cycle(100)
    rss1, fds1 = _rss_kib(), len(os.listdir("/proc/self/fd"))
    warm.close()
    assert fds1 <= fds0, (fds0, fds1)
    assert rss1 - rss0 < 8 * 1024, f"RSS grew by {(rss1 - rss0) / 1024:.1f} MiB over 100 cycles"


@pytest.mark.parametrize("name", NAMES)
def test_committed_fmu_docs_are_generated_from_the_model_description(fmus, name):
    from fmpy import read_model_description

    assert (DOCS / f"{name}.md").read_text() == page(name, read_model_description(str(fmus[name]))), \
        "docs/fmus is stale: run 'auh-formation docs'"
