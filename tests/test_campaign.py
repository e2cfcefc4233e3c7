"""Campaigns (issue 13): scenario overrides, sweep files, the Dask engine, resume, the build lock.

The cluster tests run a 4-case sweep of ``two_auh`` shortened to 0.5 s: one axis (the
starboard AUH's initial x, 20 m or 26 m; 26 m puts its initial error of 6 m outside the
funnel beta_0 = 5 m, so those cases fail at initialization) times two Monte Carlo runs
drawing the disturbance gain.
"""

from __future__ import annotations

import collections
import csv
import io
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from orchestrator.campaigns import campaign
from orchestrator.cli import main
from orchestrator.runner import run_scenario
from orchestrator.formation.scenario import ScenarioError, load_scenario, parse_path, with_overrides
from orchestrator.campaigns.sweep_file import SweepError, case_seed, expand, load_sweep

ROOT = Path(__file__).resolve().parents[1]
TWO_AUH = ROOT / "scenarios" / "two_auh.toml"
BIN = Path(sys.executable).parent
SWEEP = f"""
base = "{TWO_AUH}"
[overrides]
"simulation.stop_time" = 0.5
[[axes]]
path = "agents[1].eta0[0]"
values = [20.0, 26.0]
[monte_carlo]
runs = 2
seed = 11
[[monte_carlo.draw]]
path = "plant.parameters.disturbance_gain"
distribution = "uniform"
low = 0.0
high = 2.0
"""


