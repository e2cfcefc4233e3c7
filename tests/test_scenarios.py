"""Scenario validation: each error names its field and exits with code 2, before any step."""

import copy
import tomllib

import pytest
import tomlw

from conftest import ROOT
from orchestrator.cli import main

PAPER = ROOT / "scenarios" / "paper_lozenge.toml"
RAW = tomllib.loads(PAPER.read_text())


def variant(tmp_path, change) -> str:
    raw = copy.deepcopy(RAW)
    change(raw)
    path = tmp_path / "scenario.toml"
    path.write_text(tomlw.dumps(raw))
    return str(path)


def set_path(*keys, value):
    def change(raw):
        d = raw
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value
    return change


def edges(value):
    return set_path("graph", "edges", value=value)


def agent(i, key, value):
    def change(raw):
        raw["agents"][i][key] = value
    return change


def use_adjacency(matrix):
    def change(raw):
        del raw["graph"]["edges"]
        raw["graph"]["adjacency"] = matrix
    return change


CASES = [
    ("unknown key", set_path("simulation", "stepsize", value=0.01), "simulation.stepsize: unknown key"),
    ("unknown top-level table", set_path("solver", value={"x": 1}), "solver: unknown table"),
    ("wrong type", set_path("simulation", "step_size", value="0.01"), "simulation.step_size: expected a number"),
    ("vector size", agent(1, "offset", [5.0, 0.0]), r"agents\[1\].offset: expected 6 numbers"),
    ("non-symmetric adjacency", use_adjacency([[0, 1, 1, 0], [1, 0, 0, 1], [0, 0, 0, 1], [0, 1, 1, 0]]),
     r"graph.adjacency\[0\]\[2\] = 1 but graph.adjacency\[2\]\[0\] = 0.*symmetric"),
    ("disconnected graph", edges([["auh1", "auh2"], ["auh3", "auh4"]]), "not connected.*Assumption 1"),
    ("self-loop edge", edges([["auh1", "auh1"], ["auh1", "auh2"], ["auh2", "auh3"], ["auh3", "auh4"]]), "self-loop"),
    ("self-loop adjacency", use_adjacency([[1, 1, 1, 0], [1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 1, 0]]), "self-loop"),
    ("unknown agent in edge", edges([["auh1", "auh9"]]), "'auh9' is not an agent name"),
    ("duplicate agent names", agent(2, "name", "auh1"), r"agents\[2\].name: duplicate agent name 'auh1'"),
    ("initial error outside the funnel", agent(0, "eta0", [20.0, -36.0, 0.0, 0.0, 0.0, 0.0]),
     r"agents\[0\].eta0: the initial error of auh1 in DOF 2 is \|e1\| = 11.*beta_0\[2\] = 5"),
    ("initial error on the funnel boundary", agent(1, "eta0", [20.0, -30.0, 0.0, 0.0, 0.0, 0.0]),
     r"agents\[1\].eta0: .* DOF 1 is \|e1\| = 5, not strictly inside"),
    ("step does not divide the stop time", set_path("simulation", "stop_time", value=10.005001),
     "simulation.stop_time: .* not a whole number of steps"),
    ("step does not divide the exchange period", set_path("simulation", "exchange_period", value=0.015),
     "simulation.exchange_period: .* not a whole number of steps"),
    ("missing FMU", set_path("fmus", "plant", value="no/such/plant.fmu"), "fmus.plant: no FMU at"),
    ("unknown parameter", set_path("controller", "parameters", "K3", value=1.0), "'K3' is not a parameter.*did you mean"),
    ("wrong parameter type", set_path("controller", "parameters", "K1", value="fast"), "K1 takes 6 numbers .* got 'fast'"),
    ("wrong vector length", set_path("controller", "parameters", "K1", value=[1.0, 2.0]), "K1 needs 6 numbers"),
    ("bad learning mode", set_path("learning", "mode", value="sometimes"), "learning.mode: 'sometimes' is not one of"),
    ("bad algorithm", set_path("simulation", "algorithm", value="newton"), "simulation.algorithm"),
    ("experience without a file", set_path("learning", "mode", value="experience"), "learning.experience_file: .*needs an experience file"),
    ("bad controller parameter value", set_path("controller", "parameters", "k2", value=1.5), "k2: 1.5 must lie in"),
]


