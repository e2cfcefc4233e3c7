"""A catalogue of bad inputs over the command line (issue 9).

Every row runs ``orchestrator.cli.main(argv)`` in-process and asserts: the exit code (2 for
bad input), one line ``auh-formation: error: ...`` that names the culprit (field, flag or
path), no traceback, no half-made output folder, and that a finished run folder made before
the catalogue is still byte-identical afterwards (nothing earlier was lost or overwritten).
"""

from __future__ import annotations

import copy
import re
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest
import tomlw

from conftest import ROOT
from auh_formation.vehicles import vehicle
from orchestrator.cli import main

TWO = ROOT / "scenarios" / "two_auh.toml"
PAPER = ROOT / "scenarios" / "paper_lozenge.toml"
RAW = tomllib.loads(TWO.read_text())


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def workspace(tmp_path_factory, fmus):
    """A folder with a finished run (``finished/``), a good scenario and broken FMU files."""
    root = tmp_path_factory.mktemp("bad_inputs")
    raw = copy.deepcopy(RAW)
    raw["simulation"]["stop_time"] = 0.1
    (root / "good.toml").write_text(tomlw.dumps(raw))
    assert main(["run", str(root / "good.toml"), "--out", str(root / "finished"), "--no-plots"]) == 0
    (root / "a_file").write_text("not a folder")
    _broken_fmus(root, fmus["auh_plant"])
    _plot_folders(root)
    return root, _snapshot(root / "finished")


def _broken_fmus(root: Path, plant: Path) -> None:
    data = plant.read_bytes()
    (root / "not_a_zip.fmu").write_bytes(b"PK\x03\x04 this is not a zip archive")
    with zipfile.ZipFile(plant) as zin, zipfile.ZipFile(root / "no_binary.fmu", "w") as zno, \
            zipfile.ZipFile(root / "no_md.fmu", "w") as zmd:
        for item in zin.infolist():
            if not item.filename.startswith("binaries/"):
                zno.writestr(item, zin.read(item.filename))
            if item.filename != "modelDescription.xml":
                zmd.writestr(item, zin.read(item.filename))
        member = next(i for i in zin.infolist() if i.filename == "modelDescription.xml")
    # flip bytes inside the stored data of modelDescription.xml: its CRC no longer matches
    start = member.header_offset + 30 + len(member.filename.encode()) + len(member.extra) + 40
    corrupt = bytearray(data)
    corrupt[start:start + 8] = bytes(b ^ 0xFF for b in corrupt[start:start + 8])
    (root / "corrupt_member.fmu").write_bytes(bytes(corrupt))


def _plot_folders(root: Path) -> None:
    finished = root / "finished"
    header = (finished / "results.csv").read_text().splitlines()[0]
    cases = {
        "empty_csv": ("", None),
        "header_only": (header + "\n", None),
        "corrupt_rows": (header + "\n0.0,1.0,abc\n", None),
        "truncated_summary": ((finished / "results.csv").read_text(), (finished / "summary.json").read_text()[:200]),
        "summary_no_agents": ((finished / "results.csv").read_text(), '{"complete": true}'),
        "no_leader_column": ("time,x\n0.0,1.0\n0.1,2.0\n", None),
        "cut_off_row": ((finished / "results.csv").read_text()[:-40], None),
        "system_run": ((finished / "results.csv").read_text(), '{"complete": true, "system": {"source": "x.xml"}}'),
    }
    for name, (csv, summary) in cases.items():
        folder = root / "plots" / name
        folder.mkdir(parents=True)
        (folder / "results.csv").write_text(csv)
        if summary is not None:
            (folder / "summary.json").write_text(summary)
    (root / "plots" / "no_csv").mkdir()
    (root / "plots" / "binary_csv").mkdir()
    (root / "plots" / "binary_csv" / "results.csv").write_bytes(b"\xff\xfe\x00garbage")


# -- scenario changes ----------------------------------------------------------------
def put(*keys, value):
    def change(raw):
        d = raw
        for k in keys[:-1]:
            d = d.setdefault(k, {})
        d[keys[-1]] = value
    return change


def drop(*keys):
    def change(raw):
        d = raw
        for k in keys[:-1]:
            d = d[k]
        del d[keys[-1]]
    return change


