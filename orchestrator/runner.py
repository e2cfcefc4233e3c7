"""Run a scenario or a system structure end to end: build, load, initialize, execute, record, summarize.

``run_scenario(path_or_scenario) -> Result`` is the Python API behind ``auh-formation run
SCENARIO.toml``; ``run_system(path) -> Result`` runs an OSP-IS system structure
(``auh-formation run OspSystemStructure.xml``) in the same master. The formation knowledge
comes from :mod:`orchestrator.formation.structure`, the stepping from
:mod:`orchestrator.master`.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import platform
import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import auh_formation
from auh_formation.files import atomic_write_text

from .formation.fmu_files import check_fmu_file
from .formation.scenario import MAX_STEPS, Scenario, ScenarioError, load_scenario
from .formation.structure import Formation, formation
from .master.execution import Execution, Outcome, read_descriptions
from .master.interrupts import interrupt_requested
from .master.recorder import Recorder, all_outputs, read_table
from .master.slave import SimulationError
from .tooling.build import DEFAULT_BUILD_DIR, FMUS, build_specs, controller_spec
from .tooling.run_folder import RunFolder, RunFolderError, fresh_path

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


def resolve_fmus(scenario: Scenario, build_dir: Path = DEFAULT_BUILD_DIR, log=print) -> dict[str, Path]:
    """FMU file per role: the scenario's own, or the built-in ones (built if needed)."""
    specs = {role: controller_spec(scenario.controller_nodes) if role == "controller" else FMUS[ROLE_FMU[role]]
             for role, path in scenario.fmus.items() if path is None}
    built = build_specs(build_dir, list(specs.values()), log=log) if specs else {}
    return {role: path if path is not None else built[specs[role].tag] for role, path in scenario.fmus.items()}


def prepare(scenario: Scenario, build_dir: Path = DEFAULT_BUILD_DIR, log=None, run_dir: Path | None = None) -> Formation:
    """The checked formation of a scenario: FMUs resolved (built if needed), their
    modelDescriptions read, the system structure made."""
    fmus = resolve_fmus(scenario, build_dir, log=log or (lambda *a: None))
    for role, path in fmus.items():
        check_fmu_file(role, path)  # corrupt zip, no binary for this platform: named by the user's path
    try:
        by_path = read_descriptions(set(fmus.values()))
    except SimulationError as err:
        role = next(r for r, p in fmus.items() if str(p) == err.instance)
        raise ScenarioError(f"fmus.{role}: {err}") from None
    return formation(scenario, fmus, {role: by_path[Path(p)] for role, p in fmus.items()}, run_dir)


def default_run_dir(name: str) -> Path:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{name}-{stamp}"


class FmuLog:
    """Collects every FMU message for ``fmu.log``; echoes problems to ``log``."""

    def __init__(self, log=None):
        self.lines, self.log = [], log

    def __call__(self, instance, status, text):
        self.lines.append(f"[{status}] {instance}: {text}")
        if self.log is not None and status != "OK":
            self.log(f"[{status}] {instance}: {text}")

    def write(self, path: Path) -> Path:
        return atomic_write_text(path, "\n".join(self.lines) + ("\n" if self.lines else ""))


def execution_of(form: Formation, log=None):
    """The execution of a formation: one process, or :class:`ParallelExecution` over
    ``scenario.workers`` processes (the same numbers): this one, which steps the last block of agents
    (:meth:`Formation.partition`: smaller by its own work) besides the leader, the observers and the
    functions, and ``workers - 1`` spawned workers (docs/deviations.md D50, D67)."""
    workers = form.scenario.workers
    if workers > 1:
        from .master.parallel import ParallelExecution

        return ParallelExecution(form.structure, form.algorithm(), form.partition(workers)[:-1], form.fmu_descriptions, log)
    return Execution(form.structure, form.algorithm(), form.fmu_descriptions, log)


def _execute(execution: Execution, run_dir: Path, steps: int, every: int, columns, check, observers, progress, stop):
    """Initialize (failures are bad input), record, run; returns ``(outcome, results path, time of the
    table's last row or None)``."""
    recorder = outcome = None
    try:
        try:  # everything before the first step: a failure here is bad input
            execution.initialize(check)
            for observer in observers(execution):
                execution.add_observer(observer)
            recorder = Recorder(run_dir / "results.csv", execution, columns(execution), every)
            execution.add_observer(recorder)
        except SimulationError as err:
            raise InputError(f"initialization failed: {err}") from None
        outcome = execution.run(steps, progress, stop)
    finally:
        consistent = outcome is not None and not outcome.mid_step
        results = recorder.close(consistent) if recorder is not None else None
    return outcome, results, recorder.last_time


