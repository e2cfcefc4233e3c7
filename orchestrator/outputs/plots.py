"""Figures (PNG): of a run folder, after the paper's Figures 2-4, and of the report.

Run folder (:func:`plot_run`):

* ``formation_paths.png``: paths in the x-y plane, the lozenge drawn at a few instants.
* ``tracking_errors.png``: ``e1 = eta - eta_d - eta*`` per DOF (from the plant's and the
  leader's outputs) inside the funnel ``+-beta``.
* ``nn_error.png``: NN approximation error ``F - F_hat`` per DOF.
* ``communication.png`` (runs with a weight exchange, from ``communication.csv``): the
  broadcast instants per AUH and the consensus error of the published weights over time.

Report (:func:`report_figures`, one function per figure, each returning its path): the
series come from :mod:`orchestrator.outputs.evidence`, which computes the numbers the
report states about them.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ..master.recorder import read_table
from .evidence import BAND, Evidence, Runs, agent_offsets, columns, estimation_errors, tracking_error

DOF_LABELS = ["x (m)", "y (m)", "z (m)", "phi (rad)", "theta (rad)", "psi (rad)"]
#: Instants at which Figure 2 draws the formation's shape.
SHAPE_INSTANTS = 6
#: The report's figure files, in the report's order.
REPORT_FIGURES = ("fig2_formation.png", "fig3_tracking.png", "fig4_nn_error_paper.png", "fig4_nn_error_learning.png",
                  "fig5_state_observer.png", "fig6_disturbance_observer.png", "fig7_ftppc_vs_ppc.png")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)
    return path


class PlotInputError(ValueError):
    """A run folder cannot be plotted; ``str(err)`` names the file and the fix."""


RERUN = "give a folder written by 'auh-formation run' (or run the scenario again)"


def load_run(run_dir: str | Path) -> tuple[dict, dict]:
    """``(table, summary)`` of a run folder, checked; :class:`PlotInputError` names what is wrong.

    ``summary`` is ``{}`` when the folder has no summary.json.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise PlotInputError(f"{run_dir}: no such folder; {RERUN}")
    csv = run_dir / "results.csv"
    if not csv.is_file():
        raise PlotInputError(f"{run_dir}: no results.csv here; {RERUN}")
    table = _read_results(csv)
    summary = _read_summary(run_dir / "summary.json")
    for column in ("time", "leader.eta_d[1]", "leader.eta_d[2]"):
        if column not in table:
            raise PlotInputError(f"{csv}: no column {column!r}; {RERUN}")
    agents = _agents(table, summary)
    if not agents:
        raise PlotInputError(f"{csv}: no AUH columns (<name>_plant.eta[1..6]); {RERUN}")
    for a in agents:
        missing = [f"{a}_plant.eta[{j + 1}]" for j in range(6) if f"{a}_plant.eta[{j + 1}]" not in table]
        if missing:
            raise PlotInputError(f"{csv}: no column {missing[0]!r} for the AUH {a!r} of summary.json; {RERUN}")
    return table, summary


def _agents(table: dict, summary: dict) -> list[str]:
    """The AUHs of a run: from the summary, else from the table's ``<name>_plant.eta[1]`` columns."""
    return list(summary.get("agents", {}) or sorted({c[: -len("_plant.eta[1]")] for c in table if c.endswith("_plant.eta[1]")}))


def _read_results(csv: Path) -> dict:
    try:
        with open(csv, encoding="utf-8") as f:
            header, second = f.readline(), f.readline()
    except (OSError, UnicodeDecodeError) as err:
        raise PlotInputError(f"{csv}: cannot read it as text ({err}); {RERUN}") from None
    if not header.strip():
        raise PlotInputError(f"{csv}: the file is empty; {RERUN}")
    if not second.strip():
        raise PlotInputError(f"{csv}: a header but no rows (the run stopped before its first output); {RERUN}")
    try:
        table = read_table(csv)
    except (ValueError, IndexError) as err:
        raise PlotInputError(f"{csv}: not a results table ({str(err).splitlines()[0]}); {RERUN}") from None
    n_columns = len(header.strip().split(","))
    if len(table) != n_columns or any(len(v) == 0 for v in table.values()):
        raise PlotInputError(f"{csv}: the rows do not match the {n_columns} header columns; {RERUN}")
    return table