def write(folder: Path, text: str, name: str = "sweep.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def read_csv(path: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


def deterministic(path: Path) -> str:
    """campaign.csv without its last column (wall_time)."""
    return "\n".join(line.rsplit(",", 1)[0] for line in path.read_text().splitlines())


# -- with_overrides ------------------------------------------------------------
@pytest.mark.parametrize("path, value, read", [
    ("simulation.stop_time", 1.5, lambda s: s.stop_time),
    ("controller.parameters.Gamma", 0.2, lambda s: s.controller_parameters["Gamma"]),
    ("agents[1].eta0[0]", 21.5, lambda s: s.agents[1].eta0[0]),
    ("agents[0].eta0", [20.0, -31.5, 0.0, 0.0, 0.0, 0.1], lambda s: list(s.agents[0].eta0)),
    ("plant.parameters.disturbance_gain", 0.5, lambda s: s.plant_parameters["disturbance_gain"]),
    ("simulation.algorithm", "gauss-seidel", lambda s: s.algorithm),
])
def test_with_overrides_sets_the_field(path, value, read):
    base = load_scenario(TWO_AUH)
    changed = with_overrides(base, {path: value})
    assert read(changed) == value
    assert base.raw == load_scenario(TWO_AUH).raw  # the base is untouched (deep copy)
    assert changed.hash != base.hash


@pytest.mark.parametrize("path, message", [
    ("agents[2].eta0", "agents[2] does not exist (the array has 2 items)"),
    ("agents[0].eta0[6]", "agents[0].eta0[6] does not exist (the array has 6 items)"),
    ("agents.eta0", "agents is a value, not a table"),
    ("simulation.stop_time.x", "simulation.stop_time is a value, not a table"),
    ("simulation..stop_time", "expected a dotted path"),
    ("simulation.stop-time", "simulation.stop-time: unknown key"),
    ("simulation.stop_tme", "simulation.stop_tme: unknown key"),
    ("controller.paramters.Gamma", "controller.paramters: unknown key"),
])
def test_with_overrides_bad_path_names_it(path, message):
    with pytest.raises(ScenarioError, match=None) as err:
        with_overrides(load_scenario(TWO_AUH), {path: 1.0})
    assert message in str(err.value)


@pytest.mark.parametrize("path, steps", [
    ("a.b", ["a", "b"]), ("agents[3].eta0[1]", ["agents", 3, "eta0", 1]), ("x[0][2]", ["x", 0, 2]),
])
def test_parse_path(path, steps):
    assert parse_path(path) == steps


# -- sweep files ---------------------------------------------------------------
def test_expand_grid_order_seeds_and_draws(tmp_path):
    sweep = load_sweep(write(tmp_path, SWEEP + """
[[axes]]
path = "controller.parameters.Gamma"
values = [0.01, 0.1, 1.0]
[[monte_carlo.draw]]
path = "agents[0].eta0[1]"
distribution = "normal"
mean = 0.0
std = 0.25
mode = "add"
"""))
    cases = expand(sweep, load_scenario(TWO_AUH).raw)
    assert [c.id for c in cases] == [f"c{i:04d}" for i in range(12)]
    # grid first axis slowest, then the replicates
    assert [(c.values["agents[1].eta0[0]"], c.values["controller.parameters.Gamma"]) for c in cases[::2]] == [
        (20.0, 0.01), (20.0, 0.1), (20.0, 1.0), (26.0, 0.01), (26.0, 0.1), (26.0, 1.0)]
    # the seed of case i, by hand from SeedSequence
    assert [c.seed for c in cases] == [int(np.random.SeedSequence(11, spawn_key=(1, i)).generate_state(1)[0])
                                       for i in range(12)]
    assert len({c.seed for c in cases}) == 12
    # run r draws from SeedSequence(11, spawn_key=(0, r)) in file order; "add" adds the base value -31
    for c in cases:
        rng = np.random.default_rng(np.random.SeedSequence(11, spawn_key=(0, c.index % 2)))
        assert c.values["plant.parameters.disturbance_gain"] == rng.uniform(0.0, 2.0)
        assert c.values["agents[0].eta0[1]"] == -31.0 + rng.normal(0.0, 0.25)
        assert c.overrides["simulation.stop_time"] == 0.5
    assert expand(sweep, load_scenario(TWO_AUH).raw) == cases  # same file, same cases


def test_case_seed_goes_to_the_network_table(tmp_path):
    base = write(tmp_path, TWO_AUH.read_text() + "\n[network]\nseed = 0\n", "networked.toml")
    try:
        load_scenario(base)
    except ScenarioError as err:
        if "network: unknown key" in str(err):
            pytest.skip("this branch's scenario format has no [network] table yet (issue of the network branch)")
        raise
    plan = campaign.plan_campaign(write(tmp_path, SWEEP.replace(str(TWO_AUH), str(base))))
    assert [plan.scenarios[c.id].raw["network"]["seed"] for c in plan.cases] == [c.seed for c in plan.cases]


def test_no_network_table_no_seed_override(tmp_path):
    plan = campaign.plan_campaign(write(tmp_path, SWEEP))
    assert all("network" not in plan.scenarios[c.id].raw for c in plan.cases)


def test_case_seed_depends_on_campaign_seed_and_index():
    seeds = {case_seed(s, i) for s in (0, 1) for i in range(50)}
    assert len(seeds) == 100


def test_the_documented_sweep_file_plans(tmp_path):
    """docs/campaigns.md's example sweep file, as printed, is a valid campaign: 3 x 2 grid points
    times 50 Monte Carlo runs, every case's scenario checked (a top-level seed next to
    [monte_carlo] was once in it, which the parser refuses)."""
    text = (ROOT / "docs" / "campaigns.md").read_text()
    example = text.split("## The sweep file", 1)[1].split("```toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "sweeps").mkdir()
    (tmp_path / "scenarios").symlink_to(ROOT / "scenarios")
    sweep = tmp_path / "sweeps" / "gain_grid.toml"
    sweep.write_text(example)
    plan = campaign.plan_campaign(sweep)
    assert len(plan.cases) == 3 * 2 * 50
    assert {c.overrides["controller.parameters.Gamma"] for c in plan.cases} == {0.001, 0.01, 0.1}


BAD_SWEEPS = [
    ("no base", "[[axes]]\npath='simulation.stop_time'\nvalues=[1.0]", "base: required"),
    ("missing base file", "base='nowhere.toml'\n[[axes]]\npath='simulation.stop_time'\nvalues=[1.0]", "base: no scenario file"),
    ("not toml", "base = ", "not valid TOML"),
    ("unknown key", "{base}\nstop_time = 3\n[[axes]]\npath='simulation.stop_time'\nvalues=[1.0]", "stop_time: unknown key"),
    ("misspelt axes", "{base}\naxis = 3", "axis: unknown key; did you mean 'axes'?"),
    ("too many cases", "{base}\n" + "".join(f"[[axes]]\npath='agents[0].eta0[{j}]'\nvalues={list(range(10))}\n" for j in range(6)),
     "10 x 10 x 10 x 10 x 10 x 10 = 1000000 cases (axes, then Monte Carlo runs) is more than the 100000"),
    ("nothing swept", "{base}", "axes: a sweep needs at least one"),
    ("empty values", "{base}\n[[axes]]\npath='simulation.stop_time'\nvalues=[]", "axes[0].values: expected a non-empty"),
    ("bad path", "{base}\n[[axes]]\npath='controller..Gamma'\nvalues=[1.0]", "axes[0].path"),
    ("unknown scenario key", "{base}\n[[axes]]\npath='controller.paramters.Gamma'\nvalues=[1.0]",
     "case c0000 (controller.paramters.Gamma = 1.0)"),
    ("unknown parameter", "{base}\n[[axes]]\npath='controller.parameters.Gama'\nvalues=[0.1, 0.2]",
     "'Gama' is not a parameter"),
    ("bad value type", "{base}\n[[axes]]\npath='simulation.stop_time'\nvalues=[1.0, 'long']",
     "case c0001 (simulation.stop_time = 'long')"),
    ("index past the agents", "{base}\n[[axes]]\npath='agents[2].eta0[0]'\nvalues=[1.0]", "agents[2] does not exist (the array has 2 items)"),
    ("stop time off the grid", "{base}\n[[axes]]\npath='simulation.stop_time'\nvalues=[0.5, 0.505]",
     "case c0001 (simulation.stop_time = 0.505)"),
    ("mc without seed", "{base}\n[monte_carlo]\nruns=3\n[[monte_carlo.draw]]\npath='simulation.stop_time'\n"
     "distribution='choice'\nvalues=[1.0]", "monte_carlo.seed: required"),
    ("mc zero runs", "{base}\n[monte_carlo]\nruns=0\nseed=1", "monte_carlo.runs: expected a whole number >= 1"),
    ("unknown distribution", "{base}\n[monte_carlo]\nruns=2\nseed=1\n[[monte_carlo.draw]]\npath='simulation.stop_time'\n"
     "distribution='gauss'", "monte_carlo.draw[0].distribution: 'gauss' is not one of"),
    ("uniform reversed", "{base}\n[monte_carlo]\nruns=2\nseed=1\n[[monte_carlo.draw]]\npath='plant.parameters.disturbance_gain'\n"
     "distribution='uniform'\nlow=2.0\nhigh=1.0", "monte_carlo.draw[0].high: must exceed low"),
    ("normal without std", "{base}\n[monte_carlo]\nruns=2\nseed=1\n[[monte_carlo.draw]]\npath='plant.parameters.disturbance_gain'\n"
     "distribution='normal'\nmean=1.0", "monte_carlo.draw[0].std: required"),
    ("add on a missing field", "{base}\n[monte_carlo]\nruns=2\nseed=1\n[[monte_carlo.draw]]\n"
     "path='controller.parameters.Gamma'\ndistribution='uniform'\nlow=0.0\nhigh=1.0\nmode='add'", "mode = \"add\" needs"),
    ("swept twice", "{base}\n[[axes]]\npath='simulation.stop_time'\nvalues=[1.0]\n[monte_carlo]\nruns=2\nseed=1\n"
     "[[monte_carlo.draw]]\npath='simulation.stop_time'\ndistribution='choice'\nvalues=[1.0]", "is swept twice"),
    ("two seeds", "{base}\nseed=3\n[monte_carlo]\nruns=2\nseed=1\n[[monte_carlo.draw]]\npath='simulation.stop_time'\n"
     "distribution='choice'\nvalues=[1.0]", "seed: give the campaign seed once"),
    ("name up a folder", "name='../evil'\n{base}\n[[axes]]\npath='simulation.stop_time'\nvalues=[1.0]",
     "name: '../evil' names the campaign folder"),
    ("absolute name", "name='/tmp/elsewhere'\n{base}\n[[axes]]\npath='simulation.stop_time'\nvalues=[1.0]",
     "name: '/tmp/elsewhere' names the campaign folder"),
    ("empty name", "name=''\n{base}\n[[axes]]\npath='simulation.stop_time'\nvalues=[1.0]", "name: '' names the campaign folder"),
    ("initial pitch", "{base}\n[[axes]]\npath='agents[0].eta0[4]'\nvalues=[2.0]", "initial pitch"),
    ("parallel cases", "{base}\n[overrides]\n\"simulation.workers\" = 2\n[[axes]]\npath='simulation.stop_time'\n"
     "values=[1.0]", "case c0000 (simulation.stop_time = 1.0): simulation.workers: 2, but a campaign runs each case "
     "in one process"),
]


@pytest.mark.parametrize("label, text, message", BAD_SWEEPS, ids=[b[0] for b in BAD_SWEEPS])
def test_bad_sweep_file_exit_2_names_the_field(tmp_path, capsys, label, text, message):
    path = write(tmp_path, text.replace("{base}", f'base = "{TWO_AUH}"'))
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "out" / "campaign.csv").exists()


@pytest.mark.parametrize("args, message", [
    (["--workers", "0"], "--workers: 0 must be >= 1"),
    (["--resume"], "--resume:"),
])
def test_bad_flags_exit_2(tmp_path, capsys, args, message):
    path = write(tmp_path, SWEEP)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), *args]) == 2
    assert message in capsys.readouterr().err


