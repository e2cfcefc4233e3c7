"""Run a scenario end to end: build, load, initialize, execute, record, summarize.

``run_scenario(path_or_scenario) -> Result`` is the Python API behind ``auh-formation run``.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import platform
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import auh_formation
from auh_formation.files import atomic_write_text

from .build import DEFAULT_BUILD_DIR, FMUS, build_specs, controller_spec
from .execution import Execution, Outcome, TrackingMonitor
from .recorder import Recorder
from .run_folder import RunFolder, fresh_path
from .scenario import Scenario, ScenarioError, load_scenario
from .slave import SimulationError, Slave, unpack
from .system import SystemStructure, system_structure, vector

ROLE_FMU = {"leader": "leader", "plant": "auh_plant", "controller": "formation_controller"}
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class InputError(ValueError):
    """Bad input found while setting up (exit code 2)."""


@dataclass
class Result:
    """What a run produced. ``exit_code`` is 0 done, 1 simulation failure, 2 bad input."""

    run_dir: Path
    summary: dict
    outcome: Outcome
    exit_code: int
    files: dict = field(default_factory=dict)
    _table: dict | None = field(default=None, repr=False)

    @property
    def complete(self) -> bool:
        return self.outcome.completed

    def table(self) -> dict[str, np.ndarray]:
        """The results table as ``{column: array}`` (read once)."""
        if self._table is None:
            self._table = read_table(self.run_dir / "results.csv")
        return self._table


def read_table(path: Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(header)}


def resolve_fmus(scenario: Scenario, build_dir: Path = DEFAULT_BUILD_DIR, log=print) -> dict[str, Path]:
    """FMU file per role: the scenario's own, or the built-in ones (built if needed)."""
    specs = {role: controller_spec(scenario.controller_nodes) if role == "controller" else FMUS[ROLE_FMU[role]]
             for role, path in scenario.fmus.items() if path is None}
    built = build_specs(build_dir, list(specs.values()), log=log) if specs else {}
    return {role: path if path is not None else built[specs[role].tag] for role, path in scenario.fmus.items()}


def prepare(scenario: Scenario, build_dir: Path = DEFAULT_BUILD_DIR, log=None):
    """``(fmus, descriptions, system)`` of a scenario: FMUs resolved (built if needed), their
    modelDescriptions, and the checked system structure."""
    fmus = resolve_fmus(scenario, build_dir, log=log or (lambda *a: None))
    descriptions = load_descriptions(fmus)
    return fmus, descriptions, system_structure(scenario, fmus, descriptions)


def load_descriptions(fmus: dict[str, Path]) -> dict:
    from fmpy import read_model_description

    from .fmu_files import check_fmu_file

    out = {}
    for role, path in fmus.items():
        check_fmu_file(role, path)  # [reliability hook] corrupt zip, no binary: named by the user's path
        try:
            out[role] = read_model_description(str(path))
        except Exception as err:
            raise ScenarioError(f"fmus.{role}: {path} is not a readable FMU: {err}") from None
    return out


def default_run_dir(scenario: Scenario) -> Path:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{scenario.name}-{stamp}"