def _read_summary(path: Path) -> dict:
    if not path.exists():
        return {}
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise PlotInputError(f"{path}: not valid JSON ({err}; truncated?); run the scenario again, or delete "
                             "summary.json to plot the table alone") from None
    agents = summary.get("agents") if isinstance(summary, dict) else None
    if agents is None and isinstance(summary, dict) and "system" in summary:
        raise PlotInputError(f"{path}: a run of a system structure ({summary['system'].get('source')}), not of a "
                             "formation scenario: plot draws a formation's figures; results.csv holds every output")
    if not isinstance(agents, dict) or not all(
        isinstance(a, dict) and isinstance(a.get("offset"), list) and len(a["offset"]) == 6 for a in agents.values()
    ):
        raise PlotInputError(f"{path}: no 'agents' table with a 6-element 'offset' per AUH; run the scenario again, "
                             "or delete summary.json to plot the table alone")
    return summary


def plot_run(run_dir: str | Path) -> list[Path]:
    """Draw every figure the results table allows; returns the files written.

    Raises :class:`PlotInputError` for a folder that holds no readable run (see :func:`load_run`).
    """
    run_dir = Path(run_dir)
    table, summary = load_run(run_dir)
    agents = _agents(table, summary)
    offsets = {a: np.array(summary["agents"][a]["offset"], float) if summary else np.zeros(6) for a in agents}
    plt = _pyplot()
    written = [formation_paths(plt, table, agents, run_dir / "formation_paths.png")]
    written.append(tracking_errors(plt, table, agents, offsets, summary, run_dir / "tracking_errors.png"))
    if all(f"{a}_plant.F[1]" in table and f"{a}_controller.F_hat[1]" in table for a in agents):
        written.append(nn_error(plt, table, agents, summary, run_dir / "nn_error.png"))
    if (run_dir / "communication.csv").is_file():
        communication = _read_results(run_dir / "communication.csv")
        written.append(communication_figure(plt, communication, agents, summary, run_dir / "communication.png"))
    plt.close("all")
    return written


