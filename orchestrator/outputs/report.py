"""``auh-formation report``: the paper's evidence, reproduced by real runs, as Markdown + PNG.

Runs the scenarios each section needs (through the FMUs), draws the figures and writes
``report.md`` beside them. Sections: Figure 2 (formation), Figure 3 (tracking errors in the
FTPF, adaptive and experience phases), Figure 4 (NN approximation error, with normalised RMS
along the last orbit of learning and in the experience phase, for the paper's learning law
and for the learning made real), Figure 5 (NN-SO vs ESO estimation of x2), Figure 6 (DO vs
ESO disturbance estimation), Figure 7 (FTPPC vs exponential PPC), Table 3 (adaptive vs
experience-based control: wall time and errors), Communication (event triggering and loss,
:mod:`orchestrator.outputs.communication`), the deviations, and provenance.

``quick=True`` shortens every run (for the test suite); the report then says so on top and
its numbers are not the paper's.
"""

from __future__ import annotations

import copy
import datetime
import math
import statistics
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from auh_formation.files import atomic_write_text

from ..tooling.build import REPO
from .communication import communication_section
from .plots import DOF_LABELS, _pyplot, _save, dof_axes, finish, formation_paths, tracking_error
from ..runner import run_scenario, versions
from ..formation.scenario import parse_scenario

SCENARIOS = REPO / "scenarios"
PAPER_TIMES = {"adaptive": 97.62, "experience": 83.67}
BAND = 0.03
TWO_PI_20 = 20.0 * math.pi


@dataclass
class Config:
    """Lengths of the runs (s) and repeats; ``full()`` reproduces the paper, ``quick()`` tests."""

    stop: float
    window: tuple[float, float]
    learning_stop: float
    learning_window: tuple[float, float]
    comparison_stop: float
    table3_stop: float
    repeats: int
    quick: bool

    @classmethod
    def full(cls) -> "Config":
        return cls(200.0, (20.0, 20.0 + TWO_PI_20), 200.0, (20.0 + TWO_PI_20, 20.0 + 2 * TWO_PI_20), 100.0, 200.0, 3, False)

    @classmethod
    def quick(cls) -> "Config":
        return cls(30.0, (20.0, 25.0), 30.0, (20.0, 25.0), 25.0, 3.0, 1, True)


def _scenario(name: str, stop: float, window=None, **changes):
    """A shipped scenario with overrides: ``section__key=value`` or ``learning_mode``."""
    path = SCENARIOS / f"{name}.toml"
    raw = tomllib.loads(path.read_text())
    raw["simulation"]["stop_time"] = stop
    if window is not None:
        raw["learning"]["window"] = list(window)
    for key, value in changes.items():
        section, _, item = key.partition("__")
        if section == "learning":
            raw["learning"][item] = value
        else:
            raw.setdefault(section, {}).setdefault("parameters", {})[item] = value
    return parse_scenario(copy.deepcopy(raw), path)


def _run(scenario, out: Path, log):
    log(f"  running {scenario.name} ({scenario.stop_time:g} s) -> {out}")
    result = run_scenario(scenario, out, overwrite=True)  # a report is redrawn whole
    if not result.complete:
        raise RuntimeError(f"{scenario.name}: {result.summary['error']}")
    return result


def _attempt(scenario, out: Path, log):
    """:func:`_run` for a run that may fail (a formation broken by its network): the result either way."""
    log(f"  running {scenario.name} ({scenario.stop_time:g} s) -> {out}")
    return run_scenario(scenario, out, overwrite=True)


def nrms(F: np.ndarray, F_hat: np.ndarray) -> np.ndarray:
    """Normalised RMS error per DOF: ``RMS(F - F_hat) / RMS(F)`` over the rows given."""
    return np.sqrt(((F - F_hat) ** 2).mean(axis=0)) / np.sqrt((F**2).mean(axis=0))


def _columns(table, prefix: str, name: str) -> np.ndarray:
    return np.column_stack([table[f"{prefix}.{name}[{j + 1}]"] for j in range(6)])


def time_to_stay_within(t: np.ndarray, e: np.ndarray, band: float = BAND) -> float:
    """First time after which ``|e| < band`` for good (nan if never)."""
    outside = np.flatnonzero(np.abs(e) >= band)
    if outside.size == 0:
        return float(t[0])
    if outside[-1] + 1 >= len(t):
        return math.nan
    return float(t[outside[-1] + 1])