def rename(old, new):
    def change(raw):
        raw[new] = raw.pop(old)
    return change


def agent(i, key, value):
    def change(raw):
        raw["agents"][i][key] = value
    return change


def plant(**values):
    return put("plant", "parameters", value=values)


_MA = vehicle().M_A.tolist()
_MA_BIG_ROLL = _MA[:3] + [_MA[3] + 100.0] + _MA[4:]  # keeps M = M_RB + M_A positive definite with Ix < 0

SCENARIO = [  # (id, change, expected message), all through "validate"
    ("misspelt table", rename("simulation", "simulaton"), r"simulaton: unknown table; did you mean 'simulation'"),
    ("unknown table", put("solver", value={"x": 1}), r"solver: unknown table"),
    ("misspelt key", put("simulation", "stepsize", value=0.01), r"simulation.stepsize: unknown key; did you mean 'step_size'"),
    ("stop_time missing", drop("simulation", "stop_time"), r"simulation.stop_time: is required"),
    ("stop_time text", put("simulation", "stop_time", value="30"), r"simulation.stop_time: expected a number"),
    ("stop_time before start", put("simulation", "stop_time", value=-1.0), r"simulation.stop_time: must exceed"),
    ("step_size zero", put("simulation", "step_size", value=0.0), r"simulation.step_size: must be positive"),
    ("step_size negative", put("simulation", "step_size", value=-0.01), r"simulation.step_size: must be positive"),
    ("step_size bool", put("simulation", "step_size", value=True), r"simulation.step_size: expected a number"),
    ("stop not a multiple", put("simulation", "stop_time", value=30.005), r"simulation.stop_time: .*whole number of steps"),
    ("output_interval not a multiple", put("simulation", "output_interval", value=0.015), r"simulation.output_interval"),
    ("exchange_period not a multiple", put("simulation", "exchange_period", value=0.025), r"simulation.exchange_period"),
    ("too many steps", put("simulation", "stop_time", value=2e6), r"simulation.stop_time: .*more than the 100000000"),
    ("unknown algorithm", put("simulation", "algorithm", value="rk4"), r"simulation.algorithm: 'rk4' is not one of"),
    ("scenario name with ..", put("scenario", "name", value="../../x"), r"scenario.name: '../../x' names the run folder"),
    ("scenario name with a separator", put("scenario", "name", value="a/b"), r"scenario.name: 'a/b'"),
    ("scenario name ..", put("scenario", "name", value=".."), r"scenario.name: '..'"),
    ("scenario name hidden", put("scenario", "name", value=".hidden"), r"scenario.name: '.hidden'"),
    ("scenario name empty", put("scenario", "name", value=""), r"scenario.name: ''"),
    ("scenario name backslash", put("scenario", "name", value="a\\b"), r"scenario.name"),
    ("agent name a path", agent(0, "name", "../x"), r"agents\[0\].name: '../x' must be an identifier"),
    ("agent name with a space", agent(1, "name", "a b"), r"agents\[1\].name"),
    ("duplicate agent", agent(1, "name", "port"), r"agents\[1\].name: duplicate agent name"),
    ("offset of 5", agent(0, "offset", [0.0] * 5), r"agents\[0\].offset: expected 6 numbers"),
    ("eta0 text", agent(0, "eta0", ["a"] * 6), r"agents\[0\].eta0: expected 6 numbers"),
    ("pitch at 90 deg", agent(0, "eta0", [20.0, -31.0, 0.0, 0.0, 1.6, 0.0]), r"agents\[0\].eta0: the initial pitch"),
    ("no agents", put("agents", value=[]), r"agents: needs at least one agent"),
    ("too many agents", put("agents", value=[{"name": f"a{i}", "offset": [0.0] * 6, "eta0": [0.0] * 6} for i in range(257)]),
     r"agents: 257 agents is more than the 256"),
    ("controller_nodes huge", put("fmus", "controller_nodes", value=1000000), r"fmus.controller_nodes: must be a whole number from 1 to 2000"),
    ("controller_nodes zero", put("fmus", "controller_nodes", value=0), r"fmus.controller_nodes"),
    ("controller_nodes fraction", put("fmus", "controller_nodes", value=10.5), r"fmus.controller_nodes"),
    ("fmu missing", put("fmus", "plant", value="no/such.fmu"), r"fmus.plant: no FMU at .*no/such.fmu"),
    ("graph unknown agent", put("graph", "edges", value=[["port", "nobody"]]), r"graph.edges"),
    ("graph self loop", put("graph", "edges", value=[["port", "port"]]), r"graph.edges"),
    ("graph both forms", put("graph", "adjacency", value=[[0, 1], [1, 0]]), r"graph.edges: give exactly one"),
    ("graph kind", put("graph", "kind", value="mesh"), r"graph.kind: 'mesh'"),
    ("learning mode", put("learning", "mode", value="learn"), r"learning.mode: 'learn' is not one of"),
    ("learning window reversed", put("learning", "window", value=[50.0, 20.0]), r"learning.window: needs 0 <= t_a < t_b"),
    ("experience without a file", put("learning", "mode", value="experience"), r"learning.experience_file"),
    ("experience file missing", put("learning", "experience_file", value="no/such/{name}.json"),
     r"experience_file: no file .*no/such/port.json"),
    ("parameter table value", put("controller", "parameters", value={"beta_0": {"a": 1}}), r"controller.parameters.beta_0"),
    ("beta_0 negative", put("controller", "parameters", value={"beta_0": -5.0}),
     r"beta_0\[1\]: -5.0 must exceed beta_inf\[1\] = 0.03"),
    ("parameter nan", put("controller", "parameters", value={"beta_0": float("nan")}),
     r"controller.parameters.beta_0: must be finite, got nan"),
    ("parameter array with inf", put("controller", "parameters", value={"K1": [5.0] * 5 + [float("inf")]}),
     r"controller.parameters.K1: must be finite, got \[5.0, 5.0, 5.0, 5.0, 5.0, inf\]"),
    ("table_file missing", put("leader", "parameters", value={"trajectory": "table", "table_file": "no_such.csv"}),
     r"leader.parameters.table_file: no file .*no_such.csv \(relative paths are relative to the scenario file\)"),
    ("table_file not text", put("leader", "parameters", value={"trajectory": "table", "table_file": 3}),
     r"leader.parameters.table_file"),
    ("unknown plant parameter", plant(Ixx=1.0), r"Ixx"),
    ("negative rigid-body inertia", plant(Ix=-10.0, M_A=_MA_BIG_ROLL), r"Ix: moment of inertia -10.0 kg m\^2 must be positive"),
    ("inertia triangle", plant(Iz=100.0), r"Ix, Iy, Iz: principal moments .* triangle inequality"),
    ("zero mass", plant(m=0.0), r"m: mass 0.0 kg must be positive"),
    ("negative damping", plant(D_lin=[-1.0, 30.0, 80.0, 120.0, 120.0, 10.0]), r"D_lin\[1\]: -1.0 is negative"),
    ("negative buoyancy", plant(B=-1.0), r"B: -1.0 N must be >= 0"),
    ("negative uncertainty gain", plant(uncertainty_gain=-1.0), r"uncertainty_gain: -1.0 must be a finite number >= 0"),
    ("negative disturbance gain", plant(disturbance_gain=-2.0), r"disturbance_gain: -2.0"),
    ("funnel at start", agent(0, "eta0", [20.0, -40.0, 0.0, 0.0, 0.0, 0.0]), r"agents\[0\].eta0: the initial error"),
]


