"""The master end to end: the paper scenario through the CLI, algorithms, determinism, failures."""

import copy
import gc
import json
import math
import tomllib
import weakref

import numpy as np
import pytest
import tomlw

from conftest import ROOT
from orchestrator.cli import main
from orchestrator.master.execution import ExecutionBase, collection_paused
from orchestrator.master.recorder import read_table
from orchestrator.runner import run_scenario
from orchestrator.formation.scenario import load_scenario, parse_scenario

pytestmark = pytest.mark.scenario
PAPER = ROOT / "scenarios" / "paper_lozenge.toml"
TWO = ROOT / "scenarios" / "two_auh.toml"


def errors_from_table(table, summary):
    """e1 = eta - eta_d - eta* per agent from the plant and leader columns (not the controllers')."""
    out = {}
    for name, agent in summary["agents"].items():
        out[name] = np.column_stack([
            table[f"{name}_plant.eta[{j + 1}]"] - table[f"leader.eta_d[{j + 1}]"] - agent["offset"][j] for j in range(6)
        ])
    return out


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    code = main(["run", str(PAPER), "--out", str(out)])
    return code, out


def test_paper_scenario_meets_the_paper_accuracy(paper_run):
    code, out = paper_run
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["time_reached"] == pytest.approx(200.0)
    table = read_table(out / "results.csv")
    t = table["time"]
    assert t[-1] == pytest.approx(200.0) and len(t) == 2001
    t_b = 20.0 + 20.0 * math.pi
    for name, e in errors_from_table(table, summary).items():
        after = np.abs(e[t > 20.0])
        assert after.max() < 0.03, (name, after.max(axis=0))  # m and rad, all six DOF, up to 200 s
        assert np.abs(e[t > t_b]).max() < 0.03  # the experience phase
        agent = summary["agents"][name]
        assert agent["funnel_violations"] == 0  # counted by the controller at every step
        assert max(agent["max_abs_error_after_tf"]) < 0.03  # the master's monitor, every step
        assert agent["switch_time"] == pytest.approx(82.84)
        # inside the funnel at every recorded instant
        beta = np.column_stack([table[f"{name}_controller.beta[{j + 1}]"] for j in range(6)])
        assert np.all(np.abs(e[1:]) < beta[1:])


def test_paper_run_writes_its_artifacts(paper_run):
    code, out = paper_run
    for name in ("results.csv", "summary.json", "fmu.log", "formation_paths.png", "tracking_errors.png", "nn_error.png"):
        assert (out / name).is_file(), name
    for agent in ("auh1", "auh2", "auh3", "auh4"):
        document = json.loads((out / "experience" / f"{agent}.json").read_text())
        assert document["window"] == [20.0, pytest.approx(82.83185307179586)]
        assert np.array(document["W_bar"]).shape == (6, 200)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"]["hash"] == load_scenario(PAPER).hash
    assert set(summary["versions"]) >= {"auh_formation", "fmpy", "pythonfmu", "numpy"}
    assert not list(out.glob("*.partial")) and not list(out.glob("*.tmp"))


def two_auh(tmp_path, name, **simulation):
    raw = tomllib.loads(TWO.read_text())
    raw["simulation"].update(simulation)
    path = tmp_path / f"{name}.toml"
    path.write_text(tomlw.dumps(raw))
    return path


def test_jacobi_and_gauss_seidel_agree_within_the_stated_band(tmp_path):
    jacobi = run_scenario(two_auh(tmp_path, "j", algorithm="jacobi"), tmp_path / "j")
    seidel = run_scenario(two_auh(tmp_path, "gs", algorithm="gauss-seidel"), tmp_path / "gs")
    assert jacobi.complete and seidel.complete
    a, b = jacobi.table(), seidel.table()
    after = a["time"] > 20.0
    for agent in ("port", "starboard"):
        for j in range(6):
            column = f"{agent}_plant.eta[{j + 1}]"
            # band: 1e-4 m (rad) after t_f; the transient differs by the one-step delay of Jacobi
            assert np.abs(a[column] - b[column])[after].max() < 1e-4, column
        for s in (jacobi.summary, seidel.summary):
            assert max(s["agents"][agent]["max_abs_error_after_tf"]) < 0.1  # inside beta_inf


def test_runs_are_deterministic(tmp_path):
    scenario = two_auh(tmp_path, "d", stop_time=6.0)
    first = run_scenario(scenario, tmp_path / "one")
    second = run_scenario(scenario, tmp_path / "two")
    assert (tmp_path / "one" / "results.csv").read_bytes() == (tmp_path / "two" / "results.csv").read_bytes()
    assert first.summary["agents"] == second.summary["agents"]