class Session:
    """The slaves of one system: extracted once per FMU file, always closed."""

    def __init__(self, system: SystemStructure, descriptions: dict, log=None):
        self.system = system
        self.slaves: dict[str, Slave] = {}
        folders = {path: unpack(path) for path in {inst.fmu for inst in system.instances}}
        for inst in system.instances:
            self.slaves[inst.name] = Slave(inst.name, descriptions[inst.role], folders[inst.fmu], log)

    def close(self) -> None:
        for slave in self.slaves.values():
            slave.close()

    def start(self, scenario: Scenario, run_dir: Path | None) -> None:
        """Instantiate every instance, set its parameters and enter Initialization Mode; take
        the leader and the plants out of it, and feed the controllers their inputs at t0."""
        t0 = scenario.start_time
        slaves, system = self.slaves, self.system
        for slave in slaves.values():
            slave.instantiate()
            slave.setup(t0)
        for inst in system.instances:
            values = dict(inst.parameters)
            if inst.role == "controller" and run_dir is not None:
                agent = next(a for a in system.agents if a.controller == inst.name)
                values["experience_out"] = str((run_dir / "experience" / f"{agent.name}.json").resolve())
            slaves[inst.name].set_parameters(values, t0)
        for slave in slaves.values():
            slave.enter_initialization(t0)
        slaves["leader"].exit_initialization(t0)
        for agent in system.agents:
            slaves[agent.plant].exit_initialization(t0)
        for c in system.connections:  # the same wiring the execution uses, applied once at t0
            if c.target in {a.controller for a in system.agents}:
                slaves[c.target].block(c.target_variables).set(t0, slaves[c.source].block(c.source_variables).get(t0))
        for i, agent in enumerate(system.agents):
            slaves[agent.controller].block(["degree"]).set(t0, np.array([system.adjacency[i].sum()]))

    def initialize(self, scenario: Scenario, run_dir: Path | None) -> None:
        """:meth:`start`, check every initial error against the funnel, initialize the controllers."""
        self.start(scenario, run_dir)
        t0 = scenario.start_time
        for i, agent in enumerate(self.system.agents):
            self._check_initial_funnel(i, agent, t0)
        for agent in self.system.agents:
            try:
                self.slaves[agent.controller].exit_initialization(t0)
            except SimulationError as err:
                raise InputError(f"{agent.controller}: initialization failed (check controller.parameters): {err}") from None

    def _check_initial_funnel(self, i, agent, t0) -> None:
        """|e1(t0)| < beta_0 per DOF, named by scenario field (the funnel at t0 <= beta_0; the
        controller itself checks beta(t0) when it initializes)."""
        ctrl = self.slaves[agent.controller]
        if "beta_0[1]" not in ctrl.variables:
            return
        beta_0 = np.array([ctrl.get(f"beta_0[{j + 1}]", t0) for j in range(6)])
        eta = ctrl.block(vector("eta")).values  # as just set from the plant
        eta_d = ctrl.block(vector("eta_d") + vector("eta_d_dot")).values[:6]
        e1 = eta - eta_d - agent.offset
        outside = np.flatnonzero(~(np.abs(e1) < beta_0))
        if outside.size:
            j = int(outside[0])
            raise InputError(
                f"agents[{i}].eta0: the initial error of {agent.name} in DOF {j + 1} is |e1| = {abs(e1[j]):.6g}, not "
                f"strictly inside the funnel beta_0[{j + 1}] = {beta_0[j]:.6g} (e1 = eta0 - eta_d(t0) - offset); start "
                "the vehicle closer to its slot or raise controller.parameters.beta_0"
            )

    def controller_values(self, name: str, t: float) -> np.ndarray:
        return np.array([self.slaves[a.controller].get(name, t) if name in self.slaves[a.controller].variables else math.nan
                         for a in self.system.agents])