def _scenario(root: Path, change, name: str = "s.toml") -> str:
    raw = copy.deepcopy(RAW)
    change(raw)
    path = root / "cases" / name
    path.parent.mkdir(exist_ok=True)
    path.write_text(tomlw.dumps(raw))
    return str(path)


def _fmu_scenario(root: Path, fmu: str) -> str:
    return _scenario(root, put("fmus", "plant", value=str(root / fmu)), f"{fmu}.toml")


# -- command lines ---------------------------------------------------------------------
# Each builds argv from the workspace root; "{new}" is a fresh output path that must not
# exist after the failure (no half-made folder).
def cli(*argv):
    return lambda root: [a.format(root=root) for a in argv]


COMMANDS = [  # (id, argv builder, exit code, expected message)
    # files
    ("scenario missing", cli("validate", "{root}/no_such.toml"), 2, r"no_such.toml: no such scenario file"),
    ("scenario is a folder", cli("validate", "{root}"), 2, r"is a folder; give the path of a scenario"),
    ("scenario path empty", cli("validate", ""), 2, r"argument scenario: the path is empty"),
    ("scenario not UTF-8", cli("validate", "{root}/latin1.toml"), 2, r"latin1.toml: not UTF-8 text \(byte 0xe9"),
    ("scenario not TOML", cli("validate", "{root}/broken.toml"), 2, r"broken.toml: not valid TOML"),
    ("scenario binary", cli("validate", "{root}/binary.toml"), 2, r"binary.toml: not UTF-8"),
    # FMUs
    ("FMU not a zip", lambda r: ["validate", _fmu_scenario(r, "not_a_zip.fmu")], 2, r"fmus.plant: .*not_a_zip.fmu is not a readable FMU"),
    ("FMU corrupt member", lambda r: ["validate", _fmu_scenario(r, "corrupt_member.fmu")], 2,
     r"fmus.plant: .*corrupt_member.fmu is (corrupt|not a readable FMU)"),
    ("FMU without binary", lambda r: ["validate", _fmu_scenario(r, "no_binary.fmu")], 2,
     r"fmus.plant: .*no_binary.fmu has no binary for this platform"),
    ("FMU without modelDescription", lambda r: ["validate", _fmu_scenario(r, "no_md.fmu")], 2, r"no_md.fmu is not an FMU"),
    # run flags
    ("stop-time text", cli("run", "{root}/good.toml", "--stop-time", "abc"), 2, r"argument --stop-time: invalid float value"),
    ("stop-time nan", cli("run", "{root}/good.toml", "--stop-time", "nan", "--out", "{root}/new"), 2, r"--stop-time: nan must be a finite"),
    ("stop-time inf", cli("run", "{root}/good.toml", "--stop-time", "inf", "--out", "{root}/new"), 2, r"--stop-time: inf"),
    ("stop-time negative", cli("run", "{root}/good.toml", "--stop-time", "-1", "--out", "{root}/new"), 2, r"--stop-time: -1.0"),
    ("stop-time not a multiple", cli("run", "{root}/good.toml", "--stop-time", "0.105", "--out", "{root}/new"), 2,
     r"--stop-time 0.105: .*whole number of steps .*\(it replaces simulation.stop_time\)"),
    ("stop-time too long", cli("run", "{root}/good.toml", "--stop-time", "1e7", "--out", "{root}/new"), 2,
     r"--stop-time 1e\+07: .*more than the 100000000"),
    ("unknown flag", cli("run", "{root}/good.toml", "--stoptime", "1"), 2, r"unrecognized arguments: --stoptime"),
    ("unknown command", cli("simulate", "{root}/good.toml"), 2, r"invalid choice: 'simulate'"),
    # output paths
    ("run --out empty", cli("run", "{root}/good.toml", "--out", ""), 2, r"--out: the path is empty"),
    ("run --out blank", cli("run", "{root}/good.toml", "--out", "  "), 2, r"--out: the path is empty"),
    ("run --out is a file", cli("run", "{root}/good.toml", "--out", "{root}/a_file"), 2, r"--out: .*a_file is a file"),
    ("run --out under a file", cli("run", "{root}/good.toml", "--out", "{root}/a_file/run"), 2, r"--out: .*a_file/run is under .*a_file, which is a file"),
    ("run --out unwritable", cli("run", "{root}/good.toml", "--out", "/sys/auh_formation_run"), 2, r"--out: cannot write in /sys"),
    ("run --out a finished run", cli("run", "{root}/good.toml", "--out", "{root}/finished"), 2,
     r"--out: .*finished already holds files.*--overwrite"),
    ("bad scenario into a finished run", cli("run", "{root}/latin1.toml", "--out", "{root}/finished", "--overwrite"), 2,
     r"latin1.toml: not UTF-8"),
    ("bad initialization into a finished run", lambda r: ["run", _scenario(r, agent(0, "eta0", [20.0, -40.0, 0, 0, 0, 0])),
                                                          "--out", f"{r}/finished", "--overwrite"], 2, r"agents\[0\].eta0"),
    ("bad initialization into a new folder", lambda r: ["run", _scenario(r, plant(B=-1.0)), "--out", f"{r}/new"], 2, r"B: -1.0 N"),
    ("export --out exists", cli("export", "{root}/good.toml", "--format", "ssp", "--out", "{root}/a_file"), 2,
     r"--out: .*a_file exists; give a new path, or add --overwrite"),
    ("export ssp --out a folder", cli("export", "{root}/good.toml", "--format", "ssp", "--out", "{root}/finished"), 2,
     r"--out: .*finished is a folder"),
    ("export ssp --out under a file", cli("export", "{root}/good.toml", "--format", "ssp", "--out", "{root}/a_file/x.ssp"), 2,
     r"--out: .*a_file/x.ssp is under"),
    ("export osp --out a finished run", cli("export", "{root}/good.toml", "--format", "osp", "--out", "{root}/finished"), 2,
     r"--out: .*finished already holds files.*when the new export has finished"),
    ("export osp --out under a file", cli("export", "{root}/good.toml", "--format", "osp", "--out", "{root}/a_file/osp"), 2,
     r"--out: .*which is a file"),
    ("export --out empty", cli("export", "{root}/good.toml", "--format", "ssp", "--out", ""), 2, r"--out: the path is empty"),
    ("export --out unwritable", cli("export", "{root}/good.toml", "--format", "osp", "--out", "/sys/auh_formation_osp"), 2,
     r"--out: cannot write in /sys"),
    ("export format", cli("export", "{root}/good.toml", "--format", "fmi3", "--out", "{root}/new"), 2, r"argument --format: invalid choice"),
    ("export without --format", cli("export", "{root}/good.toml", "--out", "{root}/new"), 2, r"the following arguments are required: --format"),
    ("export step-size zero", cli("export", "{root}/good.toml", "--format", "osp", "--out", "{root}/new", "--step-size", "0"), 2,
     r"--step-size: 0.0 must be a finite number of seconds > 0"),
    ("export step-size nan", cli("export", "{root}/good.toml", "--format", "osp", "--out", "{root}/new", "--step-size", "nan"), 2,
     r"--step-size: nan"),
    ("export step-size not a divisor", cli("export", "{root}/good.toml", "--format", "osp", "--out", "{root}/new", "--step-size", "0.003"), 2,
     r"--step-size 0.003: with it, simulation\.stop_time: .*whole number of steps of step_size = 0\.003 s"),
    ("export trap: paper at 0.01 s", cli("export", str(PAPER), "--format", "osp", "--out", "{root}/new"), 2,
     r"--step-size: paper_lozenge is stepped Gauss-Seidel at 0.01 s.*add --step-size 0.005"),
    ("export trap: paper at an unsafe --step-size", cli("export", str(PAPER), "--format", "ssp", "--out", "{root}/new.ssp",
                                                        "--step-size", "0.01"), 2, r"add --step-size 0.005"),
    ("build --out under a file", cli("build", "--out", "{root}/a_file/build"), 2, r"--out: .*which is a file"),
    ("build --out unwritable", cli("build", "--out", "/sys/auh_formation_build"), 2, r"--out: cannot write in /sys"),
    ("build --nodes zero", cli("build", "--nodes", "0"), 2, r"--nodes: 0 must be a whole number from 1 to 2000"),
    ("build --nodes huge", cli("build", "--nodes", "1000000"), 2, r"--nodes: 1000000"),
    ("build --nodes text", cli("build", "--nodes", "many"), 2, r"argument --nodes: invalid int value"),
    ("docs --out under a file", cli("docs", "--out", "{root}/a_file/docs"), 2, r"--out: .*which is a file"),
    ("report --out under a file", cli("report", "--out", "{root}/a_file/report", "--quick"), 2, r"--out: .*which is a file"),
    ("report --out unwritable", cli("report", "--out", "/sys/auh_formation_report", "--quick"), 2, r"--out: cannot write in /sys"),
]

