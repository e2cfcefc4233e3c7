"""``auh-formation report``: the paper's evidence, reproduced by real runs, as Markdown + PNG.

:func:`build_report` runs the scenarios and computes the metrics
(:mod:`orchestrator.outputs.evidence`), draws the figures (:mod:`orchestrator.outputs.plots`)
and writes ``report.md`` beside them, rendered by :func:`render` from the computed
:class:`~orchestrator.outputs.evidence.Evidence` only: every number in the text is a metric.
Sections: Figure 2 (formation), Figure 3 (tracking errors in the FTPF, adaptive and
experience phases), Figure 4 (NN approximation error, with normalised RMS along the last
orbit of learning and in the experience phase, for the paper's learning law and for the
learning made real), Figure 5 (NN-SO vs ESO estimation of x2), Figure 6 (DO vs ESO
disturbance estimation), Figure 7 (FTPPC vs exponential PPC), Table 3 (adaptive vs
experience-based control: wall time and errors), the deviations, and provenance.

``quick=True`` shortens every run (for the test suite); the report then says so on top and
its numbers are not the paper's.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from auh_formation.files import atomic_write_text

from ..tooling.build import REPO
from .evidence import NRMS_TARGET, Config, Evidence, compute_evidence, run_all
from .plots import REPORT_FIGURES, SHAPE_INSTANTS, report_figures

DEVIATIONS = REPO / "docs" / "deviations.md"


def build_report(out_dir: str | Path, quick: bool = False, log=print) -> Path:
    """Run everything and write ``out_dir/report.md`` and its figures; returns the Markdown's path."""
    cfg = Config.quick() if quick else Config.full()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = run_all(cfg, out / "runs", log)
    evidence = compute_evidence(runs)
    report_figures(runs, evidence, out)
    deviations = DEVIATIONS.read_text().split("\n", 1)[1].strip()
    return atomic_write_text(out / "report.md", render(evidence, deviations))


def render(evidence: Evidence, deviations: str) -> str:
    """The report's Markdown from the computed evidence (and the deviations page's body)."""
    md = _head(evidence) + _figure2(evidence) + _figure3(evidence) + _figure4(evidence) + _figures56(evidence)
    md += _figure7(evidence) + _table3(evidence)
    md += ["## What differs from the paper, and why", "", deviations, ""] + _provenance(evidence)
    return "\n".join(md)


# -- formatting ------------------------------------------------------------------------------


def _num(value: float, spec: str = ".2e") -> str:
    """One number, or ``-`` where it is undefined (nan: e.g. a phase with no rows)."""
    return format(value, spec) if np.isfinite(value) else "-"


def _fmt(values, spec: str = ".2e") -> str:
    return " | ".join(_num(v, spec) for v in values)


def _dof_header(first: str) -> list[str]:
    return [f"| {first} | x | y | z | phi | theta | psi |", "|---|---|---|---|---|---|---|"]


def _figure(number: str, name: str) -> str:
    return f"![Figure {number}]({name})"


# -- sections --------------------------------------------------------------------------------


def _head(ev: Evidence) -> list[str]:
    md = ["# Reproducing Wu, Song, Huang (J. Mar. Sci. Eng. 2024, 12, 2246) with auh-formation", "",
          f"Generated {ev.generated} by `auh-formation report{' --quick' if ev.quick else ''}`. Every number and figure"
          " below comes from runs of the FMUs made for this report (run folders under `runs/`).", ""]
    if ev.quick:
        md += ["> **QUICK configuration** (shortened runs for the test suite): the numbers are not the paper's.", ""]
    return md


def _figure2(ev: Evidence) -> list[str]:
    return ["## Figure 2: formation shape and paths", "",
            f"{ev.tracking.agents} AUHs in a lozenge behind the virtual leader (dashed); the lozenge is drawn at"
            f" {SHAPE_INSTANTS} instants.", "", _figure("2", REPORT_FIGURES[0]), ""]


