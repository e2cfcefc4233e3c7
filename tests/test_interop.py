"""The FMUs in tools nobody here wrote: OSP libcosim, ecos (Python and its C++ command line), SSP.

Both libcosim and ecos step Jacobi, so the comparisons use the orchestrator's Jacobi
algorithm at h = 0.005 s (docs/deviations.md D7) on the same system. Bands: the tools count
time differently (libcosim in integer nanoseconds, ecos by accumulation), and the alpha_dot
observer's fractional powers amplify a rounding difference, so trajectories agree to
round-off over the first seconds and to 1e-4 m (rad) over 30 s (measured: 5e-6).
"""

import csv
import subprocess
import tomllib

import numpy as np
from numpy.testing import assert_allclose
import pytest
import tomlw

from auh_formation.plant import PlantModel
from auh_formation.vehicles import vehicle
from conftest import ROOT
from orchestrator.cli import main
from orchestrator.formation.direct import run_direct
from orchestrator.outputs.export import export_scenario
from orchestrator.tooling.hosts import ecos_executable, libpython, load_tbb, python_host_environment
from orchestrator.runner import run_scenario
from orchestrator.formation.scenario import load_scenario, parse_scenario

pytestmark = pytest.mark.scenario
ONE_PAIR = ROOT / "scenarios" / "one_pair.toml"
BAND_30S = 1e-4


@pytest.fixture(scope="module")
def one_pair(tmp_path_factory):
    out = tmp_path_factory.mktemp("one_pair")
    result = run_scenario(ONE_PAIR, out / "run")
    assert result.complete
    return result.table(), out


def paper_jacobi(tmp_path, stop):
    raw = tomllib.loads((ROOT / "scenarios" / "paper_lozenge.toml").read_text())
    raw["simulation"].update(step_size=0.005, exchange_period=0.005, algorithm="jacobi", stop_time=stop, output_interval=0.05)
    path = tmp_path / "paper_jacobi.toml"
    path.write_text(tomlw.dumps(raw))
    return path


def libcosim_run(osp_dir, steps, series):
    """Run an OSP system structure in libcosim; ``series`` = {(instance, fmu, variable)}."""
    CosimExecution = pytest.importorskip("libcosimpy.CosimExecution").CosimExecution
    from fmpy import read_model_description
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_osp_config_file(str(osp_dir))
    index = {s.name.decode(): s.index for s in execution.slave_infos()}
    refs = {}
    observer = CosimObserver.create_time_series()
    execution.add_observer(observer)
    for instance, fmu, variable in series:
        if fmu not in refs:
            refs[fmu] = {v.name: v.valueReference for v in read_model_description(str(osp_dir / fmu)).modelVariables}
        assert observer.start_time_series(index[instance], refs[fmu][variable], CosimVariableType.REAL)
    assert execution.step(steps), "libcosim stopped with an error"
    out = {}
    for instance, fmu, variable in series:
        times, _, values = observer.time_series_real_samples(index[instance], refs[fmu][variable], 1, steps)
        out[(instance, variable)] = (np.array(times) / 1e9, np.array(values))
    return out


def test_libcosim_runs_one_pair_like_the_orchestrator(one_pair):
    table, out = one_pair
    osp = out / "osp"
    export_scenario(load_scenario(ONE_PAIR), "osp", osp)
    eta = [("auh1_plant", "auh_plant.fmu", f"eta[{j}]") for j in range(1, 7)]
    series = libcosim_run(osp, 6000, eta)  # 30 s at 0.005 s
    for _, _, name in eta:
        t, values = series[("auh1_plant", name)]
        assert t[-1] == pytest.approx(30.0)
        rows = np.searchsorted(table["time"], t[9::10] - 1e-9)
        assert np.allclose(table["time"][rows], t[9::10])
        assert np.abs(values[9::10] - table[f"auh1_plant.{name}"][rows]).max() < BAND_30S, name
    # the system tracks in libcosim too: inside 3 cm after t_f
    e = np.column_stack([series[("auh1_plant", n)][1] for _, _, n in eta])
    eta_d = np.interp(series[("auh1_plant", "eta[1]")][0], table["time"], table["leader.eta_d[1]"])
    assert np.abs(e[:, 0] - eta_d)[series[("auh1_plant", "eta[1]")][0] > 20.0].max() < 0.03


