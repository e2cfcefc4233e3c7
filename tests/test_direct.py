"""The co-simulation reproduces the same maths run without FMI (orchestrator.formation.direct)."""

import tomllib

import numpy as np
import pytest
import tomlw
from numpy.testing import assert_allclose

from conftest import ROOT
from orchestrator.formation.direct import run_direct
from orchestrator.runner import run_scenario

pytestmark = pytest.mark.scenario


# event triggering (issue 11): thresholds that make the broadcasts sparse but frequent enough to matter
TRIGGER = {"trigger_abs": 1e-4, "trigger_rel": 0.05, "min_interval": 0.05}


@pytest.mark.parametrize(
    "algorithm, trigger",
    [
        ("gauss-seidel", {}),
        ("jacobi", {}),
        ("gauss-seidel", TRIGGER),
        ("jacobi", TRIGGER),
    ],
    ids=["gauss-seidel", "jacobi", "gauss-seidel-triggered", "jacobi-triggered"],
)
def test_cosimulation_equals_the_direct_run(tmp_path, algorithm, trigger):
    raw = tomllib.loads((ROOT / "scenarios" / "two_auh.toml").read_text())
    raw["simulation"].update(stop_time=4.0, algorithm=algorithm)
    raw["controller"]["parameters"].update(trigger)
    path = tmp_path / "s.toml"
    path.write_text(tomlw.dumps(raw))
    cosim = run_scenario(path, tmp_path / "run")
    direct = run_direct(path, record=True)
    table = cosim.table()
    assert_allclose(table["time"], direct.history["time"], atol=1e-12)
    for i, agent in enumerate(("port", "starboard")):
        eta = np.column_stack([table[f"{agent}_plant.eta[{j + 1}]"] for j in range(6)])
        np.testing.assert_array_equal(eta, direct.history["eta"][:, i])  # the same float64 operations: bit for bit
        assert_allclose(cosim.summary["agents"][agent]["max_abs_error"], direct.maxima.max_all[i], rtol=1e-6, atol=1e-9)
    if trigger:  # the trigger fired, but not every step
        counts = [b.broadcasts for b in direct.triggers]
        assert all(1 < n < direct.steps // 2 for n in counts), counts