def test_bad_scheduler_address_leaves_no_campaign(tmp_path, capsys):
    path = write(tmp_path, SWEEP)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:port"]) == 2
    err = capsys.readouterr().err
    assert "--scheduler: 'tcp://127.0.0.1:port' is not an address" in err and "Traceback" not in err
    assert not (tmp_path / "out" / "campaign.json").exists()


def test_existing_campaign_is_not_overwritten(tmp_path, capsys):
    path = write(tmp_path, SWEEP)
    write(tmp_path, "id,status\nc0000,ok\n", "campaign.csv")
    assert main(["sweep", str(path), "--out", str(tmp_path)]) == 2
    assert "already holds a campaign; pass --resume" in capsys.readouterr().err
    assert (tmp_path / "campaign.csv").read_text() == "id,status\nc0000,ok\n"


def test_a_folder_of_other_files_is_not_a_campaign_folder(tmp_path, capsys):
    path = write(tmp_path, SWEEP)  # the sweep file itself is in the folder
    assert main(["sweep", str(path), "--out", str(tmp_path)]) == 2
    assert "already holds files that are not a campaign; give a new or empty folder" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_metrics_from_a_hand_made_summary():
    agent = {"t_f": 20.0, "max_abs_error": [1.0, 2, 3, 4, 5, 6], "max_abs_error_after_tf": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
             "switch_time": 82.84, "funnel_violations": 1}
    other = {**agent, "max_abs_error_after_tf": [0.3, 0.1, 0.3, 0.0, 0.9, 0.1], "switch_time": None,
             "funnel_violations": 2}
    summary = {"time_reached": 30.0, "agents": {"a": agent, "b": other}, "network": {"drops": 3, "links": {"ab": 0.5}}}
    m = campaign.metrics(summary)
    assert_allclose([m[f"e_tf_{j}"] for j in range(1, 7)], [0.3, 0.2, 0.3, 0.4, 0.9, 0.6], rtol=0, atol=0)
    assert (m["funnel_violations"], m["switch_time"], m["network.drops"], m["network.links.ab"]) == (3, 82.84, 3, 0.5)
    early = campaign.metrics({**summary, "time_reached": 19.0})
    assert early["e_tf_1"] is None and early["e_max_6"] == 6