def test_libcosim_runs_the_exported_formation_with_the_weight_exchange(tmp_path):
    """4 AUHs, leader, 4 VectorSum functions forming W_sum; 1 s, against the same maths without FMI."""
    scenario_path = paper_jacobi(tmp_path, 1.0)
    osp = tmp_path / "osp"
    export_scenario(load_scenario(scenario_path), "osp", osp)
    assert (osp / "FormationController_OspModelDescription.xml").is_file()
    weights = [(f"auh{i}_controller", "formation_controller.fmu", f"W_hat[{j},{k}]")
               for i in (1, 4) for j, k in ((1, 100), (2, 120), (6, 90))]
    eta = [(f"auh{i}_plant", "auh_plant.fmu", "eta[2]") for i in range(1, 5)]
    series = libcosim_run(osp, 200, weights + eta)
    direct = run_direct(scenario_path)
    for (instance, _, name) in weights:
        i = int(instance[3]) - 1
        j, k = (int(v) for v in name[6:-1].split(","))
        value = series[(instance, name)][1][-1]
        assert abs(value) > 1e-6
        assert value == pytest.approx(direct.controllers[i].W_hat[j - 1, k - 1], rel=1e-9, abs=1e-15)
    for (instance, _, name) in eta:
        i = int(instance[3]) - 1
        assert series[(instance, name)][1][-1] == pytest.approx(direct.states[i][1], abs=1e-9)
    # without the exchange the weights differ: the comparison sees the consensus
    raw = tomllib.loads(scenario_path.read_text())
    raw["graph"]["edges"] = [["auh1", "auh2"], ["auh2", "auh3"], ["auh3", "auh4"]]
    chain = run_direct(parse_scenario(raw, scenario_path))
    assert chain.controllers[0].W_hat[0, 99] != pytest.approx(direct.controllers[0].W_hat[0, 99], rel=1e-6)


def ecos_sim(ssp, step):
    load_tbb()
    ecospy = pytest.importorskip("ecospy")
    ecospy.EcosLib.set_log_level("warn")
    sim = ecospy.EcosSimulation(ssp_path=str(ssp), step_size=step)
    assert sim.init(parameter_set="initial"), ecospy.EcosLib.get_last_error()
    return sim


def test_ssp_export_is_read_by_fmpy(tmp_path):
    from fmpy.ssp.ssd import read_ssd

    ssp = tmp_path / "paper.ssp"
    assert main(["export", str(ROOT / "scenarios" / "paper_lozenge.toml"), "--format", "ssp", "--out", str(ssp),
                 "--step-size", "0.005"]) == 0
    ssd = read_ssd(str(ssp))  # validates against the SSP 1.0 schema
    names = {c.name for c in ssd.system.elements}
    assert names == {"leader"} | {f"auh{i}_{r}" for i in range(1, 5) for r in ("plant", "controller")}
    assert len(ssd.system.connections) == 4 * (12 + 6 + 6)
    ctrl = next(c for c in ssd.system.elements if c.name == "auh1_controller")
    parameter_set = ctrl.parameterBindings[0].parameterValues[0]
    assert parameter_set.name == "initial"
    values = {p.name: p.value for p in parameter_set.parameters}
    assert float(values["eta_star[2]"]) == 5.0 and values["learning"] == "learn_then_experience"
    assert float(values["degree"]) == 0.0  # SSP cannot sum: no consensus in an SSP export


def test_ssp_export_runs_in_fmpy_ssp(one_pair):
    """fmpy's own SSP master runs the export; it tracks within 3 cm after t_f.

    fmpy.ssp applies no ParameterBindings itself and sets no Strings or Booleans, so the
    numeric bindings are handed over as its parameter set (the String values of one_pair
    equal the FMU defaults over these 30 s). It records each row before the step, so its
    trajectories are compared with its own leader, not with the orchestrator's rows.
    """
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

    _, out = one_pair
    ssp = out / "fmpy_one_pair.ssp"
    export_scenario(load_scenario(ONE_PAIR), "ssp", ssp)
    parameters = ParameterSet()
    parameters.parameters = []
    for component in read_ssd(str(ssp)).system.elements:
        for p in component.parameterBindings[0].parameterValues[0].parameters:
            if p.type in ("Real", "Integer"):
                q = Parameter()
                q.name, q.type, q.value = f"{component.name}.{p.name}", p.type, p.value
                parameters.parameters.append(q)
    result = simulate_ssp(str(ssp), stop_time=30.0, step_size=0.005, parameter_set=parameters)
    after = result["time"] > 20.0
    offset = [0.0, 5.0, 0, 0, 0, 0]
    for j in range(1, 7):
        e = result[f"auh1_plant.eta[{j}]"] - result[f"leader.eta_d[{j}]"] - offset[j - 1]
        assert np.abs(e[after]).max() < 0.03, j


def test_ecos_runs_one_pair_like_the_orchestrator(one_pair):
    table, out = one_pair
    ssp = out / "one_pair.ssp"
    export_scenario(load_scenario(ONE_PAIR), "ssp", ssp)
    sim = ecos_sim(ssp, 0.005)
    worst, done = 0.0, 0
    for t_check in (1.0, 5.0, 10.0, 20.0, 30.0):
        steps = round(t_check / 0.005)
        sim.step(steps - done)  # by count: ecos accumulates its time, step_until may stop a step short
        done = steps
        assert sim.get_time() == pytest.approx(t_check, abs=1e-9)
        row = int(np.argmin(np.abs(table["time"] - t_check)))
        for j in range(1, 7):
            worst = max(worst, abs(sim.get_real(f"auh1_plant::eta[{j}]") - table[f"auh1_plant.eta[{j}]"][row]))
    assert worst < BAND_30S
    assert sim.get_integer("auh1_controller::funnel_violations") == 0
    sim.terminate()
    sim.free()


