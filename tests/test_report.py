"""The report command on its shortened configuration: every section and figure from real runs."""

import json
import math
import re

import pytest
from numpy.testing import assert_allclose

from orchestrator.cli import main

pytestmark = pytest.mark.scenario

SECTIONS = [
    "## Figure 2", "## Figure 3", "## Figure 4", "## Figure 5", "## Figure 6", "## Figure 7",
    "## Table 3", "## What differs from the paper", "## Provenance",
]
FIGURES = ["fig2_formation.png", "fig3_tracking.png", "fig4_nn_error_paper.png", "fig4_nn_error_learning.png",
           "fig5_state_observer.png", "fig6_disturbance_observer.png", "fig7_ftppc_vs_ppc.png"]


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "report"
    assert main(["report", "--quick", "--out", str(out)]) == 0
    return out, (out / "report.md").read_text()


def test_quick_report_has_every_section_and_figure_from_real_runs(quick_report):
    out, text = quick_report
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


def test_quick_report_text_agrees_with_its_tables_and_the_parameters(quick_report):
    _, text = quick_report
    # Table 3: the stated ratio is the ratio of the tabulated wall times (rounded to 0.01 s)
    walls = {mode: [float(v) for v in re.search(rf"^\| {mode} \| ([\d.]+) s \| ([\d.]+) s \|", text, flags=re.M).groups()]
             for mode in ("adaptive", "experience")}
    stated = [float(v) for v in re.search(r"Experience / adaptive: ([\d.]+) \(co-simulation\), ([\d.]+)", text).groups()]
    assert_allclose(stated, [walls["experience"][i] / walls["adaptive"][i] for i in range(2)], rtol=0.02)
    # the weights exchanged: W_hat out and W_sum in, 6 sub-networks x 200 nodes (paper_lozenge's controller)
    assert "2 x 1,200 values per AUH and step" in text
    # the PPC funnel at t_f = 20 s: 0.03 + 4.97 e^(-0.2 * 20) = 0.121
    assert f"({0.03 + 4.97 * math.exp(-4.0):.2f} at 20 s, where the FTPF is at 0.03)" in text
    # "Both enter 0.03 within X s": X is the latest entry time of the Figure 7 table
    entries = [float(v) for row in re.findall(r"^\| \w+: \|e1\| < 0.03 from \(s\) \|(.*)\|$", text, flags=re.M)
               for v in row.split("|") if v.strip() not in ("", "-")]
    assert f"Both enter 0.03 within {max(entries):.1f} s" in text