@pytest.mark.parametrize("what, change, message", CASES, ids=[c[0] for c in CASES])
def test_validation_error_names_the_field_and_exits_2(tmp_path, capsys, what, change, message):
    path = variant(tmp_path, change)
    assert main(["validate", path]) == 2
    err = capsys.readouterr().err
    assert err.startswith("auh-formation: error: ")
    import re

    assert re.search(message, err), err
    assert "Traceback" not in err


def test_non_matching_fmu_is_refused(tmp_path, capsys, fmus):
    path = variant(tmp_path, set_path("fmus", "plant", value=str(fmus["leader"])))
    assert main(["validate", path]) == 2
    err = capsys.readouterr().err
    assert "fmus.plant" in err and "missing: tau[1] (input)" in err


def test_run_refuses_bad_input_with_exit_2_before_stepping(tmp_path, capsys):
    path = variant(tmp_path, agent(0, "eta0", [20.0, -36.0, 0.0, 0.0, 0.0, 0.0]))
    assert main(["run", path, "--out", str(tmp_path / "run")]) == 2
    assert not (tmp_path / "run" / "results.csv").exists()


def test_the_shipped_scenarios_validate(capsys):
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        assert main(["validate", str(path)]) == 0, capsys.readouterr().err


def test_every_command_has_help(capsys):
    for command in ([], ["build"], ["validate"], ["run"], ["plot"]):
        with pytest.raises(SystemExit) as exit_:
            main(command + ["--help"])
        assert exit_.value.code == 0
        assert "usage: auh-formation" in capsys.readouterr().out


def test_run_refuses_an_output_path_that_is_a_file(tmp_path, capsys):
    target = tmp_path / "file.txt"
    target.write_text("x")
    assert main(["run", str(PAPER), "--out", str(target)]) == 2
    assert "--out" in capsys.readouterr().err


def test_missing_scenario_file_is_bad_input(capsys):
    assert main(["validate", "no/such/scenario.toml"]) == 2
    assert "no such scenario file" in capsys.readouterr().err


def test_an_fmu_without_a_binary_for_this_platform_is_bad_input(tmp_path, capsys, fmus):
    import zipfile

    broken = tmp_path / "no_binary.fmu"
    with zipfile.ZipFile(fmus["auh_plant"]) as zin, zipfile.ZipFile(broken, "w") as zout:
        for item in zin.infolist():
            if not item.filename.startswith("binaries/"):
                zout.writestr(item, zin.read(item.filename))
    path = variant(tmp_path, set_path("fmus", "plant", value=str(broken)))
    assert main(["validate", path]) == 2
    err = capsys.readouterr().err
    assert "no binary for this platform" in err and str(broken) in err and "Traceback" not in err  # the user's FMU


def test_a_scenario_and_a_sweep_saved_with_a_byte_order_mark_read_as_without(tmp_path):
    """Some Windows editors start a UTF-8 file with a BOM, which TOML itself does not allow."""
    from orchestrator.campaigns.sweep_file import load_sweep
    from orchestrator.formation.scenario import load_scenario

    with_bom = tmp_path / "paper_lozenge.toml"
    with_bom.write_bytes(b"\xef\xbb\xbf" + PAPER.read_bytes())
    assert load_scenario(with_bom).raw == load_scenario(PAPER).raw
    sweep = tmp_path / "s.toml"
    sweep.write_bytes(b"\xef\xbb\xbf" + f'base = "{PAPER}"\n[[axes]]\npath = "controller.parameters.Gamma"\n'
                      "values = [0.1]\n".encode())
    assert load_sweep(sweep).base == PAPER.resolve()