def run_scenario(scenario: Scenario | str | Path, out_dir: str | Path | None = None, stop_time: float | None = None,
                 progress=None, log=None, build_dir: Path = DEFAULT_BUILD_DIR, stop=interrupt_requested,
                 overwrite: bool = False) -> Result:
    """Run a scenario; returns a :class:`Result` (also when the simulation fails).

    The run writes into a staging folder moved to ``out_dir`` at the end (or at the
    failure); an existing non-empty ``out_dir`` is refused unless ``overwrite``
    (:mod:`orchestrator.tooling.run_folder`). ``stop()`` is asked between steps (by default
    the Ctrl-C flag of :mod:`orchestrator.master.interrupts`). Raises
    :class:`~orchestrator.formation.scenario.ScenarioError`, :class:`InputError` or
    :class:`~orchestrator.tooling.run_folder.RunFolderError` for bad input found before the
    first step, leaving no folder behind.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if stop_time is not None:
        scenario = scenario.with_stop_time(stop_time)
    folder = RunFolder(out_dir if out_dir is not None else fresh_path(default_run_dir(scenario.name)), overwrite,
                       "--out" if out_dir is not None else "out_dir")
    form = prepare(scenario, build_dir, log)  # bad input fails here, before any folder exists
    with staged(folder) as run_dir:  # the controllers write their experience files into the run folder
        form = formation(scenario, form.fmus, form.descriptions, run_dir)
        return _run_formation(folder, run_dir, form, progress, log, stop)


@contextmanager
def staged(folder: RunFolder):
    """The staging folder of a run: discarded after bad input, published after anything else."""
    run_dir = folder.create()
    try:
        yield run_dir
    except (ScenarioError, InputError, RunFolderError):
        folder.discard()  # a bad input leaves no half-made folder
        raise
    except BaseException:
        if folder.staging is not None:
            folder.publish()  # an internal failure keeps what the run wrote
        raise


def _run_formation(folder: RunFolder, run_dir: Path, form: Formation, progress, log, stop) -> Result:
    """The body of :func:`run_scenario`, writing into the staging folder ``run_dir``."""
    scenario = form.scenario
    fmu_log = FmuLog(log)
    monitors, exchange, figures = [], [], {"switch_time": None, "funnel_violations": None}
    network = None
    try:
        with execution_of(form, fmu_log) as execution:
            def observers(ex):
                monitors.append(form.monitor(ex))
                exchange.extend(m for m in [form.communication_monitor(ex)] if m is not None)
                return monitors + exchange

            outcome, results, last_time = _execute(execution, run_dir, scenario.steps, scenario.output_every, form.recorded,
                                        form.check_initial_funnel, observers, progress, stop)
            figures = form.end_figures(execution)
            if exchange:
                exchange[0].write(run_dir / "communication.csv")
                network = form.network_summary(execution, exchange[0])
    finally:
        fmu_log.write(run_dir / "fmu.log")
    summary = summarize(form, outcome, monitors[0], figures, network)
    summary["time_recorded"] = last_time
    return _publish(folder, run_dir, summary, outcome, results)


def _publish(folder: RunFolder, run_dir: Path, summary: dict, outcome: Outcome, results: Path) -> Result:
    atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2))
    run_dir = folder.publish()
    files = {"results": run_dir / results.name, "summary": run_dir / "summary.json", "log": run_dir / "fmu.log"}
    experience = run_dir / "experience"
    files["experience"] = sorted(experience.glob("*.json")) if experience.is_dir() else []
    return Result(run_dir, summary, outcome, EXIT_OK if outcome.completed else EXIT_FAILED, files)


def run_system(path: str | Path, out_dir: str | Path | None = None, stop_time: float | None = None,
               step_size: float | None = None, algorithm: str = "jacobi", output_interval: float | None = None,
               progress=None, log=None, stop=interrupt_requested, overwrite: bool = False) -> Result:
    """Run an OSP-IS system structure (a file or a folder holding ``OspSystemStructure.xml``).

    The step is the file's ``BaseStepSize`` unless ``step_size`` is given; the stop time is
    the file's ``EndTime`` unless ``stop_time`` is given (one of them is needed). Records
    every output except members of variable groups (bulk signals such as network weights).
    Raises :class:`~orchestrator.master.osp.OspError` for a bad file.
    """
    from .master.osp import OspError, read_osp

    system = read_osp(path)
    h = step_size if step_size is not None else system.step_size
    stop_at = stop_time if stop_time is not None else system.end_time
    step_source = "--step-size" if step_size is not None else "BaseStepSize"
    if h is None:
        raise OspError(f"{system.source}: BaseStepSize: the file gives no step size; pass --step-size")
    if not h > 0:
        raise OspError(f"{system.source}: {step_source}: {h:g} s must be positive")
    if stop_at is None or not stop_at > system.start_time:
        raise OspError(f"{system.source}: EndTime: give a stop time after StartTime = {system.start_time:g} s "
                       "(--stop-time)")
    stop_source = "--stop-time" if stop_time is not None else "EndTime"
    span = (f"the run from StartTime = {system.start_time:g} s to {stop_at:g} s" if system.start_time
            else f"{stop_at:g} s")
    steps = _whole(stop_at - system.start_time, h, f"{stop_source}: {span}", step_source)
    if steps > MAX_STEPS:
        raise InputError(f"{stop_source}: {steps:.6g} steps of {h:g} s is more than the {MAX_STEPS} a run may have; "
                         f"shorten the run or raise {step_source}")
    every = (_whole(output_interval, h, f"--output-interval: {output_interval:g} s", step_source)
             if output_interval is not None else 1)
    from .master.algorithm import FixedStepAlgorithm

    folder = RunFolder(out_dir if out_dir is not None else fresh_path(default_run_dir(system.source.parent.name or "system")),
                       overwrite, "--out" if out_dir is not None else "out_dir")
    with staged(folder) as run_dir:
        fmu_log = FmuLog(log)
        try:
            with Execution(system.structure, FixedStepAlgorithm(h, algorithm, system.start_time), None, fmu_log) as ex:
                outcome, results, last_time = _execute(ex, run_dir, steps, every, lambda e: all_outputs(e, system.grouped), None,
                                            lambda e: (), progress, stop)
        finally:
            fmu_log.write(run_dir / "fmu.log")
        summary = {"system": {"source": str(system.source), "simulators": [s.name for s in system.structure.simulators],
                              "functions": [f.name for f in system.structure.functions]},
                   **_outcome_fields(outcome, steps, system.start_time), "time_recorded": last_time,
                   "algorithm": algorithm, "step_size": h,
                   "fmus": {str(p): _sha256(p) for p in sorted({s.fmu for s in system.structure.simulators})},
                   "versions": versions()}
        return _publish(folder, run_dir, summary, outcome, results)


def _whole(span: float, h: float, what: str, step_flag: str) -> int:
    """``span / h`` steps, or :class:`InputError` starting with ``what`` (the option and its value)."""
    n = span / h
    if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
        raise InputError(f"{what} is not a whole number of steps of {step_flag} = {h:g} s ({n:.6g} steps); "
                         "change one of the two")
    return round(n)


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None  # JSON has no infinity


def _outcome_fields(outcome: Outcome, steps_planned: int, start_time: float) -> dict:
    return {
        "complete": outcome.completed,
        "error": outcome.error,
        "interrupted": outcome.interrupted,
        "steps": outcome.steps,
        "steps_planned": steps_planned,
        "time_reached": outcome.time,
        "wall_time": outcome.wall_time,
        "real_time_factor": (outcome.time - start_time) / outcome.wall_time if outcome.wall_time > 0 else None,
    }


def summarize(form: Formation, outcome: Outcome, monitor, figures: dict, network: dict | None = None) -> dict:
    """summary.json of a scenario run; ``network`` (the weight exchange's counters and
    consensus errors, :meth:`Formation.network_summary`) is added when given."""
    scenario = form.scenario
    switch, violations = figures["switch_time"], figures["funnel_violations"]
    agents = {}
    for i, agent in enumerate(form.agents):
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
        **_outcome_fields(outcome, scenario.steps, scenario.start_time),
        "algorithm": scenario.algorithm,
        "step_size": scenario.step_size,
        "exchange_period": scenario.exchange_period,
        "agents": agents,
        "fmus": {role: {"path": str(path), "sha256": _sha256(path)} for role, path in form.fmus.items()},
        "versions": versions(),
        "units": "errors in m (DOF 1-3) and rad (DOF 4-6); times in s",
        **({"network": network} if network is not None else {}),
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