@pytest.mark.skipif(libpython() is None, reason="needs a shared libpython")
def test_ecos_command_line_runs_the_plant_fmu(fmus, tmp_path):
    """A C++ host: libpython preloaded, numpy on PYTHONPATH (docs/fmus/*.md)."""
    ecos = ecos_executable(tmp_path)
    command = [str(ecos), "simulate", "--path", str(fmus["auh_plant"]), "--stepSize", "0.01", "--stopTime", "5"]
    done = subprocess.run(command, cwd=tmp_path, env=python_host_environment(), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    with open(tmp_path / "auh_plant.csv") as f:
        rows = list(csv.DictReader(f, skipinitialspace=True))
    column = next(c for c in rows[0] if c.endswith("::eta[1][REAL]"))
    t_end = float(rows[-1]["time"])
    # the same FMU defaults run by the maths directly (zero input; uncertainty and disturbance on)
    plant = PlantModel(vehicle())
    x = np.zeros(12)
    for k in range(round(t_end / 0.01)):
        x = plant.step(k * 0.01, x, np.zeros(6), 0.01)
    assert float(rows[-1][column]) == pytest.approx(x[0], abs=2e-6)  # the CSV has 6 decimals
    assert abs(x[0]) > 0.1
    # without libpython the host cannot load the FMU at all
    env = python_host_environment()
    del env["LD_PRELOAD"]
    failed = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert failed.returncode != 0


@pytest.mark.parametrize("change, message", [
    (lambda raw: raw["graph"].update(edges=[["auh1", "auh2", 0.5], ["auh1", "auh3"], ["auh2", "auh4"], ["auh3", "auh4"]]),
     "unweighted"),
    (lambda raw: raw["simulation"].update(exchange_period=0.1), "exchange_period"),
])
def test_osp_export_refuses_what_osp_cannot_express(tmp_path, capsys, change, message):
    raw = tomllib.loads((ROOT / "scenarios" / "paper_lozenge.toml").read_text())
    change(raw)
    path = tmp_path / "s.toml"
    path.write_text(tomlw.dumps(raw))
    assert main(["export", str(path), "--format", "osp", "--out", str(tmp_path / "osp")]) == 2
    assert message in capsys.readouterr().err


def test_libcosim_runs_the_exported_event_triggered_formation_like_our_master(tmp_path):
    """Event triggering lives in the controller FMU, so the OSP export carries it: libcosim, our master
    running the same export, and the same maths without FMI agree (Jacobi at 0.005 s, 1.5 s)."""
    from orchestrator.runner import run_system

    scenario_path = paper_jacobi(tmp_path, 1.5)
    raw = tomllib.loads(scenario_path.read_text())
    raw["controller"]["parameters"].update(trigger_abs=1e-4, trigger_rel=0.05, min_interval=0.05)
    scenario_path.write_text(tomlw.dumps(raw))
    osp = tmp_path / "osp"
    export_scenario(load_scenario(scenario_path), "osp", osp)
    steps = 300
    weights = [(f"auh{i}_controller", "formation_controller.fmu", f"W_hat[{j},{k}]")
               for i in (1, 3) for j, k in ((1, 100), (2, 120), (6, 90))]
    eta = [(f"auh{i}_plant", "auh_plant.fmu", f"eta[{j}]") for i in range(1, 5) for j in (1, 2)]
    series = libcosim_run(osp, steps, weights + eta)
    ours = run_system(osp, tmp_path / "ours", stop_time=1.5)
    assert ours.complete, ours.summary["error"]
    table = ours.table()
    direct = run_direct(scenario_path)
    counts = [b.broadcasts for b in direct.triggers]
    assert all(1 < n < steps // 4 for n in counts), counts  # the trigger fired, sparsely
    for i, n in enumerate(counts):  # our master's run of the export: the controllers' own counters
        assert table[f"auh{i + 1}_controller.broadcasts"][-1] == n
    for instance, _, name in weights:  # the published weights are the last broadcast W_b
        i = int(instance[3]) - 1
        j, k = (int(v) for v in name[6:-1].split(","))
        value = series[(instance, name)][1][-1]
        assert abs(value) > 1e-9
        assert_allclose(value, direct.triggers[i].W_b[j - 1, k - 1], rtol=1e-9, atol=1e-15)
    for instance, _, name in eta:
        t, values = series[(instance, name)]
        assert_allclose(values[-1], table[f"{instance}.{name}"][-1], rtol=0, atol=1e-9)
        assert_allclose(values[-1], direct.states[int(instance[3]) - 1][int(name[4]) - 1], rtol=0, atol=1e-9)