@pytest.mark.parametrize("samples, x, F", [
    ([3.0, 1.0, 2.0], [1.0, 2.0, 3.0], [1 / 3, 2 / 3, 1.0]),
    ([0.5, float("nan"), 0.5, 0.25], [0.25, 0.5, 0.5], [1 / 3, 2 / 3, 1.0]),
    ([float("nan")], [], []),
])
def test_empirical_cdf(samples, x, F):
    from orchestrator.campaigns.campaign_plots import empirical_cdf

    got_x, got_F = empirical_cdf(samples)
    assert_allclose(got_x, x, rtol=0, atol=0)
    assert_allclose(got_F, F, rtol=1e-15)


@pytest.mark.parametrize("row, e_pos, e_att", [
    ({"status": "ok", "e_tf_1": 0.1, "e_tf_2": 0.3, "e_tf_3": 0.2, "e_tf_4": 0.01, "e_tf_5": 0.0, "e_tf_6": 0.02}, 0.3, 0.02),
    ({"status": "failed", "e_tf_1": 0.1, "e_tf_2": 0.3, "e_tf_3": 0.2, "e_tf_4": 0.01, "e_tf_5": 0.0, "e_tf_6": 0.02},
     math.nan, math.nan),
    ({"status": "ok", "e_tf_1": None, "e_tf_2": None, "e_tf_3": None, "e_tf_4": None, "e_tf_5": None, "e_tf_6": None},
     math.nan, math.nan),
])
def test_plot_metrics(row, e_pos, e_att):
    from orchestrator.campaigns.campaign_plots import metric

    assert_allclose([metric(row, "e_pos"), metric(row, "e_att")], [e_pos, e_att], rtol=0, atol=0)


# -- the Dask engine ---------------------------------------------------------------
@pytest.fixture(scope="module")
def local_campaign(tmp_path_factory):
    """The 4-case sweep on a LocalCluster of 2 worker processes, through the command line."""
    folder = tmp_path_factory.mktemp("local")
    path = write(folder, SWEEP)
    code = main(["sweep", str(path), "--out", str(folder / "out"), "--workers", "2"])
    return path, folder / "out", code