PLOTS = [  # (id, folder under the workspace, expected message), all through "plot"
    ("missing folder", "no_such_run", r"no_such_run: no such folder"),
    ("no results", "plots/no_csv", r"no_csv: no results.csv here"),
    ("empty results", "plots/empty_csv", r"empty_csv/results.csv: the file is empty"),
    ("header only", "plots/header_only", r"header_only/results.csv: a header but no rows"),
    ("corrupt rows", "plots/corrupt_rows", r"corrupt_rows/results.csv: not a results table"),
    ("binary results", "plots/binary_csv", r"binary_csv/results.csv: cannot read it as text"),
    ("truncated summary", "plots/truncated_summary", r"truncated_summary/summary.json: not valid JSON"),
    ("summary without agents", "plots/summary_no_agents", r"summary_no_agents/summary.json: no 'agents'"),
    ("cut-off row", "plots/cut_off_row", r"cut_off_row/results.csv: not a results table \(row \d+ has \d+ values, the "
     r"header \d+ columns \(a row cut off\?\)\)"),
    ("a system structure's run", "plots/system_run", r"system_run/summary.json: a run of a system structure \(x.xml\)"),
    ("missing columns", "plots/no_leader_column", r"no_leader_column/results.csv: no column 'leader.eta_d\[1\]'"),
    ("a file", "a_file", r"a_file: no such folder"),
]
COMMANDS += [(f"plot {name}", cli("plot", "{root}/" + folder), 2, message) for name, folder, message in PLOTS]