def run_scenario(scenario: Scenario | str | Path, out_dir: str | Path | None = None, stop_time: float | None = None,
                 progress=None, log=None, build_dir: Path = DEFAULT_BUILD_DIR, overwrite: bool = False) -> Result:
    """Run a scenario; returns a :class:`Result` (also when the simulation fails).

    The run writes into a staging folder moved to ``out_dir`` at the end (or at the
    failure); an existing non-empty ``out_dir`` is refused unless ``overwrite``
    (:mod:`orchestrator.run_folder`). Raises :class:`~orchestrator.scenario.ScenarioError`,
    :class:`InputError` or :class:`~orchestrator.run_folder.RunFolderError` for bad input
    found before the first step, leaving no folder behind.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if stop_time is not None:
        scenario = scenario.with_stop_time(stop_time)
    # [reliability hook] the run folder is checked before building and staged until the end
    folder = RunFolder(out_dir if out_dir is not None else fresh_path(default_run_dir(scenario)), overwrite,
                       "--out" if out_dir is not None else "out_dir")
    fmus, descriptions, system = prepare(scenario, build_dir, log)
    try:
        return _run_in(folder, folder.create(), scenario, fmus, descriptions, system, progress, log)
    except (ScenarioError, InputError):
        folder.discard()  # a bad input leaves no half-made folder
        raise
    except BaseException:
        if folder.staging is not None:
            folder.publish()  # an internal failure keeps what the run wrote
        raise


def _run_in(folder: RunFolder, run_dir: Path, scenario: Scenario, fmus, descriptions, system, progress, log) -> Result:
    """The body of :func:`run_scenario`, writing into the staging folder ``run_dir``."""
    fmu_log = []

    def on_fmu_log(instance, status, text):
        fmu_log.append(f"[{status}] {instance}: {text}")
        if log is not None and status != "OK":
            log(f"[{status}] {instance}: {text}")

    session = recorder = outcome = None
    try:
        try:  # everything before the first step: a failure here is bad input
            session = Session(system, descriptions, on_fmu_log)
            session.initialize(scenario, run_dir)
            t_f = session.controller_values("t_f", scenario.start_time)
            t_b = session.controller_values("t_b", scenario.start_time)
            monitor = TrackingMonitor(system, session.slaves, np.nan_to_num(t_f, nan=math.inf),
                                      np.nan_to_num(t_b, nan=math.inf))
            recorder = Recorder(run_dir / "results.csv", system, session.slaves, scenario.output_every)
            execution = Execution(system, session.slaves, scenario.start_time, scenario.step_size, scenario.algorithm,
                                  scenario.exchange_every, [recorder, monitor])
        except SimulationError as err:
            raise InputError(f"initialization failed: {err}") from None
        outcome = execution.run(scenario.steps, progress)
        switch, violations = _best_effort(session, "switch_time", outcome), _best_effort(session, "funnel_violations", outcome)
    finally:
        consistent = outcome is not None and not outcome.mid_step
        results = recorder.close(consistent) if recorder is not None else None
        if session is not None:
            session.close()
        atomic_write_text(run_dir / "fmu.log", "\n".join(fmu_log) + ("\n" if fmu_log else ""))
    summary = summarize(scenario, system, fmus, outcome, monitor, switch, violations)
    summary["time_recorded"] = recorder.last_time  # [reliability hook] the table's last row (s)
    atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2))
    run_dir = folder.publish()
    files = {"results": run_dir / results.name, "summary": run_dir / "summary.json", "log": run_dir / "fmu.log"}
    experience = sorted((run_dir / "experience").glob("*.json")) if (run_dir / "experience").is_dir() else []
    files["experience"] = experience
    return Result(run_dir, summary, outcome, EXIT_OK if outcome.completed else EXIT_FAILED, files)


def _best_effort(session: Session, name: str, outcome: Outcome):
    """A controller output after the run; None if a failed FMU no longer answers."""
    try:
        return session.controller_values(name, outcome.time)
    except SimulationError:
        return None


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None  # JSON has no infinity


def summarize(scenario: Scenario, system: SystemStructure, fmus: dict, outcome: Outcome, monitor: TrackingMonitor,
              switch, violations) -> dict:
    agents = {}
    for i, agent in enumerate(system.agents):
        agents[agent.name] = {
            "offset": agent.offset.tolist(),
            "max_abs_error": monitor.max_all[i].tolist(),
            "max_abs_error_after_tf": monitor.max_after_tf[i].tolist(),
            "max_abs_error_experience": monitor.max_after_tb[i].tolist(),
            "t_f": _finite(monitor.t_f[i]),
            "t_b": _finite(monitor.t_b[i]),
            "switch_time": None if switch is None or not switch[i] >= 0 else float(switch[i]),
            "funnel_violations": None if violations is None or not violations[i] >= 0 else int(violations[i]),
        }
    return {
        "scenario": {"name": scenario.name, "source": str(scenario.source) if scenario.source else None, "hash": scenario.hash},
        "complete": outcome.completed,
        "error": outcome.error,
        "interrupted": outcome.interrupted,
        "steps": outcome.steps,
        "steps_planned": scenario.steps,
        "time_reached": outcome.time,
        "wall_time": outcome.wall_time,
        "real_time_factor": (outcome.time - scenario.start_time) / outcome.wall_time if outcome.wall_time > 0 else None,
        "algorithm": scenario.algorithm,
        "step_size": scenario.step_size,
        "exchange_period": scenario.exchange_period,
        "agents": agents,
        "fmus": {role: {"path": str(path), "sha256": _sha256(path)} for role, path in fmus.items()},
        "versions": versions(),
        "units": "errors in m (DOF 1-3) and rad (DOF 4-6); times in s",
    }


def versions() -> dict:
    import fmpy
    import pythonfmu
    import scipy

    return {
        "auh_formation": auh_formation.__version__,
        "fmpy": fmpy.__version__,
        "pythonfmu": pythonfmu.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
    }


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