def test_a_failing_plant_ends_with_exit_1_and_a_valid_partial_table(tmp_path, capsys):
    raw = tomllib.loads(TWO.read_text())
    raw["plant"] = {"parameters": {"theta_limit": 0.002}}  # pitch limit 0.11 deg: reached in the transient
    path = tmp_path / "fail.toml"
    path.write_text(tomlw.dumps(raw))
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--no-plots"]) == 1
    printed = capsys.readouterr()
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["complete"]
    assert "_plant: fmi2DoStep" in summary["error"] and "pitch angle" in summary["error"]
    assert "at t = " in summary["error"] and "INCOMPLETE" in printed.out
    table = read_table(out / "results.csv")
    assert 0 < table["time"][-1] < 30.0
    # the plant failed inside a step, where the instances disagree on the time: the table ends at
    # its last output row at or before the last completed step (output interval 0.05 s)
    assert summary["time_reached"] - 0.05 - 1e-9 <= table["time"][-1] <= summary["time_reached"] + 1e-9
    assert all(np.all(np.isfinite(v)) for v in table.values())
    assert np.all(np.diff(table["time"]) > 0)


def test_ctrl_c_keeps_the_results(tmp_path):
    def interrupt(k, t):
        if k == 123:
            raise KeyboardInterrupt

    result = run_scenario(two_auh(tmp_path, "i"), tmp_path / "i", progress=interrupt)
    assert result.exit_code == 1 and result.outcome.interrupted
    assert result.summary["error"].startswith("interrupted") and not result.summary["complete"]
    table = result.table()
    assert table["time"][-1] == pytest.approx(1.23)


@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize("frozen_before", [False, True], ids=["nothing-frozen", "frozen-by-the-process"])
def test_a_run_leaves_the_garbage_collector_as_it_found_it(tmp_path, monkeypatch, workers, frozen_before):
    """Initialization pauses the collector and freezes what is alive after it, for the run (D64); the
    close undoes both. A process that had frozen objects itself keeps exactly those frozen."""
    during = []
    run = ExecutionBase.run

    def spy(self, *args, **kwargs):
        during.append((gc.isenabled(), gc.get_freeze_count()))
        return run(self, *args, **kwargs)

    monkeypatch.setattr(ExecutionBase, "run", spy)
    if frozen_before:
        gc.freeze()
    before = gc.get_freeze_count()
    try:
        result = run_scenario(two_auh(tmp_path, "gc", stop_time=0.2, workers=workers), tmp_path / "gc")
        assert result.complete and gc.isenabled() and during[0][0] is True
        if frozen_before:  # nothing more frozen, nothing unfrozen (the count falls as frozen objects go)
            assert 0 < during[0][1] <= before and 0 < gc.get_freeze_count() <= before
        else:
            assert before == 0 and during[0][1] > 0 and gc.get_freeze_count() == 0
    finally:
        gc.unfreeze()


def test_runs_one_after_another_in_a_process_do_not_keep_the_earlier_ones(tmp_path, monkeypatch):
    """gc.freeze takes every tracked object, unreachable cycles included: each initialization collects
    first, so a process that runs case after case keeps at most the last run's instances."""
    from orchestrator.master import slave as slave_module

    alive = weakref.WeakSet()
    init = slave_module.Slave.__init__

    def spy(self, *args, **kwargs):
        init(self, *args, **kwargs)
        alive.add(self)

    monkeypatch.setattr(slave_module.Slave, "__init__", spy)
    scenario = two_auh(tmp_path, "again", stop_time=0.05)
    counts = []
    for run in range(4):
        assert run_scenario(scenario, tmp_path / f"again{run}").complete
        counts.append(len(alive))
    assert counts[-1] <= 2 * counts[0], counts  # (a leader and two pairs: 5 a run; 20 when nothing is collected)


def test_the_collector_pause_restores_what_it_found_also_after_an_error():
    assert gc.isenabled()
    with pytest.raises(RuntimeError):
        with collection_paused():
            assert not gc.isenabled()
            with collection_paused():
                assert not gc.isenabled()
            assert not gc.isenabled()  # the inner block found it off and leaves it off
            raise RuntimeError("boom")
    assert gc.isenabled()
    gc.disable()
    try:
        with collection_paused():
            pass
        assert not gc.isenabled()  # found off, left off
    finally:
        gc.enable()


def test_python_api_takes_a_scenario_object(tmp_path):
    raw = tomllib.loads(TWO.read_text())
    raw["simulation"]["stop_time"] = 1.0
    result = run_scenario(parse_scenario(copy.deepcopy(raw), TWO), tmp_path / "api")
    assert result.exit_code == 0 and result.complete
    assert result.table()["time"][-1] == pytest.approx(1.0)
    assert set(result.summary["agents"]) == {"port", "starboard"}


@pytest.mark.parametrize("argv, code", [
    (["--help"], 0),
    (["validate", "no_such_scenario.toml"], 2),
    (["run", str(TWO), "--workers", "0"], 2),
    (["run", str(TWO), "--stop-time", "0.05", "--no-plots", "--out", "run"], 0),
])
def test_the_console_script_ends_with_the_command_s_exit_code(tmp_path, argv, code):
    """``orchestrator.cli:entry`` (the installed ``auh-formation``) runs the exit handlers, then
    ``os._exit`` (D51): the code is the command's, the streams are flushed, no traceback."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", *argv], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == code, done.stderr
    assert "Traceback" not in done.stderr
    if code == 2:
        assert done.stderr.strip().count("\n") == 0 and done.stderr.strip()  # one line, flushed
    if argv[0] == "run" and code == 0:
        summary = json.loads((tmp_path / "run" / "summary.json").read_text())
        assert summary["complete"] and "violations" in done.stdout  # the printed result reached the pipe