@pytest.fixture(scope="module")
def files(workspace):
    root, _ = workspace
    (root / "latin1.toml").write_bytes('[scenario]\nname = "caf\u00e9"\n'.encode("latin-1"))
    (root / "broken.toml").write_text("[simulation\nstop_time = 1\n")
    (root / "binary.toml").write_bytes(bytes(range(256)))
    return root


def _check(capsys, argv, code, message, root, snapshot):
    status = main(argv)
    out, err = capsys.readouterr()
    assert status == code, err
    assert "Traceback" not in out + err
    errors = [line for line in err.splitlines() if line.startswith("auh-formation: error: ")]
    assert len(errors) == 1, err
    assert re.search(message, errors[0]), errors[0]
    assert _snapshot(root / "finished") == snapshot  # nothing earlier lost or overwritten
    for new in (root / "new", root / "new.ssp"):
        assert not new.exists(), f"a bad input left {new}"
    assert not list(root.glob(".*staging*")), "a staging folder was left behind"


@pytest.mark.fmu
@pytest.mark.parametrize("change, message", [c[1:] for c in SCENARIO], ids=[c[0] for c in SCENARIO])
def test_bad_scenario_fields(capsys, workspace, files, change, message):
    root, snapshot = workspace
    _check(capsys, ["validate", _scenario(root, change)], 2, message, root, snapshot)