def _fmt(values, spec=".2e") -> str:
    return " | ".join(format(v, spec) if np.isfinite(v) else "-" for v in values)


def _dof_header(first: str) -> list[str]:
    return [f"| {first} | x | y | z | phi | theta | psi |", "|---|---|---|---|---|---|---|"]


def build_report(out_dir: str | Path, quick: bool = False, log=print) -> Path:
    """Run everything and write ``out_dir/report.md``; returns its path."""
    cfg = Config.quick() if quick else Config.full()
    out = Path(out_dir)
    runs = out / "runs"
    out.mkdir(parents=True, exist_ok=True)
    plt = _pyplot()
    md: list[str] = []
    provenance = []

    def record(label, result):
        s = result.summary
        provenance.append((label, s["scenario"]["name"], s["scenario"]["hash"][:16], s["time_reached"], s["wall_time"]))
        return result

    log("report: paper scenario")
    paper = record("paper", _run(_scenario("paper_lozenge", cfg.stop, cfg.window), runs / "paper", log))
    table = paper.table()
    agents = list(paper.summary["agents"])
    offsets = {a: np.array(paper.summary["agents"][a]["offset"]) for a in agents}
    t = table["time"]
    t_a, t_b = cfg.window

    md += [
        "# Reproducing Wu, Song, Huang (J. Mar. Sci. Eng. 2024, 12, 2246) with auh-formation",
        "",
        f"Generated {datetime.datetime.now().isoformat(timespec='seconds')} by `auh-formation report"
        f"{' --quick' if cfg.quick else ''}`. Every number and figure below comes from runs of the FMUs made"
        " for this report (run folders under `runs/`).",
        "",
    ]
    if cfg.quick:
        md += ["> **QUICK configuration** (shortened runs for the test suite): the numbers are not the paper's.", ""]

    # -- Figure 2 ------------------------------------------------------------------
    formation_paths(plt, table, agents, out / "fig2_formation.png")
    md += ["## Figure 2: formation shape and paths", "",
           "Four AUHs in a lozenge behind the virtual leader (dashed); the lozenge is drawn at six instants.", "",
           "![Figure 2](fig2_formation.png)", ""]

    # -- Figure 3 ------------------------------------------------------------------
    errors = {a: tracking_error(table, a, offsets[a]) for a in agents}
    beta = _columns(table, f"{agents[0]}_controller", "beta")
    fig, axes, panels = dof_axes(plt)
    for j, ax in panels:
        for a in agents:
            ax.plot(t, errors[a][:, j], lw=0.9, label=a)
        ax.plot(t, beta[:, j], "k-", lw=0.7, label="+-beta (FTPF)")
        ax.plot(t, -beta[:, j], "k-", lw=0.7)
        ax.set_yscale("symlog", linthresh=1e-3)
        ax.axvline(20.0, color="0.5", ls=":", lw=0.8)
        ax.axvline(t_b, color="0.5", ls="-.", lw=0.8)
        ax.set_ylabel(f"e1 {DOF_LABELS[j]}")
        ax.grid(alpha=0.3)
    finish(fig, axes, "Tracking errors in the FTPF: adaptive until t_b (dash-dot), experience after", out / "fig3_tracking.png")
    adaptive_phase = (t > 20.0) & (t <= t_b)
    experience_phase = t > t_b
    md += ["## Figure 3: tracking errors within the finite-time performance function", "",
           "![Figure 3](fig3_tracking.png)", "",
           "Largest |e1| over the recorded instants, all AUHs (errors from the plants' `eta` and the leader's `eta_d`;"
           " m and rad):", ""] + _dof_header("phase")
    for label, mask in (("adaptive, 20 s < t <= t_b", adaptive_phase), ("experience, t > t_b", experience_phase)):
        worst = np.max([np.abs(errors[a][mask]).max(axis=0) if mask.any() else np.full(6, np.nan) for a in agents], axis=0)
        md.append(f"| {label} | {_fmt(worst)} |")
    violations = sum(a["funnel_violations"] for a in paper.summary["agents"].values())
    md += ["", f"Funnel violations at any step (counted by the controllers): **{violations}**. Paper: errors converge in the"
           " FTPF by t_f = 20 s and stay small with experience.", ""]

    # -- Figure 4 ------------------------------------------------------------------
    log("report: learning scenario")
    learning = record("learning", _run(_scenario("learning_lozenge", cfg.learning_stop, cfg.learning_window),
                                       runs / "learning", log))
    md += ["## Figure 4: NN approximation error F - W' S(x)", ""]
    rows = []
    for label, result, (wa, wb), fig_name in (
        ("paper's learning law (eq. 31, diagonal centres, input x2_hat)", paper, cfg.window, "fig4_nn_error_paper.png"),
        ("learning made real (learning_lozenge.toml)", learning, cfg.learning_window, "fig4_nn_error_learning.png"),
    ):
        tab = result.table()
        tt = tab["time"]
        fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
        for col, a in enumerate(agents[:2]):
            F = _columns(tab, f"{a}_plant", "F")
            F_hat = _columns(tab, f"{a}_controller", "F_hat")
            for row, dofs in enumerate((range(3), range(3, 6))):
                ax = axes[row, col]
                for j in dofs:
                    ax.plot(tt, F[:, j] - F_hat[:, j], lw=0.8, label=DOF_LABELS[j].split()[0])
                ax.axvline(wb, color="0.5", ls="-.", lw=0.8)
                ax.set_title(f"{a}, {'translational (m/s2)' if row == 0 else 'rotational (rad/s2)'}", fontsize=9)
                ax.legend(fontsize=7)
                ax.grid(alpha=0.3)
            last_orbit = (tt > max(wb - TWO_PI_20, wa)) & (tt <= wb)
            exp = tt > wb
            rows.append((label, a, nrms(F[last_orbit], F_hat[last_orbit]) if last_orbit.any() else np.full(6, np.nan),
                         nrms(F[exp], F_hat[exp]) if exp.any() else np.full(6, np.nan)))
        fig.suptitle(f"F - F_hat, {label}; dash-dot: t_b, experience after")
        fig.tight_layout()
        _save(fig, out / fig_name)
        md += [f"**{label}**", "", f"![Figure 4]({fig_name})", ""]
    md += ["Normalised RMS error RMS(F - F_hat) / RMS(F) per DOF, along the last orbit of learning (W_hat) and in the"
           " experience phase (W_bar):", ""] + ["| law | AUH | phase | x | y | z | phi | theta | psi |",
                                                "|---|---|---|---|---|---|---|---|---|"]
    for label, a, last, exp in rows:
        md.append(f"| {label} | {a} | last orbit of learning | {_fmt(last, '.3f')} |")
        md.append(f"| {label} | {a} | experience | {_fmt(exp, '.3f')} |")
    learn_exp = [exp for label, a, last, exp in rows if label.startswith("learning")]
    learn_err = max(max(v["max_abs_error_after_tf"]) for v in learning.summary["agents"].values())
    reached = all(np.all(e[:3] <= 0.3) for e in learn_exp) and learn_err < BAND
    md += ["", f"Target (issue 6): NRMS <= 0.3 in x, y, z in the experience phase with every tracking error below 0.03:"
           f" **{'reached' if reached else 'not reached'}** (largest tracking error after t_f: {learn_err:.2e}).",
           "The paper's law leaves the learning to the DO: the disturbance observer integrates the output error and"
           " absorbs nearly all of F, so the weights stay small (NRMS about 1 in x and y). The settings that make the"
           " weights learn F: composite learning (S(x) driven by the DO's d_hat), a 15 x 15 lattice over the horizontal"
           " velocity estimate (width 1 m/s, 225 nodes), Gamma = 0.1, and the averaging window on the second orbit after"
           " t_f, when the weights have converged (averaging over the first orbit mixes weights before and after each"
           " node's first visit, and the jump at the switch destabilised the loop). The yaw row is large because F_psi is"
           " tiny (0.02 rad/s2) while the network also learns the constant part of the yaw disturbance. See"
           " docs/learning.md.", ""]

    # -- Figures 5 and 6 -------------------------------------------------------------
    log("report: ESO comparison")
    nnso = record("nnso", _run(_scenario("paper_lozenge", cfg.comparison_stop, cfg.window, learning__mode="adaptive"),
                               runs / "nnso", log))
    eso = record("eso", _run(_scenario("paper_lozenge", cfg.comparison_stop, cfg.window, learning__mode="adaptive",
                                       controller__observer="eso"), runs / "eso", log))
    a = agents[0]
    estimates = {}
    for label, result in (("NN-SO + DO", nnso), ("ESO", eso)):
        tab = result.table()
        estimates[label] = (tab["time"], _columns(tab, f"{a}_controller", "x2_hat") - _columns(tab, f"{a}_plant", "eta_dot"),
                            (_columns(tab, f"{a}_controller", "d_hat") + _columns(tab, f"{a}_controller", "F_hat"))
                            - (_columns(tab, f"{a}_plant", "a_d") + _columns(tab, f"{a}_plant", "F")))
    for fig_name, index, title, unit in (("fig5_state_observer.png", 1, "x2 estimation error x2_hat - eta_dot", ("m/s", "rad/s")),
                                         ("fig6_disturbance_observer.png", 2, "lumped-disturbance estimation error", ("m/s2", "rad/s2"))):
        fig, axes, panels = dof_axes(plt, height=8.0)
        for j, ax in panels:
            for label, values in estimates.items():
                ax.plot(values[0], values[index][:, j], lw=0.8, label=label)
            ax.set_ylabel(f"{DOF_LABELS[j].split()[0]} ({unit[j >= 3]})")
            ax.set_yscale("symlog", linthresh=1e-3)
            ax.grid(alpha=0.3)
        finish(fig, axes, f"{title}, {a}", out / fig_name)
    settle = 20.0
    md += ["## Figure 5: NN-SO versus ESO estimation of x2", "", "![Figure 5](fig5_state_observer.png)", "",
           f"RMS of x2_hat - eta_dot for t > {settle:g} s ({a}; m/s and rad/s):", ""] + _dof_header("observer")
    for label, values in estimates.items():
        mask = values[0] > settle
        md.append(f"| {label} | {_fmt(np.sqrt((values[1][mask] ** 2).mean(axis=0)))} |")
    md += ["", "## Figure 6: DO versus ESO disturbance estimation", "", "![Figure 6](fig6_disturbance_observer.png)", "",
           "The lumped term each scheme estimates is J1 tau_d + F (DO: d_hat + W' S; ESO: its extended state); the error is"
           f" against the plant's true a_d + F. RMS for t > {settle:g} s ({a}; m/s2 and rad/s2):", ""] + _dof_header("observer")
    for label, values in estimates.items():
        mask = values[0] > settle
        md.append(f"| {label} | {_fmt(np.sqrt((values[2][mask] ** 2).mean(axis=0)))} |")
    md.append("")

    # -- Figure 7 ------------------------------------------------------------------
    log("report: PPC comparison")
    ppc = record("ppc", _run(_scenario("paper_lozenge", cfg.comparison_stop, cfg.window, learning__mode="adaptive",
                                       controller__performance="ppc"), runs / "ppc", log))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    entry, fine, after_tf = {}, {}, {}
    for label, result in (("FTPPC", nnso), ("PPC", ppc)):
        tab = result.table()
        tt = tab["time"]
        e = tracking_error(tab, a, offsets[a])
        entry[label] = [time_to_stay_within(tt, e[:, j]) for j in range(6)]
        fine[label] = [time_to_stay_within(tt, e[:, j], BAND / 10) for j in range(6)]
        after_tf[label] = result.summary["agents"][a]["max_abs_error_after_tf"]
        for row, dofs in enumerate((range(3), range(3, 6))):
            axes[row].plot(tt, np.abs(e[:, list(dofs)]).max(axis=1), lw=0.9, label=label)
    for row, ax in enumerate(axes):
        ax.axhline(BAND, color="k", ls=":", lw=0.8)
        ax.set_yscale("log")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"max |e1|, {'translational (m)' if row == 0 else 'rotational (rad)'}")
        ax.legend()
        ax.grid(alpha=0.3)
    fig.suptitle(f"FTPPC versus exponential PPC, {a}")
    fig.tight_layout()
    _save(fig, out / "fig7_ftppc_vs_ppc.png")
    md += ["## Figure 7: FTPPC versus exponential PPC", "", "![Figure 7](fig7_ftppc_vs_ppc.png)", "",
           f"Time (s) after which |e1| stays below {BAND} and below {BAND / 10:g}, and the largest |e1| after"
           f" t_f (every step), {a}:", ""] + _dof_header("performance function")
    for label in entry:
        md.append(f"| {label}: |e1| < {BAND} from (s) | {_fmt(entry[label], '.2f')} |")
        md.append(f"| {label}: |e1| < {BAND / 10:g} from (s) | {_fmt(fine[label], '.2f')} |")
        md.append(f"| {label}: max |e1| after t_f | {_fmt(after_tf[label])} |")
    md += ["", "Both enter 0.03 within seconds: with errors far inside the funnel the transformation behaves like a"
           " linear feedback whose position stiffness is about 1/beta^2, so the difference shows later: the FTPF reaches"
           " beta_inf at t_f and holds the errors several times tighter than the exponential PPC, which is still at"
           " beta_inf + 4.97 e^(-0.2 t) (0.12 at 20 s).", ""]

    # -- Table 3 -------------------------------------------------------------------
    log("report: Table 3")
    from ..formation.direct import run_direct

    experience_dir = paper.run_dir / "experience"
    table3 = {}
    for mode in ("adaptive", "experience"):
        changes = {"learning__mode": mode}
        if mode == "experience":
            changes["learning__experience_file"] = str(experience_dir / "{name}.json")
        walls, direct_walls, worst = [], [], []
        for r in range(cfg.repeats):
            scenario = _scenario("paper_lozenge", cfg.table3_stop, cfg.window, **changes)
            result = record(f"table3-{mode}", _run(scenario, runs / f"table3_{mode}_{r}", log))
            walls.append(result.summary["wall_time"])
            worst.append(result.summary)
            direct_walls.append(run_direct(scenario).wall_time)
        summary = worst[-1]
        after = [max(v["max_abs_error_after_tf"][:3]) for v in summary["agents"].values()]
        after_rot = [max(v["max_abs_error_after_tf"][3:]) for v in summary["agents"].values()]
        table3[mode] = (statistics.median(walls), statistics.median(direct_walls), max(after), max(after_rot))
    md += ["## Table 3: adaptive NN control versus experience-based control", "",
           f"{cfg.table3_stop:g} s simulated, 4 AUHs, h = 0.01 s; wall time of the stepping loop, median of {cfg.repeats} run(s)"
           " on this machine. The paper: MATLAB 2021a on an Intel i5-11400.", "",
           "| method | co-simulation (FMUs) | same maths without FMI | paper | max error, translation (m) | max error, rotation (rad) | paper |",
           "|---|---|---|---|---|---|---|"]
    for mode, (wall, direct, et, er) in table3.items():
        md.append(f"| {mode} | {wall:.2f} s | {direct:.2f} s | {PAPER_TIMES[mode]:.2f} s | {et:.2e} | {er:.2e} | < 0.03 |")
    ratio = table3["experience"][0] / table3["adaptive"][0]
    ratio_direct = table3["experience"][1] / table3["adaptive"][1]
    md += ["", f"Experience / adaptive: {ratio:.3f} (co-simulation), {ratio_direct:.3f} (without FMI); paper "
           f"{PAPER_TIMES['experience'] / PAPER_TIMES['adaptive']:.3f}. With experience there is no weight update and no"
           " weight exchange (2 x 1,200 values per AUH and step through FMI), which is where the co-simulation saves most.", ""]

    # -- Communication (issue 11) ------------------------------------------------------
    md += communication_section(out, runs, plt, paper.summary, cfg.stop, cfg.window, cfg.learning_stop,
                                cfg.learning_window, cfg.quick,
                                lambda label, scenario, folder: record(label, _attempt(scenario, folder, log)), log)

    # -- deviations and provenance ---------------------------------------------------
    deviations = (REPO / "docs" / "deviations.md").read_text().split("\n", 1)[1]
    md += ["## What differs from the paper, and why", "", deviations.strip(), "",
           "## Provenance", "", "| run | scenario | scenario hash | simulated (s) | wall (s) |", "|---|---|---|---|---|"]
    for label, name, digest, reached_t, wall in provenance:
        md.append(f"| {label} | {name} | `{digest}` | {reached_t:g} | {wall:.2f} |")
    md += ["", "Versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()), ""]
    path = atomic_write_text(out / "report.md", "\n".join(md))
    plt.close("all")
    return path

