"""The report's section "Communication" (issue 11): the formation over a sparing or lossy network.

Runs the paper scenario through the co-simulation master with event-triggered broadcasting
at several relative thresholds and over Bernoulli-lossy, delayed networks at several loss
rates, and the composite-learning scenario (scenarios/learning_lozenge.toml, where the
learned weights carry most of F) over an ideal and a dead network. Reports, from each
run's summary.json: the largest tracking error after ``t_f``, the consensus errors of
``W_hat`` (largest after ``t_f``) and of ``W_bar``, and the values sent; draws them
against the threshold and the loss rate; and says where the formation breaks (an error
after ``t_f`` of :data:`BAND` or more).

:func:`communication_section` is called by :func:`orchestrator.outputs.report.build_report`
and returns Markdown lines.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..formation.scenario import parse_scenario
from ..tooling.build import REPO
from .plots import _save

#: Tracking error (m, rad) at or above which the formation counts as broken (the paper's bound).
BAND = 0.03
#: Relative trigger thresholds (1) at ``min_interval`` = :data:`MIN_INTERVAL`, and loss rates
#: (per message, with :data:`DELAY`); the quick report runs the first and last of each.
THRESHOLDS = (0.02, 0.05, 0.2, 1.0)
LOSSES = (0.3, 0.6, 0.9, 1.0)
MIN_INTERVAL = 0.1  # s
DELAY = 0.1  # s
SEED = 2024


@dataclass(frozen=True)
class Point:
    """One run of a sweep: its setting and the numbers of its summary.json."""

    setting: float
    max_error: float  # largest |e1| after t_f, all AUHs and DOFs (m or rad)
    consensus: float | None  # largest consensus error of W_hat after t_f (1)
    consensus_bar: float | None  # consensus error of W_bar at the end (1)
    values_sent: int
    lost: int
    messages: int  # delivered + lost
    failed: str | None = None  # why the run stopped early (then max_error is inf: broken)


def point(setting: float, summary: dict) -> Point:
    """The :class:`Point` of a run's summary (a ``network`` object required); a run that did not
    complete (the vehicles diverged) counts as broken, with an infinite error."""
    network = summary["network"]
    totals = network["totals"]
    failed = None if summary.get("complete", True) else f"stopped at t = {summary['time_reached']:g} s: {summary['error']}"
    error = max(max(a["max_abs_error_after_tf"]) for a in summary["agents"].values()) if failed is None else math.inf
    return Point(setting, error, network["consensus_error"], network["consensus_error_experience"], totals["values_sent"],
                 totals["lost"], totals["lost"] + totals["delivered"], failed)


def network_scenario(name: str, stop: float, window, trigger: dict | None = None, network: dict | None = None):
    """A shipped scenario shortened to ``stop`` (s), with its learning ``window`` (s), the trigger
    parameters ``trigger`` in the controller and a ``[network]`` table ``network``."""
    path = REPO / "scenarios" / f"{name}.toml"
    raw = tomllib.loads(path.read_text())
    raw["simulation"]["stop_time"] = stop
    raw["learning"]["window"] = list(window)
    raw["controller"]["parameters"].update(trigger or {})
    if network is not None:
        raw["network"] = network
    return parse_scenario(copy.deepcopy(raw), path)


def breaking_point(points: list[Point], band: float = BAND) -> Point | None:
    """The first point (in sweep order) whose error after ``t_f`` reaches ``band``; None if none does."""
    return next((p for p in points if not p.max_error < band), None)


def _fmt(value, spec=".2e") -> str:
    if value is None:
        return "-"
    return "diverged" if math.isinf(value) else format(value, spec)


def sweep_figure(plt, sweeps: dict, path: Path) -> Path:
    """Error after ``t_f``, consensus errors and values sent against each sweep's setting."""
    fig, axes = plt.subplots(len(sweeps), 3, figsize=(12, 3.6 * len(sweeps)), squeeze=False)
    for row, (label, (reference, points)) in enumerate(sweeps.items()):
        x = [p.setting for p in points]
        ax_e, ax_c, ax_v = axes[row]
        ax_e.plot(x, [p.max_error if p.failed is None else np.nan for p in points], "o-", label="sweep")
        for p in points:
            if p.failed is not None:
                ax_e.axvline(p.setting, color="r", lw=1.5, label="diverged")
        ax_e.axhline(reference.max_error, color="0.4", ls="--", lw=0.8, label="ideal, every step")
        ax_e.axhline(BAND, color="r", ls=":", lw=0.8, label=f"{BAND} (breaks)")
        ax_e.set_ylabel("max |e1| after t_f (m, rad)")
        ax_e.set_yscale("log")
        for name, attr in (("W_hat after t_f", "consensus"), ("W_bar", "consensus_bar")):
            ax_c.plot(x, [getattr(p, attr) if getattr(p, attr) is not None else np.nan for p in points], "o-", label=name)
        ax_c.set_ylabel("consensus error (1)")
        ax_v.plot(x, [p.values_sent for p in points], "o-")
        ax_v.axhline(reference.values_sent, color="0.4", ls="--", lw=0.8)
        ax_v.set_ylabel("values sent")
        ax_v.set_yscale("log")
        for ax in axes[row]:
            ax.set_xlabel(label)
            ax.grid(alpha=0.3)
        ax_e.legend(fontsize=7)
        ax_c.legend(fontsize=7)
    fig.suptitle("Communication: tracking, consensus and load (dashed: ideal network, weights sent every step)")
    fig.tight_layout()
    return _save(fig, path)


