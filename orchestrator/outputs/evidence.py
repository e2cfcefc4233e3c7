"""The report's evidence: the runs each section needs and every number the report states.

:func:`run_all` runs the scenarios (through the FMUs) into a :class:`Runs`;
:func:`compute_evidence` turns them into an :class:`Evidence` of plain dataclasses, which
:mod:`orchestrator.outputs.report` renders as Markdown and :mod:`orchestrator.outputs.plots`
draws. Nothing here draws or formats; the metric functions are pure and unit-tested
against hand computations (tests/test_evidence.py).

Scenario changes go through :func:`orchestrator.formation.scenario.with_overrides`.
"""

from __future__ import annotations

import datetime
import math
import statistics
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from auh_formation.controller import ControllerParameters
from auh_formation.performance import ExponentialPerformance, FiniteTimePerformance

from ..formation.scenario import Scenario, load_scenario, with_overrides
from ..formation.structure import DOF
from ..runner import Result, prepare, run_scenario, versions
from ..tooling.build import REPO

SCENARIOS = REPO / "scenarios"
#: Wall times of the paper's Table 3 (s, MATLAB 2021a on an Intel i5-11400).
PAPER_TIMES = {"adaptive": 97.62, "experience": 83.67}
#: The tracking-error band of the paper's claims (m or rad).
BAND = 0.03
#: Target NRMS of the learning made real in x, y, z (issue 6).
NRMS_TARGET = 0.3
#: One period of the paper's leader orbit (omega = 0.1 rad/s), s.
TWO_PI_20 = 20.0 * math.pi
MODES = ("adaptive", "experience")


@dataclass(frozen=True)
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


# -- pure metrics ------------------------------------------------------------------------


def nrms(F: np.ndarray, F_hat: np.ndarray) -> np.ndarray:
    """Normalised RMS error of an approximation per column (the report's Figure 4 table).

    Parameters
    ----------
    F, F_hat : ndarray, shape (n, m)
        The true lumped uncertainty ``F`` and the network's ``F_hat = W' S(x)`` (paper
        eq. 30), rows in time (m/s2 or rad/s2).

    Returns
    -------
    ndarray, shape (m,)
        ``RMS(F - F_hat) / RMS(F)`` (1): 0 is exact, 1 is as bad as ``F_hat = 0``; nan
        for no rows.
    """
    if len(F) == 0:
        return np.full(np.shape(F)[1], np.nan)
    return rms(F - F_hat) / rms(F)


def rms(values: np.ndarray) -> np.ndarray:
    """Root mean square per column (units of ``values``); nan for no rows."""
    values = np.asarray(values, dtype=float)
    if len(values) == 0:
        return np.full(values.shape[1:], np.nan)
    return np.sqrt((values**2).mean(axis=0))


def time_to_stay_within(t: np.ndarray, e: np.ndarray, band: float = BAND) -> float:
    """First recorded time after which ``|e| < band`` for good (Figure 7 table).

    Parameters
    ----------
    t : ndarray, shape (n,)
        Recorded instants (s).
    e : ndarray, shape (n,)
        A tracking error ``e1`` of one DOF (m or rad).
    band : float
        The band (units of ``e``); ``|e| == band`` counts as outside.

    Returns
    -------
    float
        ``t`` of the sample after the last one outside (``t[0]`` if none is), nan if the
        last sample is outside.
    """
    outside = np.flatnonzero(np.abs(e) >= band)
    if outside.size == 0:
        return float(t[0])
    if outside[-1] + 1 >= len(t):
        return math.nan
    return float(t[outside[-1] + 1])


def worst_abs(errors: list[np.ndarray], mask: np.ndarray) -> np.ndarray:
    """Largest ``|e|`` per DOF over the rows in ``mask`` and every error array (nan if none)."""
    if not mask.any():
        return np.full(DOF, np.nan)
    return np.max([np.abs(e[mask]).max(axis=0) for e in errors], axis=0)