@pytest.mark.scenario
def test_local_cluster_equals_sequential_runs(local_campaign, tmp_path):
    path, out, code = local_campaign
    assert code == 1  # two cases failed
    rows = read_csv(out / "campaign.csv")
    assert [r["status"] for r in rows] == ["ok", "ok", "failed", "failed"]
    base = load_scenario(TWO_AUH)
    for case, row in zip(expand(load_sweep(path), base.raw), rows):
        assert row["seed"] == str(case.seed)
        summary = json.loads((out / "cases" / case.id / "summary.json").read_text())
        assert summary["campaign"]["status"] == row["status"]
        assert not (out / "cases" / case.id / "results.csv").exists()  # no --keep-tables
        if row["status"] != "ok":
            continue
        # the reference: the same case run sequentially in this process
        ref = run_scenario(with_overrides(base, case.overrides), out_dir=tmp_path / case.id).summary
        e_max = np.max([a["max_abs_error"] for a in ref["agents"].values()], axis=0)
        assert_allclose([float(row[f"e_max_{j}"]) for j in range(1, 7)], e_max, rtol=0, atol=0)
        assert summary["agents"] == ref["agents"]
    # a worker process runs several cases in a row (FMU instances freed, libraries kept loaded)
    workers = collections.Counter(json.loads(p.read_text())["campaign"]["worker"] for p in out.glob("cases/*/summary.json"))
    assert len(workers) <= 2 and max(workers.values()) >= 2
    assert {p.name for p in out.glob("*.png")} >= {"e_pos_distribution.png", "e_att_distribution.png",
                                                   "e_pos_vs_agents_1__eta0_0.png"}


@pytest.mark.scenario
def test_failing_case_is_recorded_and_the_others_run(local_campaign):
    _, out, _ = local_campaign
    rows = read_csv(out / "campaign.csv")
    for row in rows[2:]:
        assert "agents[1].eta0: the initial error of starboard in DOF 1 is |e1| = 6" in row["error"]
        assert row["e_max_1"] == "" and row["agents[1].eta0[0]"] == "26.0"
        assert json.loads((out / "cases" / row["id"] / "summary.json").read_text())["complete"] is False
    assert all(r["error"] == "" and float(r["e_max_1"]) > 0 for r in rows[:2])


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, proc: subprocess.Popen, seconds: float = 300.0) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        assert proc.poll() is None, "dask scheduler exited"
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return
        except OSError:
            time.sleep(0.1)
    raise TimeoutError(f"dask scheduler not listening on port {port} after {seconds} s")