def _table(label: str, reference: Point, points: list[Point]) -> list[str]:
    lines = [f"| {label} | max error after t_f | consensus W_hat after t_f | consensus W_bar | values sent | "
             "messages lost |", "|---|---|---|---|---|---|"]
    for name, p in [("ideal, every step", reference)] + [(f"{p.setting:g}", p) for p in points]:
        lines.append(f"| {name} | {_fmt(p.max_error)} | {_fmt(p.consensus)} | {_fmt(p.consensus_bar)} | "
                     f"{p.values_sent:,} | {p.lost:,} of {p.messages:,} |")
    return lines + [""]


def _verdict(what: str, points: list[Point], reference: Point) -> str:
    broken = breaking_point(points)
    if broken is not None and broken.failed is not None:
        return f"{what}: the formation breaks at {broken.setting:g}: the run {broken.failed}."
    if broken is not None:
        return (f"{what}: the formation breaks at {broken.setting:g} (largest error after t_f {broken.max_error:.2e}, "
                f"{broken.max_error / BAND:.2f} x the bound {BAND}).")
    worst = max(points, key=lambda p: p.max_error)
    return (f"{what}: the formation never breaks over the sweep; the largest error after t_f is {worst.max_error:.2e}"
            f" (at {worst.setting:g}), {worst.max_error / reference.max_error:.2f} x the ideal network's "
            f"{reference.max_error:.2e}, {BAND / worst.max_error:.0f} times inside the bound {BAND}.")


def communication_section(out: Path, runs: Path, plt, paper_summary: dict, stop: float, window, learning_stop: float,
                          learning_window, quick: bool, run, log=print) -> list[str]:
    """Run the sweeps and return the section's Markdown; draws ``out/communication_sweeps.png``.

    Parameters
    ----------
    out, runs : Path
        The report folder and its run folders.
    plt : module
        matplotlib.pyplot.
    paper_summary : dict
        summary.json of the report's paper run (ideal network): the reference.
    stop, learning_stop : float
        Stop times (s) of the paper and the learning runs.
    window, learning_window : tuple of float
        Their learning windows (s).
    quick : bool
        Run the first and last setting of each sweep only.
    run : callable
        ``run(label, scenario, folder) -> Result`` (the report's runner, which records provenance).
    """
    thresholds = THRESHOLDS[::len(THRESHOLDS) - 1] if quick else THRESHOLDS
    losses = LOSSES[::len(LOSSES) - 1] if quick else LOSSES
    log("report: communication")
    reference = point(0.0, paper_summary)
    triggered = [point(r, run(f"trigger-{r:g}", network_scenario(
        "paper_lozenge", stop, window, {"trigger_rel": r, "min_interval": MIN_INTERVAL}), runs / f"trigger_{r:g}").summary)
        for r in thresholds]
    lossy = [point(p, run(f"loss-{p:g}", network_scenario(
        "paper_lozenge", stop, window, network={"seed": SEED, "loss": p, "delay": DELAY}), runs / f"loss_{p:g}").summary)
        for p in losses]
    learning = {p: point(p, run(f"learning-loss-{p:g}", network_scenario(
        "learning_lozenge", learning_stop, learning_window, network={"seed": SEED, "loss": p, "delay": DELAY}),
        runs / f"learning_loss_{p:g}").summary) for p in (0.0, 1.0)}
    sweep_figure(plt, {"trigger_rel (min_interval 0.1 s)": (reference, triggered),
                       f"loss rate (delay {DELAY:g} s)": (reference, lossy)}, out / "communication_sweeps.png")
    md = ["## Communication", "",
          "The paper exchanges the weights perfectly, every step; its conclusion names reliable communication as its"
          " limitation. Below, the paper scenario through the co-simulation master with event-triggered broadcasting"
          f" (broadcast when ||W - W_b||_F >= trigger_rel ||W||_F, at most every {MIN_INTERVAL:g} s) and over a"
          f" lossy network (Bernoulli loss per message and link, {DELAY:g} s delay, seed {SEED}); every number is from"
          " the run's summary.json (`network` object).", "",
          "![Communication sweeps](communication_sweeps.png)", ""]
    md += _table("trigger_rel", reference, triggered) + _table("loss rate", reference, lossy)
    md += [_verdict("Event triggering", triggered, reference), "", _verdict("Loss", lossy, reference), ""]
    ideal, dead = learning[0.0], learning[1.0]
    md += ["The paper's learning law leaves nearly all of F to the disturbance observer, so its weights are tiny and"
           " losing them costs nothing. With the composite learning of scenarios/learning_lozenge.toml, where the"
           " weights carry F:", "",
           "| learning_lozenge | max error after t_f | consensus W_hat after t_f | consensus W_bar | messages lost |",
           "|---|---|---|---|---|"]
    for label, p in (("lossless (0.1 s delay)", ideal), ("every message lost", dead)):
        md.append(f"| {label} | {_fmt(p.max_error)} | {_fmt(p.consensus)} | {_fmt(p.consensus_bar)} | "
                  f"{p.lost:,} of {p.messages:,} |")
    md += ["", "With every message lost each AUH learns alone, and its neighbour sum holds the t0 weights"
           " (docs/deviations.md D39), so the consensus term pulls its weights back towards them: "
           + _learning_verdict(ideal, dead), ""]
    return md


def _learning_verdict(ideal: Point, dead: Point) -> str:
    """What losing every message does to the composite learning, in numbers."""
    if dead.failed is not None:
        return f"the formation breaks; the run {dead.failed}."
    state = "broken" if not dead.max_error < BAND else "still inside the bound"
    if ideal.failed is not None:
        return f"the lossless run {ideal.failed}; without messages the error after t_f is {dead.max_error:.2e} ({state})."
    return (f"the error after t_f is {dead.max_error / ideal.max_error:.2f} x the lossless run's ({state} at"
            f" {dead.max_error:.2e}).")