def ppc_width(beta_0, beta_inf, rate: float, t: float) -> np.ndarray:
    """Width of the exponential PPC funnel (the paper's baseline, ref. [18]; deviations D18).

    Parameters
    ----------
    beta_0, beta_inf : array_like
        Initial and final widths per DOF (m or rad), the controller's parameters.
    rate : float
        Decay rate ``ppc_rate`` (1/s).
    t : float
        Time (s).

    Returns
    -------
    ndarray
        ``(beta_0 - beta_inf) e^(-rate t) + beta_inf`` (m or rad).
    """
    return ExponentialPerformance(np.asarray(beta_0, float), np.asarray(beta_inf, float), rate)(t)[0]


def ftpf_width(beta_0, beta_inf, k2: float, t_f: float, t: float) -> np.ndarray:
    """Width of the finite-time performance function (paper eq. 7, closed form).

    Parameters
    ----------
    beta_0, beta_inf : array_like
        Initial and final widths per DOF (m or rad; the paper's rho_0, rho_inf).
    k2 : float
        Exponent, 0 < k2 < 1.
    t_f, t : float
        Convergence time and time (s).

    Returns
    -------
    ndarray
        ``beta(t)`` (m or rad); ``beta_inf`` from ``t_f`` on.
    """
    return FiniteTimePerformance(np.asarray(beta_0, float), np.asarray(beta_inf, float), k2, t_f)(t)[0]


def exchanged_values(nodes: int) -> int:
    """Weights one AUH sends (``W_hat``) and receives (``W_sum``) per exchange: ``DOF * nodes`` each."""
    return DOF * nodes


def orbits_after(t: float, t_f: float, period: float) -> float:
    """How many leader orbits of ``period`` s after ``t_f`` the instant ``t`` (s) lies."""
    return (t - t_f) / period


def lattice_side(nodes: int, dims: int) -> int | None:
    """Nodes per axis of a ``dims``-dimensional square lattice of ``nodes`` (None if not one)."""
    side = round(nodes ** (1.0 / dims))
    return side if side**dims == nodes else None


# -- series from a results table -----------------------------------------------------------


def columns(table, prefix: str, name: str) -> np.ndarray:
    """The six columns ``prefix.name[1..6]`` of a results table, shape ``(n, 6)``."""
    return np.column_stack([table[f"{prefix}.{name}[{j + 1}]"] for j in range(DOF)])


def tracking_error(table, agent: str, offset: np.ndarray) -> np.ndarray:
    """``eta - eta_d - eta*`` from the plant's and leader's columns, shape ``(n, 6)`` (m, rad)."""
    return columns(table, f"{agent}_plant", "eta") - columns(table, "leader", "eta_d") - np.asarray(offset)