def _figure3(ev: Evidence) -> list[str]:
    tr = ev.tracking
    md = ["## Figure 3: tracking errors within the finite-time performance function", "", _figure("3", REPORT_FIGURES[1]), "",
          "Largest |e1| over the recorded instants, all AUHs (errors from the plants' `eta` and the leader's `eta_d`;"
          " m and rad):", ""] + _dof_header("phase")
    md.append(f"| adaptive, {tr.t_f:g} s < t <= t_b | {_fmt(tr.worst['adaptive'])} |")
    md.append(f"| experience, t > t_b | {_fmt(tr.worst['experience'])} |")
    return md + ["", f"Funnel violations at any step (counted by the controllers): **{tr.violations}**. Paper: errors"
                 f" converge in the FTPF by t_f = {tr.t_f:g} s and stay small with experience.", ""]


def _figure4(ev: Evidence) -> list[str]:
    le, st = ev.learning, ev.learning.settings
    md = ["## Figure 4: NN approximation error F - W' S(x)", ""]
    for law, name in (("paper", REPORT_FIGURES[2]), ("learning", REPORT_FIGURES[3])):
        md += [f"**{le.labels[law]}**", "", _figure("4", name), ""]
    md += ["Normalised RMS error RMS(F - F_hat) / RMS(F) per DOF, along the last orbit of learning (W_hat) and in the"
           " experience phase (W_bar):", "", "| law | AUH | phase | x | y | z | phi | theta | psi |",
           "|---|---|---|---|---|---|---|---|---|"]
    for row in le.rows:
        md.append(f"| {le.labels[row.law]} | {row.agent} | last orbit of learning | {_fmt(row.last_orbit, '.3f')} |")
        md.append(f"| {le.labels[row.law]} | {row.agent} | experience | {_fmt(row.experience, '.3f')} |")
    lattice = f"a {st.side} x {st.side} lattice" if st.side else f"a {st.nodes}-node lattice"
    lo, hi = le.paper_nrms_xy
    md += ["", f"Target (issue 6): NRMS <= {NRMS_TARGET:g} in x, y, z in the experience phase with every tracking error"
           f" below {ev.performance.band:g}: **{'reached' if le.reached else 'not reached'}** (largest tracking error"
           f" after t_f: {_num(le.largest_error)}).",
           "The paper's law leaves the learning to the DO: the disturbance observer integrates the output error and"
           f" absorbs nearly all of F, so the weights stay small (NRMS {_num(lo, '.2f')} to {_num(hi, '.2f')} in x and y"
           " in the experience phase). The settings that make the weights learn F: composite learning (S(x) driven by"
           f" the DO's d_hat), {lattice} over the horizontal velocity estimate (width {st.width:g} m/s, {st.nodes} nodes),"
           f" Gamma = {st.Gamma:g}, and the averaging window from {st.window_orbits[0]:.2f} to {st.window_orbits[1]:.2f}"
           " orbits after t_f, when the weights have converged (averaging over the first orbit mixes weights before and"
           " after each node's first visit, and the jump at the switch destabilised the loop). The yaw row"
           f" ({_num(le.learned_nrms_psi, '.1f')}) is large because F_psi is tiny (RMS {_num(le.f_psi_rms, '.3f')} rad/s2"
           " in the experience phase) while the network also learns the constant part of the yaw disturbance. See"
           " docs/learning.md.", ""]
    return md


def _figures56(ev: Evidence) -> list[str]:
    ob = ev.observers
    md = ["## Figure 5: NN-SO versus ESO estimation of x2", "", _figure("5", REPORT_FIGURES[4]), "",
          f"RMS of x2_hat - eta_dot for t > {ob.settle:g} s ({ob.agent}; m/s and rad/s):", ""] + _dof_header("observer")
    md += [f"| {label} | {_fmt(values)} |" for label, values in ob.x2.items()]
    md += ["", "## Figure 6: DO versus ESO disturbance estimation", "", _figure("6", REPORT_FIGURES[5]), "",
           "The lumped term each scheme estimates is J1 tau_d + F (DO: d_hat + W' S; ESO: its extended state); the error"
           f" is against the plant's true a_d + F. RMS for t > {ob.settle:g} s ({ob.agent}; m/s2 and rad/s2):", ""]
    md += _dof_header("observer") + [f"| {label} | {_fmt(values)} |" for label, values in ob.lumped.items()]
    return md + [""]