@pytest.mark.fmu
@pytest.mark.parametrize("argv, code, message", [c[1:] for c in COMMANDS], ids=[c[0] for c in COMMANDS])
def test_bad_command_lines(capsys, workspace, files, argv, code, message):
    root, snapshot = workspace
    _check(capsys, argv(root), code, message, root, snapshot)


def test_the_catalogue_has_at_least_80_cases():
    assert len(SCENARIO) + len(COMMANDS) >= 80


@pytest.mark.fmu
@pytest.mark.scenario
def test_overwrite_replaces_a_finished_run_only_when_the_new_run_is_done(tmp_path, capsys, fmus):
    raw = copy.deepcopy(RAW)
    raw["simulation"]["stop_time"] = 0.1
    path = tmp_path / "s.toml"
    path.write_text(tomlw.dumps(raw))
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--no-plots"]) == 0
    (out / "experience").mkdir()
    (out / "experience" / "old.json").write_text("{}")  # a leftover of an earlier run
    assert main(["run", str(path), "--out", str(out), "--no-plots", "--stop-time", "0.2", "--overwrite"]) == 0
    capsys.readouterr()
    assert not (out / "experience" / "old.json").exists()  # no mixing of two runs
    table = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1, ndmin=2)
    assert table[-1, 0] == pytest.approx(0.2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "s.toml"]  # no staging or old folder left