def estimation_errors(table, agent: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, x2_hat - eta_dot, lumped estimate - (a_d + F))`` of one AUH (s, m/s and rad/s, m/s2 and rad/s2).

    The lumped estimate is ``d_hat + F_hat`` (DO: ``d_hat + W' S``; ESO: its extended state).
    """
    c, p = f"{agent}_controller", f"{agent}_plant"
    x2 = columns(table, c, "x2_hat") - columns(table, p, "eta_dot")
    lumped = (columns(table, c, "d_hat") + columns(table, c, "F_hat")) - (columns(table, p, "a_d") + columns(table, p, "F"))
    return table["time"], x2, lumped


def controller_parameter(scenario: Scenario, name: str, agent: int = 0) -> np.ndarray:
    """A controller parameter of one agent as the FMU gets it: the agent's, the scenario's, else the default."""
    merged = {**scenario.controller_parameters, **scenario.learning_parameters,
              **scenario.agents[agent].controller_parameters}
    if name in merged:
        return np.asarray(merged[name])
    defaults = ControllerParameters()
    network = {f.name: getattr(defaults.network, f.name) for f in fields(defaults.network)}
    network["centre_layout"] = network.pop("layout")  # the FMU's name of NetworkShape.layout
    return np.asarray(network[name] if name in network else getattr(defaults, name))


# -- evidence --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Provenance:
    """One run: label, scenario name, scenario hash (hex), simulated (s) and wall (s) time."""

    label: str
    scenario: str
    digest: str
    simulated: float
    wall: float


@dataclass(frozen=True)
class Tracking:
    """Figure 3: largest ``|e1|`` per DOF and phase (m, rad) and funnel violations."""

    agents: int
    t_f: float
    worst: dict[str, np.ndarray]  # "adaptive" and "experience"
    violations: int


@dataclass(frozen=True)
class NnRow:
    """One AUH's NRMS per DOF along the last orbit of learning and in the experience phase."""

    law: str
    agent: str
    last_orbit: np.ndarray
    experience: np.ndarray


@dataclass(frozen=True)
class LearningSettings:
    """The learning made real: what the text says about its network (from the scenario)."""

    nodes: int
    side: int | None  # nodes per axis of the horizontal-velocity lattice
    width: float  # m/s
    Gamma: float
    window_orbits: tuple[float, float]  # the averaging window in orbits after t_f


@dataclass(frozen=True)
class Learning:
    """Figure 4: NRMS table, the issue-6 target, the paper law's x-y NRMS range, F_psi's size."""

    rows: tuple[NnRow, ...]
    reached: bool
    largest_error: float  # largest tracking error after t_f of the learning run (m or rad)
    paper_nrms_xy: tuple[float, float]  # paper's law, experience phase, x and y
    learned_nrms_psi: float  # learning made real, experience phase, yaw
    f_psi_rms: float  # RMS of F_psi in the experience phase (rad/s2)
    settings: LearningSettings
    labels: dict[str, str]  # law -> its description (from the scenarios)


@dataclass(frozen=True)
class Observers:
    """Figures 5 and 6: RMS estimation errors per DOF after ``settle`` s, per scheme."""

    agent: str
    settle: float
    x2: dict[str, np.ndarray]
    lumped: dict[str, np.ndarray]


@dataclass(frozen=True)
class Performance:
    """Figure 7: entry times (s), largest errors after t_f, and the PPC funnel at t_f."""

    agent: str
    band: float
    entry: dict[str, list[float]]
    fine: dict[str, list[float]]  # entry into band / 10
    after_tf: dict[str, np.ndarray]
    t_f: float
    ppc_amplitude: float  # beta_0 - beta_inf, x (m)
    ppc_rate: float  # 1/s
    ppc_at_tf: float  # m
    ftpf_at_tf: float  # m
    tighter: tuple[float, float]  # range over DOF of PPC / FTPPC largest error after t_f


@dataclass(frozen=True)
class Table3Row:
    """Median wall times (s) and largest errors after t_f (m, rad) of one learning mode."""

    mode: str
    wall: float
    direct: float
    translation: float
    rotation: float
    paper: float


@dataclass(frozen=True)
class Table3:
    """Table 3 and the experience / adaptive ratios."""

    stop: float
    agents: int
    step: float
    repeats: int
    rows: tuple[Table3Row, ...]
    ratio: float  # co-simulation
    ratio_direct: float  # without FMI
    paper_ratio: float
    exchanged: int  # values each way per AUH and exchange


@dataclass(frozen=True)
class Evidence:
    """Every number the report states."""

    quick: bool
    generated: str
    tracking: Tracking
    learning: Learning
    observers: Observers
    performance: Performance
    table3: Table3
    provenance: tuple[Provenance, ...]
    versions: dict[str, str]


# -- runs ------------------------------------------------------------------------------------


@dataclass
class Runs:
    """The runs of a report: results by label, Table 3 repeats and their direct wall times (s)."""

    cfg: Config
    results: dict[str, Result] = field(default_factory=dict)
    scenarios: dict[str, Scenario] = field(default_factory=dict)
    table3: dict[str, list[Result]] = field(default_factory=dict)
    direct_walls: dict[str, list[float]] = field(default_factory=dict)
    provenance: list[Provenance] = field(default_factory=list)
    nodes: int = 0  # RBF nodes per sub-network of the paper scenario's controller FMU

    def record(self, label: str, result: Result) -> Result:
        s = result.summary
        self.provenance.append(Provenance(label, s["scenario"]["name"], s["scenario"]["hash"][:16],
                                          s["time_reached"], s["wall_time"]))
        return result


def shipped(name: str, overrides: dict) -> Scenario:
    """A shipped scenario (``scenarios/NAME.toml``) with ``{dotted.path: value}`` overrides."""
    return with_overrides(load_scenario(SCENARIOS / f"{name}.toml"), overrides)


def _stop_window(stop: float, window: tuple[float, float]) -> dict:
    return {"simulation.stop_time": stop, "learning.window": list(window)}


def _run(scenario: Scenario, out: Path, log) -> Result:
    log(f"  running {scenario.name} ({scenario.stop_time:g} s) -> {out}")
    result = run_scenario(scenario, out, overwrite=True)  # a report is redrawn whole
    if not result.complete:
        raise RuntimeError(f"{scenario.name}: {result.summary['error']}")
    return result


def plan(cfg: Config) -> list[tuple[str, str, dict]]:
    """The report's comparison runs: ``(label, shipped scenario, overrides)`` (Table 3 apart)."""
    adaptive = {"learning.mode": "adaptive"}
    return [
        ("paper", "paper_lozenge", _stop_window(cfg.stop, cfg.window)),
        ("learning", "learning_lozenge", _stop_window(cfg.learning_stop, cfg.learning_window)),
        ("nnso", "paper_lozenge", {**_stop_window(cfg.comparison_stop, cfg.window), **adaptive}),
        ("eso", "paper_lozenge", {**_stop_window(cfg.comparison_stop, cfg.window), **adaptive,
                                  "controller.parameters.observer": "eso"}),
        ("ppc", "paper_lozenge", {**_stop_window(cfg.comparison_stop, cfg.window), **adaptive,
                                  "controller.parameters.performance": "ppc"}),
    ]


def run_all(cfg: Config, runs_dir: Path, log=print) -> Runs:
    """Run every scenario the report needs into ``runs_dir``; raises RuntimeError if one fails."""
    from ..formation.direct import run_direct

    runs = Runs(cfg)
    for label, name, overrides in plan(cfg):
        log(f"report: {label} run")
        scenario = runs.scenarios[label] = shipped(name, overrides)
        runs.results[label] = runs.record(label, _run(scenario, runs_dir / label, log))
    runs.nodes = prepare(runs.scenarios["paper"]).nodes
    log("report: Table 3")
    experience = runs.results["paper"].run_dir / "experience" / "{name}.json"
    for mode in MODES:
        overrides = {**_stop_window(cfg.table3_stop, cfg.window), "learning.mode": mode}
        if mode == "experience":
            overrides["learning.experience_file"] = str(experience)
        scenario = runs.scenarios[f"table3-{mode}"] = shipped("paper_lozenge", overrides)
        runs.table3[mode], runs.direct_walls[mode] = [], []
        for r in range(cfg.repeats):
            runs.table3[mode].append(runs.record(f"table3-{mode}", _run(scenario, runs_dir / f"table3_{mode}_{r}", log)))
            runs.direct_walls[mode].append(run_direct(scenario).wall_time)
    return runs


# -- evidence from the runs ----------------------------------------------------------------


def _agents(result: Result) -> list[str]:
    return list(result.summary["agents"])


def agent_offsets(result: Result) -> dict[str, np.ndarray]:
    """Formation offset ``eta_i*`` of each AUH of a run (m, rad), from its summary."""
    return {a: np.array(v["offset"]) for a, v in result.summary["agents"].items()}


def _t_f(scenario: Scenario) -> float:
    return float(controller_parameter(scenario, "t_f"))


def tracking_evidence(result: Result, scenario: Scenario, window: tuple[float, float]) -> Tracking:
    """Figure 3 from the paper run: worst ``|e1|`` in the adaptive and experience phases."""
    table, offsets = result.table(), agent_offsets(result)
    t, t_f = table["time"], _t_f(scenario)
    errors = [tracking_error(table, a, offsets[a]) for a in offsets]
    phases = {"adaptive": (t > t_f) & (t <= window[1]), "experience": t > window[1]}
    violations = sum(a["funnel_violations"] for a in result.summary["agents"].values())
    return Tracking(len(errors), t_f, {k: worst_abs(errors, m) for k, m in phases.items()}, violations)


def nn_rows(law: str, table, agents: list[str], window: tuple[float, float], period: float) -> list[NnRow]:
    """NRMS of ``F - F_hat`` per AUH along the last orbit of learning and after ``t_b``."""
    t = table["time"]
    last_orbit = (t > max(window[1] - period, window[0])) & (t <= window[1])
    experience = t > window[1]
    rows = []
    for a in agents:
        F, F_hat = columns(table, f"{a}_plant", "F"), columns(table, f"{a}_controller", "F_hat")
        rows.append(NnRow(law, a, nrms(F[last_orbit], F_hat[last_orbit]), nrms(F[experience], F_hat[experience])))
    return rows


def learning_evidence(runs: Runs) -> Learning:
    """Figure 4: both learning laws' NRMS rows and what the text says about them."""
    cfg, paper, learning = runs.cfg, runs.results["paper"], runs.results["learning"]
    scenario = runs.scenarios["learning"]
    agents = _agents(paper)[:2]
    rows = (nn_rows("paper", paper.table(), agents, cfg.window, TWO_PI_20)
            + nn_rows("learning", learning.table(), agents, cfg.learning_window, TWO_PI_20))
    learned = [r.experience for r in rows if r.law == "learning"]
    largest = max(max(v["max_abs_error_after_tf"]) for v in learning.summary["agents"].values())
    reached = all(np.all(e[:3] <= NRMS_TARGET) for e in learned) and largest < BAND
    paper_xy = np.concatenate([r.experience[:2] for r in rows if r.law == "paper"])
    table = learning.table()
    exp = table["time"] > cfg.learning_window[1]
    f_psi = max(float(rms(columns(table, f"{a}_plant", "F")[exp, 5:6])[0]) for a in agents)
    t_f = _t_f(scenario)
    settings = LearningSettings(
        nodes=scenario.controller_nodes,
        side=lattice_side(scenario.controller_nodes, 2),
        width=float(controller_parameter(scenario, "width")),
        Gamma=float(np.max(controller_parameter(scenario, "Gamma"))),
        window_orbits=tuple(orbits_after(t, t_f, TWO_PI_20) for t in cfg.learning_window),
    )
    paper_scenario = runs.scenarios["paper"]
    labels = {"paper": f"paper's learning law (eq. 31, {controller_parameter(paper_scenario, 'centre_layout')} centres,"
                       f" input {controller_parameter(paper_scenario, 'nn_input')})",
              "learning": f"learning made real ({scenario.source.name})"}
    return Learning(tuple(rows), bool(reached), float(largest), (float(np.min(paper_xy)), float(np.max(paper_xy))),
                    float(max(e[5] for e in learned)), f_psi, settings, labels)


def observer_evidence(runs: Runs) -> Observers:
    """Figures 5 and 6: RMS of the NN-SO + DO and ESO estimation errors after t_f."""
    agent = _agents(runs.results["nnso"])[0]
    settle = _t_f(runs.scenarios["nnso"])
    x2, lumped = {}, {}
    for label, key in (("NN-SO + DO", "nnso"), ("ESO", "eso")):
        t, ex2, elumped = estimation_errors(runs.results[key].table(), agent)
        x2[label], lumped[label] = rms(ex2[t > settle]), rms(elumped[t > settle])
    return Observers(agent, settle, x2, lumped)


def performance_evidence(runs: Runs) -> Performance:
    """Figure 7: FTPPC (the adaptive NN-SO run) against the exponential PPC."""
    agent = _agents(runs.results["nnso"])[0]
    entry, fine, after_tf = {}, {}, {}
    for label, key in (("FTPPC", "nnso"), ("PPC", "ppc")):
        result = runs.results[key]
        table = result.table()
        e = tracking_error(table, agent, agent_offsets(result)[agent])
        entry[label] = [time_to_stay_within(table["time"], e[:, j], BAND) for j in range(DOF)]
        fine[label] = [time_to_stay_within(table["time"], e[:, j], BAND / 10) for j in range(DOF)]
        after_tf[label] = np.array(result.summary["agents"][agent]["max_abs_error_after_tf"])
    ppc, ftppc = runs.scenarios["ppc"], runs.scenarios["nnso"]
    b0, binf = controller_parameter(ppc, "beta_0") * np.ones(DOF), controller_parameter(ppc, "beta_inf") * np.ones(DOF)
    rate, t_f = float(controller_parameter(ppc, "ppc_rate")), _t_f(ftppc)
    ftpf = ftpf_width(controller_parameter(ftppc, "beta_0") * np.ones(DOF), controller_parameter(ftppc, "beta_inf") * np.ones(DOF),
                      float(controller_parameter(ftppc, "k2")), t_f, t_f)
    ratio = after_tf["PPC"] / after_tf["FTPPC"]
    return Performance(agent, BAND, entry, fine, after_tf, t_f, float(b0[0] - binf[0]), rate,
                       float(ppc_width(b0, binf, rate, t_f)[0]), float(ftpf[0]), (float(ratio.min()), float(ratio.max())))


def table3_row(mode: str, walls: list[float], direct_walls: list[float], summary: dict) -> Table3Row:
    """One Table 3 row: median wall times (s) and the largest errors after t_f of the last run."""
    errors = [v["max_abs_error_after_tf"] for v in summary["agents"].values()]
    return Table3Row(mode, statistics.median(walls), statistics.median(direct_walls),
                     max(max(e[:3]) for e in errors), max(max(e[3:]) for e in errors), PAPER_TIMES[mode])


def ratio(rows: dict[str, Table3Row], field_name: str) -> float:
    """Experience / adaptive ratio of a Table 3 column (1)."""
    return getattr(rows["experience"], field_name) / getattr(rows["adaptive"], field_name)


def table3_evidence(runs: Runs) -> Table3:
    """Table 3: both modes' rows, the ratios and the number of exchanged values."""
    rows = {mode: table3_row(mode, [r.summary["wall_time"] for r in runs.table3[mode]], runs.direct_walls[mode],
                             runs.table3[mode][-1].summary) for mode in MODES}
    scenario = runs.scenarios["table3-adaptive"]
    return Table3(scenario.stop_time, len(scenario.agents), scenario.step_size, runs.cfg.repeats, tuple(rows.values()),
                  ratio(rows, "wall"), ratio(rows, "direct"), PAPER_TIMES["experience"] / PAPER_TIMES["adaptive"],
                  exchanged_values(runs.nodes))


def compute_evidence(runs: Runs) -> Evidence:
    """Every metric of the report from its runs."""
    paper = runs.results["paper"]
    return Evidence(
        quick=runs.cfg.quick,
        generated=datetime.datetime.now().isoformat(timespec="seconds"),
        tracking=tracking_evidence(paper, runs.scenarios["paper"], runs.cfg.window),
        learning=learning_evidence(runs),
        observers=observer_evidence(runs),
        performance=performance_evidence(runs),
        table3=table3_evidence(runs),
        provenance=tuple(runs.provenance),
        versions=versions(),
    )
