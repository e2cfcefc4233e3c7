"""Issue 9 findings that are not a single bad input: run folders, messages, internal errors."""

from __future__ import annotations

import copy
import json
import os
import re
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomlw

from conftest import ROOT
from orchestrator import cli
from orchestrator.tooling.run_folder import RunFolder, RunFolderError, check_target, fresh_path
from orchestrator.formation.scenario import load_scenario

TWO = ROOT / "scenarios" / "two_auh.toml"
RAW = tomllib.loads(TWO.read_text())
SURVEY = ROOT / "fmus" / "leader" / "resources" / "lawnmower_survey.csv"


def _write(path: Path, change=lambda raw: None) -> Path:
    raw = copy.deepcopy(RAW)
    change(raw)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomlw.dumps(raw))
    return path


# -- run folders -----------------------------------------------------------------------
@pytest.mark.parametrize("existing, overwrite, ok", [
    (None, False, True),          # a new folder
    ("empty", False, True),       # an empty folder is used as it is
    ("full", False, False),       # an earlier run: refused
    ("full", True, True),         # ... unless --overwrite
])
def test_check_target(tmp_path, existing, overwrite, ok):
    target = tmp_path / "run"
    if existing:
        target.mkdir()
    if existing == "full":
        (target / "summary.json").write_text("{}")
    if ok:
        assert check_target(target, overwrite) == target
    else:
        with pytest.raises(RunFolderError, match="already holds files"):
            check_target(target, overwrite)


@pytest.mark.parametrize("outcome", ["publish", "discard"])
def test_a_run_folder_replaces_the_old_one_only_when_published(tmp_path, outcome):
    target = tmp_path / "run"
    target.mkdir()
    (target / "old.txt").write_text("old")
    folder = RunFolder(target, overwrite=True)
    staging = folder.create()
    (staging / "new.txt").write_text("new")
    assert (target / "old.txt").read_text() == "old"  # untouched while the run goes on
    if outcome == "publish":
        assert folder.publish() == target
        assert sorted(p.name for p in target.iterdir()) == ["new.txt"]
    else:
        folder.discard()
        assert sorted(p.name for p in target.iterdir()) == ["old.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no staging or old folder left


def test_fresh_path_never_reuses_a_folder(tmp_path):
    (tmp_path / "r").mkdir()
    (tmp_path / "r-2").mkdir()
    assert fresh_path(tmp_path / "r") == tmp_path / "r-3"
    assert fresh_path(tmp_path / "x") == tmp_path / "x"


# -- messages --------------------------------------------------------------------------
@pytest.mark.fmu
@pytest.mark.scenario
def test_incomplete_message_matches_the_tables_last_row(tmp_path, capsys, fmus):
    """Before the fix: "results up to t = 0.18 s" while the table ended at 0.15 s."""
    path = _write(tmp_path / "fail.toml", lambda raw: raw.setdefault("plant", {}).update(
        parameters={"theta_limit": 0.002}))
    out = tmp_path / "run"
    assert cli.main(["run", str(path), "--out", str(out), "--no-plots"]) == 1
    printed = capsys.readouterr().out
    stated = float(re.search(r"results up to t = ([0-9.e+-]+) s", printed).group(1))
    table = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1, ndmin=2)
    summary = json.loads((out / "summary.json").read_text())
    np.testing.assert_allclose(stated, table[-1, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(summary["time_recorded"], table[-1, 0], rtol=0, atol=0)
    assert summary["time_reached"] > table[-1, 0]  # the plant failed inside a step after the last output row
    log = (out / "fmu.log").read_text()
    assert "Fatal py exception" not in log and "unknown error" not in printed


def test_an_internal_error_is_one_line_and_a_log_with_the_traceback(tmp_path, capsys, monkeypatch):
    def broken(args):
        raise ZeroDivisionError("a bug")

    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(cli.COMMANDS, "validate", broken)
    assert cli.main(["validate", str(TWO)]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    log = Path(re.search(r"the traceback is in (\S+);", err).group(1))
    assert log.parent == tmp_path and "ZeroDivisionError: a bug" in log.read_text()
    assert "Traceback (most recent call last)" in log.read_text()


# -- leader table relative to the scenario file -----------------------------------------
@pytest.mark.fmu
def test_table_file_is_relative_to_the_scenario_file(tmp_path, monkeypatch, capsys, fmus):
    """Before the fix the leader looked in its resources and then the working folder."""
    folder = tmp_path / "mission"
    folder.mkdir()
    shutil.copy(SURVEY, folder / "my_survey.csv")
    start = np.loadtxt(SURVEY, delimiter=",", comments="#", skiprows=3, max_rows=1)[1:]

    def table_leader(raw):
        raw["leader"] = {"parameters": {"trajectory": "table", "table_file": "my_survey.csv"}}
        raw["simulation"]["stop_time"] = 0.1
        for agent in raw["agents"]:
            agent["eta0"] = (start + np.array(agent["offset"]) + [0.5, 0, 0, 0, 0, 0]).tolist()

    path = _write(folder / "survey.toml", table_leader)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # neither the FMU's resources nor the working folder has the table
    scenario = load_scenario(path)
    assert scenario.leader_parameters["table_file"] == str((folder / "my_survey.csv").resolve())
    assert cli.main(["validate", str(path)]) == 0, capsys.readouterr().err


def test_no_docstring_or_document_points_outside_the_repository():
    hits = []
    for path in [*ROOT.glob("auh_formation/*.py"), *ROOT.glob("orchestrator/**/*.py"), *ROOT.glob("docs/**/*.md"),
                 ROOT / "pyproject.toml", ROOT / "README.md", *ROOT.glob("scenarios/*.toml")]:
        if "shared/method.md" in path.read_text():
            hits.append(str(path.relative_to(ROOT)))
    assert hits == []
    for target in ("docs/method.md", "docs/dependencies.md"):
        assert (ROOT / target).is_file()