def _figure7(ev: Evidence) -> list[str]:
    pf = ev.performance
    fine = pf.band / 10
    md = ["## Figure 7: FTPPC versus exponential PPC", "", _figure("7", REPORT_FIGURES[6]), "",
          f"Time (s) after which |e1| stays below {pf.band:g} and below {fine:g}, and the largest |e1| after"
          f" t_f (every step), {pf.agent}:", ""] + _dof_header("performance function")
    for label in pf.entry:
        md.append(f"| {label}: |e1| < {pf.band:g} from (s) | {_fmt(pf.entry[label], '.2f')} |")
        md.append(f"| {label}: |e1| < {fine:g} from (s) | {_fmt(pf.fine[label], '.2f')} |")
        md.append(f"| {label}: max |e1| after t_f | {_fmt(pf.after_tf[label])} |")
    slowest = max((v for times in pf.entry.values() for v in times if math.isfinite(v)), default=math.nan)
    lo, hi = pf.tighter
    return md + ["", f"Both enter {pf.band:g} within {_num(slowest, '.1f')} s: with errors far inside the funnel the"
                 " transformation behaves like a linear feedback whose position stiffness is about 1/beta^2, so the"
                 " difference shows later: the FTPF reaches beta_inf at t_f, and after t_f the largest |e1| with the"
                 f" exponential PPC is {_num(lo, '.1f')} to {_num(hi, '.1f')} times the FTPPC's (per DOF), the PPC funnel"
                 f" being still at beta_inf + {pf.ppc_amplitude:.2f} e^(-{pf.ppc_rate:g} t) ({pf.ppc_at_tf:.2f} at"
                 f" {pf.t_f:g} s, where the FTPF is at {pf.ftpf_at_tf:.2f}).", ""]


def _table3(ev: Evidence) -> list[str]:
    t3 = ev.table3
    md = ["## Table 3: adaptive NN control versus experience-based control", "",
          f"{t3.stop:g} s simulated, {t3.agents} AUHs, h = {t3.step:g} s; wall time of the stepping loop, median of"
          f" {t3.repeats} run(s) on this machine. The paper: MATLAB 2021a on an Intel i5-11400.", "",
          "| method | co-simulation (FMUs) | same maths without FMI | paper | max error, translation (m) |"
          " max error, rotation (rad) | paper |", "|---|---|---|---|---|---|---|"]
    for row in t3.rows:
        md.append(f"| {row.mode} | {row.wall:.2f} s | {row.direct:.2f} s | {row.paper:.2f} s | {_num(row.translation)} |"
                  f" {_num(row.rotation)} | < {ev.performance.band:g} |")
    return md + ["", f"Experience / adaptive: {t3.ratio:.3f} (co-simulation), {t3.ratio_direct:.3f} (without FMI); paper"
                 f" {t3.paper_ratio:.3f}. With experience there is no weight update and no weight exchange"
                 f" (2 x {t3.exchanged:,} values per AUH and step through FMI), which is where the co-simulation saves"
                 " most.", ""]


def _provenance(ev: Evidence) -> list[str]:
    md = ["## Provenance", "", "| run | scenario | scenario hash | simulated (s) | wall (s) |", "|---|---|---|---|---|"]
    md += [f"| {p.label} | {p.scenario} | `{p.digest}` | {p.simulated:g} | {p.wall:.2f} |" for p in ev.provenance]
    return md + ["", "Versions: " + ", ".join(f"{k} {v}" for k, v in ev.versions.items()), ""]
