"""The report command on its shortened configuration: every section and figure from real runs."""

import json
import re

import pytest

from orchestrator.cli import main

pytestmark = pytest.mark.scenario

SECTIONS = [
    "## Figure 2", "## Figure 3", "## Figure 4", "## Figure 5", "## Figure 6", "## Figure 7",
    "## Table 3", "## Communication", "## What differs from the paper", "## Provenance",
]
FIGURES = ["fig2_formation.png", "fig3_tracking.png", "fig4_nn_error_paper.png", "fig4_nn_error_learning.png",
           "fig5_state_observer.png", "fig6_disturbance_observer.png", "fig7_ftppc_vs_ppc.png",
           "communication_sweeps.png"]


def test_quick_report_has_every_section_and_figure_from_real_runs(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["report", "--quick", "--out", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert "QUICK configuration" in text
    for section in SECTIONS:
        assert section in text, section
    for figure in FIGURES:
        data = (out / figure).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, figure
        assert f"]({figure})" in text
    # provenance: every run listed exists, completed, and carries the hash the report quotes
    rows = re.findall(r"^\| (\S+) \| (\w+) \| `([0-9a-f]{16})` \| ([\d.]+) \|", text, flags=re.M)
    assert len(rows) >= 7
    summaries = [json.loads(p.read_text()) for p in (out / "runs").glob("*/summary.json")]
    hashes = {s["scenario"]["hash"][:16] for s in summaries}
    assert all(s["complete"] for s in summaries)
    assert {r[2] for r in rows} <= hashes
    # Table 3 rows carry numbers, and the paper's beside them
    assert re.search(r"\| adaptive \| [\d.]+ s \| [\d.]+ s \| 97.62 s \|", text)
    assert re.search(r"\| experience \| [\d.]+ s \| [\d.]+ s \| 83.67 s \|", text)
    assert not re.search(r"\bnan\b", text, flags=re.I)
    # Communication: a row per threshold and loss rate run, with the load and the losses from the runs
    assert re.search(r"^\| 1 \| [\d.e+-]+ \| .* \| [\d,]+ \| [\d,]+ of [\d,]+ \|$", text, flags=re.M)
    dead = json.loads((out / "runs" / "loss_1" / "summary.json").read_text())["network"]["totals"]
    assert dead["delivered"] == 0 and f"| {dead['lost']:,} of {dead['lost']:,} |" in text
    assert re.search(r"Event triggering: the formation (never breaks|breaks at)", text)