def formation_paths(plt, table, agents, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 7))
    t = table["time"]
    ax.plot(table["leader.eta_d[1]"], table["leader.eta_d[2]"], "k--", lw=0.8, label="virtual leader")
    for a in agents:
        ax.plot(table[f"{a}_plant.eta[1]"], table[f"{a}_plant.eta[2]"], lw=1.0, label=a)
    xy = np.array([[table[f"{a}_plant.eta[1]"], table[f"{a}_plant.eta[2]"]] for a in agents])  # (n, 2, rows)
    for instant in np.linspace(t[0], t[-1], SHAPE_INSTANTS):
        k = int(np.argmin(np.abs(t - instant)))
        pts = xy[:, :, k]
        order = np.argsort(np.arctan2(pts[:, 1] - pts[:, 1].mean(), pts[:, 0] - pts[:, 0].mean()))
        ring = pts[np.r_[order, order[:1]]]
        ax.plot(ring[:, 0], ring[:, 1], "-", color="0.4", lw=0.8)
        ax.plot(pts[:, 0], pts[:, 1], "o", color="0.2", ms=3)
        ax.annotate(f"{t[k]:.0f} s", pts.mean(axis=0), fontsize=7, ha="center", va="center")
    ax.set_xlabel("x (m, north)")
    ax.set_ylabel("y (m, east)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Formation paths and shape (paper Fig. 2)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _phase_lines(ax, summary):
    agents = list(summary.get("agents", {}).values())
    if agents:
        for value, style in ((agents[0].get("t_f"), ":"), (agents[0].get("t_b"), "-.")):
            if value is not None and math.isfinite(value):
                ax.axvline(value, color="0.5", ls=style, lw=0.8)


def dof_axes(plt, height: float = 9.0):
    """A 3 x 2 grid, one panel per DOF (x, y, z down the left; phi, theta, psi on the right)."""
    fig, axes = plt.subplots(3, 2, figsize=(11, height), sharex=True)
    return fig, axes, list(enumerate(axes.T.ravel()))


def finish(fig, axes, title: str, path: Path) -> Path:
    axes[0, 0].legend(fontsize=7, ncol=2)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def tracking_errors(plt, table, agents, offsets, summary, path: Path) -> Path:
    fig, axes, panels = dof_axes(plt)
    t = table["time"]
    for j, ax in panels:
        for a in agents:
            ax.plot(t, tracking_error(table, a, offsets[a])[:, j], lw=0.9, label=a)
        beta = table.get(f"{agents[0]}_controller.beta[{j + 1}]") if agents else None
        if beta is not None:
            ax.plot(t, beta, "k-", lw=0.7, label="+-beta")
            ax.plot(t, -beta, "k-", lw=0.7)
        ax.set_yscale("symlog", linthresh=1e-3)
        ax.set_ylabel(f"e1 {DOF_LABELS[j]}")
        _phase_lines(ax, summary)
        ax.grid(alpha=0.3)
    return finish(fig, axes, "Tracking errors inside the funnel (paper Fig. 3); dotted: t_f, dash-dot: t_b "
                  "(experience from here)", path)


def nn_error(plt, table, agents, summary, path: Path) -> Path:
    fig, axes, panels = dof_axes(plt)
    t = table["time"]
    for j, ax in panels:
        for a in agents:
            ax.plot(t, table[f"{a}_plant.F[{j + 1}]"] - table[f"{a}_controller.F_hat[{j + 1}]"], lw=0.8, label=a)
        ax.set_ylabel(f"F - F_hat, DOF {j + 1} ({'m/s2' if j < 3 else 'rad/s2'})")
        _phase_lines(ax, summary)
        ax.grid(alpha=0.3)
    return finish(fig, axes, "NN approximation error F - W' S(x) (paper Fig. 4)", path)


def broadcast_instants(t: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Times (s) of the rows at which a broadcast counter moved since the previous row.

    With rows at the output interval a mark stands for one or more broadcasts in the
    interval ending there; the first row (the broadcast at ``t0``) counts as one.
    """
    counts = np.asarray(counts)
    moved = np.r_[counts[:1] > 0, np.diff(counts) > 0]
    return np.asarray(t)[moved]


def communication_figure(plt, communication, agents, summary, path: Path) -> Path:
    """Broadcast instants per AUH (top) and the consensus error
    ``max_i ||W_i - mean W||_F / ||mean W||_F`` of the published weights (bottom)."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(11, 6), sharex=True, gridspec_kw={"height_ratios": [1, 1.4]})
    t = communication["time"]
    network = summary.get("network", {}) if summary else {}
    for row, a in enumerate(agents):
        counts = communication.get(f"{a}.broadcasts")
        if counts is None:
            continue
        sent = network.get("agents", {}).get(a, {}).get("broadcasts", int(counts[-1]))
        top.eventplot([broadcast_instants(t, counts)], lineoffsets=row, linelengths=0.8, linewidths=0.6)
        top.annotate(f"{sent}", (t[-1], row), xytext=(4, 0), textcoords="offset points", va="center", fontsize=7)
    top.set_yticks(range(len(agents)), agents)
    top.set_ylabel("broadcasts")
    top.set_title("Broadcast instants per AUH (a mark per output interval with a broadcast; total at the right)")
    bottom.plot(t, communication["consensus_error"], "k-", lw=0.9)
    bottom.set_yscale("symlog", linthresh=1e-3)
    bottom.set_ylabel("consensus error (1)")
    bottom.set_xlabel("t (s)")
    for ax in (top, bottom):
        _phase_lines(ax, summary or {})
        ax.grid(alpha=0.3)
    title = "Weight exchange"
    if network:
        title += " (ideal network)" if network.get("ideal") else (f": {network['totals']['lost']} of "
                 f"{network['totals']['lost'] + network['totals']['delivered']} messages lost")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


# -- the report's figures ----------------------------------------------------------------


def report_figures(runs: Runs, evidence: Evidence, out: Path) -> list[Path]:
    """Draw every figure of the report into ``out`` (names :data:`REPORT_FIGURES`); ``evidence`` labels them."""
    cfg, paper = runs.cfg, runs.results["paper"]
    agents = list(paper.summary["agents"])
    offset = agent_offsets(paper)
    agent = agents[0]
    plt = _pyplot()
    written = [formation_paths(plt, paper.table(), agents, out / REPORT_FIGURES[0]),
               fig3_tracking(paper.table(), offset, cfg.window, out / REPORT_FIGURES[1]),
               fig4_nn_error(paper.table(), agents[:2], cfg.window[1], evidence.learning.labels["paper"], out / REPORT_FIGURES[2]),
               fig4_nn_error(runs.results["learning"].table(), agents[:2], cfg.learning_window[1], evidence.learning.labels["learning"], out / REPORT_FIGURES[3])]
    estimates = {label: estimation_errors(runs.results[key].table(), agent) for label, key in (("NN-SO + DO", "nnso"), ("ESO", "eso"))}
    written.append(fig_estimation({k: (v[0], v[1]) for k, v in estimates.items()}, ("m/s", "rad/s"),
                                  f"x2 estimation error x2_hat - eta_dot, {agent}", out / REPORT_FIGURES[4]))
    written.append(fig_estimation({k: (v[0], v[2]) for k, v in estimates.items()}, ("m/s2", "rad/s2"),
                                  f"lumped-disturbance estimation error, {agent}", out / REPORT_FIGURES[5]))
    errors = {}
    for label, key in (("FTPPC", "nnso"), ("PPC", "ppc")):
        table = runs.results[key].table()
        errors[label] = (table["time"], tracking_error(table, agent, offset[agent]))
    written.append(fig7_ftppc_vs_ppc(errors, f"FTPPC versus exponential PPC, {agent}", out / REPORT_FIGURES[6]))
    plt.close("all")
    return written


def fig3_tracking(table, offsets: dict, window: tuple[float, float], path: Path) -> Path:
    """Figure 3: every AUH's ``e1`` per DOF inside the first AUH's funnel ``+-beta`` (m, rad).

    Dotted: ``t_a`` (the learning window opens); dash-dot: ``t_b`` (experience after).
    """
    fig, axes, panels = dof_axes(_pyplot())
    t = table["time"]
    errors = {a: tracking_error(table, a, offset) for a, offset in offsets.items()}
    beta = columns(table, f"{next(iter(offsets))}_controller", "beta")
    for j, ax in panels:
        for a, e in errors.items():
            ax.plot(t, e[:, j], lw=0.9, label=a)
        ax.plot(t, beta[:, j], "k-", lw=0.7, label="+-beta (FTPF)")
        ax.plot(t, -beta[:, j], "k-", lw=0.7)
        ax.set_yscale("symlog", linthresh=1e-3)
        ax.axvline(window[0], color="0.5", ls=":", lw=0.8)
        ax.axvline(window[1], color="0.5", ls="-.", lw=0.8)
        ax.set_ylabel(f"e1 {DOF_LABELS[j]}")
        ax.grid(alpha=0.3)
    return finish(fig, axes, "Tracking errors in the FTPF: adaptive until t_b (dash-dot), experience after", path)


def fig4_nn_error(table, agents: list[str], t_b: float, law: str, path: Path) -> Path:
    """Figure 4: ``F - F_hat`` of two AUHs, translational (m/s2) and rotational (rad/s2) rows."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, len(agents), figsize=(11, 7), sharex=True, squeeze=False)
    t = table["time"]
    for col, a in enumerate(agents):
        error = columns(table, f"{a}_plant", "F") - columns(table, f"{a}_controller", "F_hat")
        for row, dofs in enumerate((range(3), range(3, 6))):
            ax = axes[row, col]
            for j in dofs:
                ax.plot(t, error[:, j], lw=0.8, label=DOF_LABELS[j].split()[0])
            ax.axvline(t_b, color="0.5", ls="-.", lw=0.8)
            ax.set_title(f"{a}, {'translational (m/s2)' if row == 0 else 'rotational (rad/s2)'}", fontsize=9)
            ax.legend(fontsize=7)
            ax.grid(alpha=0.3)
    fig.suptitle(f"F - F_hat, {law}; dash-dot: t_b, experience after")
    fig.tight_layout()
    return _save(fig, path)


def fig_estimation(series: dict[str, tuple[np.ndarray, np.ndarray]], units: tuple[str, str], title: str,
                   path: Path) -> Path:
    """Figures 5 and 6: an estimation error per DOF, one line per scheme (``units``: translation, rotation)."""
    fig, axes, panels = dof_axes(_pyplot(), height=8.0)
    for j, ax in panels:
        for label, (t, error) in series.items():
            ax.plot(t, error[:, j], lw=0.8, label=label)
        ax.set_ylabel(f"{DOF_LABELS[j].split()[0]} ({units[j >= 3]})")
        ax.set_yscale("symlog", linthresh=1e-3)
        ax.grid(alpha=0.3)
    return finish(fig, axes, title, path)


def fig7_ftppc_vs_ppc(errors: dict[str, tuple[np.ndarray, np.ndarray]], title: str, path: Path) -> Path:
    """Figure 7: largest ``|e1|`` over the translational (m) and rotational (rad) DOFs per scheme."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for label, (t, e) in errors.items():
        for row, dofs in enumerate((range(3), range(3, 6))):
            axes[row].plot(t, np.abs(e[:, list(dofs)]).max(axis=1), lw=0.9, label=label)
    for row, ax in enumerate(axes):
        ax.axhline(BAND, color="k", ls=":", lw=0.8)
        ax.set_yscale("log")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"max |e1|, {'translational (m)' if row == 0 else 'rotational (rad)'}")
        ax.legend()
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)