@pytest.fixture
def dask_cluster(tmp_path):
    """A real ``dask scheduler`` and two ``dask worker`` processes (torn down even on failure)."""
    port = free_port()
    env = dict(os.environ, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="0")
    procs = []
    try:
        logs = [open(tmp_path / f"dask{i}.log", "w") for i in range(3)]
        procs.append(subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                       "--dashboard-address", ":0"], stdout=logs[0], stderr=logs[0], env=env))
        address = f"tcp://127.0.0.1:{port}"
        wait_for_port(port, procs[0])  # the sweep's client gives a scheduler 15 s; a loaded machine may need more
        for i in (1, 2):
            procs.append(subprocess.Popen([str(BIN / "dask"), "worker", address, "--nthreads", "1", "--nworkers", "1",
                                           "--no-dashboard", "--local-directory", str(tmp_path / f"w{i}")],
                                          stdout=logs[i], stderr=logs[i], env=env))
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.mark.scenario
def test_scheduler_gives_the_same_table(local_campaign, dask_cluster, tmp_path):
    path, local_out, _ = local_campaign
    out = tmp_path / "remote"
    proc = subprocess.run([str(BIN / "auh-formation"), "sweep", str(path), "--out", str(out), "--scheduler", dask_cluster,
                           "--keep-tables"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1, proc.stderr
    assert "dashboard: http" in proc.stderr and "cases: 2 done, 2 failed, 0 left of 4" in proc.stderr
    # same sweep, same seeds: the same table byte for byte, apart from the wall time column
    assert deterministic(out / "campaign.csv") == deterministic(local_out / "campaign.csv")
    table = (out / "cases" / "c0000" / "results.csv").read_text().splitlines()
    assert table[0].startswith("time,") and len(table) == 1 + 11  # 0.5 s at output_interval 0.05 s


def interrupt_after_a_case(cmd: list[str], out: Path, whole_group: bool = False) -> tuple[int, str]:
    """Run a sweep command and send it SIGINT once a case's summary is in ``out`` (with
    ``whole_group``, to its whole process group, as a terminal's Ctrl-C does); its exit code and stderr."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=whole_group)
    try:
        deadline = time.monotonic() + 600
        while not list(out.glob("cases/*/summary.json")) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        assert proc.poll() is None, proc.communicate()[1]  # still running: the interrupt comes mid-campaign
        if whole_group:
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=600)
    finally:
        proc.kill()
    return proc.returncode, stderr


@pytest.mark.scenario
def test_interrupt_then_resume(tmp_path):
    # cases of 5 s simulated: the interrupt, sent once the first case's summary is written, lands while
    # a later case still runs (with 0.5 s cases the worker had sometimes finished them all by then)
    path = write(tmp_path, SWEEP.replace('"simulation.stop_time" = 0.5', '"simulation.stop_time" = 5.0'))
    out, reference = tmp_path / "out", tmp_path / "reference"
    cmd = [str(BIN / "auh-formation"), "sweep", str(path), "--out", str(out), "--workers", "1", "--no-plots"]
    done = subprocess.run([*cmd[:4], str(reference), "--workers", "2", "--no-plots"], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 1, done.stderr  # two cases fail
    returncode, stderr = interrupt_after_a_case(cmd, out)
    assert returncode == 1, stderr
    rows = read_csv(out / "campaign.csv")
    finished = [r for r in rows if r["status"] in ("ok", "failed")]
    assert 1 <= len(finished) < 4 and {r["status"] for r in rows} >= {"interrupted"}, stderr
    before = {r["id"]: r["wall_time"] for r in finished}

    # a changed sweep file is refused
    changed = write(tmp_path, path.read_text().replace("seed = 11", "seed = 12"), "changed.toml")
    proc2 = subprocess.run([str(BIN / "auh-formation"), "sweep", str(changed), "--out", str(out), "--resume"],
                           capture_output=True, text=True, timeout=600)
    assert proc2.returncode == 2 and "--resume: the sweep file changed" in proc2.stderr

    proc3 = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=600)
    assert proc3.returncode == 1, proc3.stderr  # the two failing cases
    assert f"({len(finished)} done before)" in proc3.stderr
    rows = read_csv(out / "campaign.csv")
    assert {r["id"]: r["wall_time"] for r in rows if r["id"] in before} == before  # not run again
    assert deterministic(out / "campaign.csv") == deterministic(reference / "campaign.csv")


@pytest.mark.scenario
def test_ctrl_c_in_a_terminal_prints_no_worker_tracebacks(tmp_path):
    """A terminal's Ctrl-C reaches the whole process group: the command ends as for its own
    interrupt (exit 1, the table written), and the LocalCluster's workers, which ignore it
    (orchestrator.campaigns.worker_setup), print no KeyboardInterrupt tracebacks."""
    path = write(tmp_path, f'base = "{ROOT / "scenarios" / "two_auh.toml"}"\n[overrides]\n"simulation.stop_time" = 30.0\n'
                           '[[axes]]\npath = "controller.parameters.Gamma"\nvalues = [0.001, 0.002, 0.004, 0.008]\n')
    out = tmp_path / "out"
    cmd = [str(BIN / "auh-formation"), "sweep", str(path), "--out", str(out), "--workers", "2", "--no-plots"]
    returncode, stderr = interrupt_after_a_case(cmd, out, whole_group=True)
    assert returncode == 1 and "interrupted; finished cases kept" in stderr, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert {r["status"] for r in read_csv(out / "campaign.csv")} >= {"ok", "interrupted"}


def _sigint_handler():
    return signal.getsignal(signal.SIGINT) == signal.SIG_IGN


def test_the_local_cluster_s_workers_leave_ctrl_c_to_the_command():
    with campaign.engine(2, None, lambda text: None) as client:
        assert list(client.run(_sigint_handler).values()) == [True, True]


def die_on_first_case(job: dict) -> dict:
    """A task that kills its worker process for the case with the largest initial x."""
    if job["raw"]["agents"][1]["eta0"][0] == 26.0:
        os._exit(3)
    return campaign.run_case(job)


@pytest.mark.scenario
def test_dead_worker_is_replaced_and_its_case_retried_once(tmp_path):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module
    path = write(tmp_path, SWEEP.replace("runs = 2", "runs = 1"))
    messages = []
    result = campaign.run_campaign(path, tmp_path / "out", workers=2, plots=False, log=messages.append,
                                   task=die_on_first_case)
    assert [r["status"] for r in result.rows] == ["ok", "failed"]
    assert "KilledWorker" in result.rows[1]["error"] and "(attempts: 2)" in result.rows[1]["error"]
    retried = [m for m in messages if "retrying once" in m]
    # the dying case is retried once; a case queued on the same worker may be lost with it and retried too
    assert any(m.startswith(result.rows[1]["id"]) for m in retried) and len(retried) <= 2


@pytest.mark.scenario
def test_a_case_written_just_before_ctrl_c_is_kept_as_finished(tmp_path, monkeypatch):
    """The Ctrl-C can land between a case's summary.json and its row in campaign.csv: the row
    must still say the case finished (its summary is complete on disk), so --resume skips it."""
    write_case = campaign._write_case

    def then_ctrl_c(out, case, result):
        record = write_case(out, case, result)
        raise KeyboardInterrupt  # as the signal would, before the table knows the case

    monkeypatch.setattr(campaign, "_write_case", then_ctrl_c)
    path = write(tmp_path, SWEEP.replace("runs = 2", "runs = 1"))
    result = campaign.run_campaign(path, tmp_path / "out", workers=1, plots=False, log=lambda text: None)
    assert result.interrupted and result.exit_code == 1
    rows = read_csv(tmp_path / "out" / "campaign.csv")
    assert [r["status"] for r in rows] == [result.rows[0]["status"], "interrupted"]
    assert rows[0]["status"] in ("ok", "failed") and rows[0]["wall_time"] != ""


def _pace() -> dict:
    import dask
    import distributed  # noqa: F401 (registers its defaults)

    return {key: dask.config.get(key) for key in campaign.LOCAL_CLUSTER_PACE}


def test_the_local_cluster_s_workers_run_at_the_campaign_s_pace():
    """D54: the settings reach the worker processes the command starts (their config comes from
    the nanny), and do not outlive the engine in this process."""
    before = _pace()
    with campaign.engine(2, None, lambda text: None) as client:
        paces = client.run(_pace)
    assert len(paces) == 2 and all(p == campaign.LOCAL_CLUSTER_PACE for p in paces.values())
    assert _pace() == before != campaign.LOCAL_CLUSTER_PACE


PRE_SPAWN = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "MALLOC_TRIM_THRESHOLD_")


def _environ(pid: int) -> dict:
    raw = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    return dict(item.decode().split("=", 1) for item in raw if b"=" in item)


def _worker_process() -> dict:
    from threadpoolctl import threadpool_info

    from orchestrator.campaigns.worker_setup import SAFE_PATH_ADDED

    parent = Path(f"/proc/{os.getppid()}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    return {"parent": parent, "ppid": os.getppid(), "safe_path": os.environ.get("PYTHONSAFEPATH"),
            "marker": os.environ.get(SAFE_PATH_ADDED),
            "blas_threads": sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})}


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="reads process details from /proc")
def test_the_local_cluster_s_workers_fork_from_a_warm_fork_server(monkeypatch):
    """D55: the workers are children of the fork server start_fork_server started (not spawned
    interpreters, nor a server Dask starts itself), whose environment had Dask's pre-spawn
    variables when it imported numpy (BLAS on one thread, as a spawned worker has it) and no
    current folder on the path; this process's environment is left as it was, and the workers
    drop the server's PYTHONSAFEPATH."""
    import multiprocessing.forkserver

    for key in PRE_SPAWN:
        monkeypatch.delenv(key, raising=False)
    user_safe_path = os.environ.get("PYTHONSAFEPATH")
    before = dict(os.environ)
    assert campaign.start_fork_server()
    assert dict(os.environ) == before
    server = multiprocessing.forkserver._forkserver._forkserver_pid
    env = _environ(server)
    assert env.get("OPENBLAS_NUM_THREADS") == "1" and env.get("PYTHONSAFEPATH") == (user_safe_path or "1"), env
    with campaign.engine(2, None, lambda text: None) as client:
        workers = list(client.run(_worker_process).values())
    assert len(workers) == 2
    for worker in workers:
        assert worker["ppid"] == server and "from multiprocessing.forkserver import main" in worker["parent"], worker
        assert worker["blas_threads"] in ([], [1]), worker
        assert worker["safe_path"] == user_safe_path and worker["marker"] is None, worker


SHADOW_CHECK = """
import os, sys
from orchestrator.campaigns import campaign

def where():
    import sys
    return sys.modules["orchestrator"].__file__

if __name__ == "__main__":
    with campaign.engine(1, None, print) as client:
        print("worker:", list(client.run(where).values())[0], flush=True)
    os._exit(0)
"""


@pytest.mark.skipif(sys.version_info >= (3, 12, 8) or not hasattr(os, "fork"),
                    reason="Python 3.11's fork server puts the current folder first on its path")
def test_a_package_in_the_current_folder_does_not_shadow_ours_in_the_workers(tmp_path):
    """The fork server imports its preloads at start; on Python 3.11 with the current folder first
    on its path, a folder named ``orchestrator`` there replaced this package in every worker (D55)."""
    (tmp_path / "script").mkdir()
    (tmp_path / "script" / "check.py").write_text(SHADOW_CHECK)
    (tmp_path / "cwd" / "orchestrator").mkdir(parents=True)
    (tmp_path / "cwd" / "orchestrator" / "__init__.py").write_text("")
    proc = subprocess.run([sys.executable, str(tmp_path / "script" / "check.py")], cwd=tmp_path / "cwd",
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"worker: {ROOT / 'orchestrator' / '__init__.py'}" in proc.stdout, proc.stdout + proc.stderr[-3000:]


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="reads the parent's command line from /proc")
def test_without_a_fork_server_the_workers_are_spawned(monkeypatch):
    """D55's fallback: if the fork server cannot start, the campaign says so and spawns its
    workers (Dask's default) instead of failing."""
    import multiprocessing.forkserver

    def refuse():
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(multiprocessing.forkserver, "ensure_running", refuse)
    said = []
    with campaign.engine(1, None, said.append) as client:
        workers = list(client.run(_worker_process).values())
    assert any("no fork server" in text and "No space left" in text and "spawning" in text for text in said), said
    assert len(workers) == 1 and "from multiprocessing.forkserver import main" not in workers[0]["parent"], workers
    assert workers[0]["blas_threads"] in ([], [1]), workers


# -- the build lock ----------------------------------------------------------------
BUILD = "from orchestrator.tooling.build import build_all; import sys; build_all(sys.argv[1], names=['leader'])"


@pytest.mark.fmu
def test_two_processes_building_into_one_folder(tmp_path):
    from fmpy import read_model_description

    procs = [subprocess.Popen([sys.executable, "-c", BUILD, str(tmp_path)], stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    outputs = sorted(p.communicate(timeout=600)[0].strip() for p in procs)
    assert [p.returncode for p in procs] == [0, 0]
    # the lock serialises them: one builds, the other waits and finds it up to date
    assert outputs == ["leader.fmu: built", "leader.fmu: up to date"]
    assert read_model_description(str(tmp_path / "leader.fmu")).modelName
    assert sorted(p.name for p in tmp_path.iterdir()) == [".build-stamps.json", ".build.lock", "leader.fmu"]


@pytest.mark.parametrize("case_id", ["c0000", "c0003", "deadbeef", "g12x3-0004", "r1"])
def test_every_case_is_in_one_dask_task_group(case_id):
    """One task group: the scheduler queues the cases and gives each free worker the next one
    (a group per case assigned them all at submission; the last could wait behind a busy worker)."""
    from dask.utils import key_split

    keys = {campaign.task_key(case_id, "0123456789abcdef", attempt) for attempt in (1, 2)}
    assert len(keys) == 2  # a retry never finds the dead attempt's key
    assert {key_split(k) for k in keys} == {"run_case"}


@pytest.mark.parametrize("message, cause, dropped", [
    ("Failed to communicate with scheduler during heartbeat.", "closed", True),  # dask/distributed#7105
    ("Failed to communicate with scheduler during heartbeat.", "other", False),  # a real failure is kept
    ("Failed to communicate with scheduler during heartbeat.", None, False),
    ("Some other worker error", "closed", False),
])
def test_the_local_workers_drop_only_the_heartbeat_error_of_a_closed_scheduler(message, cause, dropped):
    import logging
    import sys as _sys

    from distributed.comm.core import CommClosedError

    from orchestrator.campaigns.worker_setup import SchedulerGone, quiet_scheduler_gone

    def record():
        error = {"closed": CommClosedError("in <TCP (closed)>: Stream is closed"), "other": OSError("timed out"),
                 None: None}[cause]
        if error is None:
            return logging.LogRecord("distributed.worker", logging.ERROR, __file__, 1, message, (), None)
        try:
            raise error
        except Exception:
            return logging.LogRecord("distributed.worker", logging.ERROR, __file__, 1, message, (), _sys.exc_info())

    assert SchedulerGone().filter(record()) is not dropped
    logger = logging.getLogger("test_worker_setup_quiet")
    quiet_scheduler_gone(logger)
    quiet_scheduler_gone(logger)  # once
    assert sum(isinstance(f, SchedulerGone) for f in logger.filters) == 1
    assert bool(logger.filter(record())) is not dropped  # (a record or False since Python 3.12)
