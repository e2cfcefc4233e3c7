"""Command line: ``auh-formation build | validate | run | plot | export | docs | report``.

Exit codes: 0 done, 1 simulation failure (or Ctrl-C, or an internal error), 2 bad input.
Nothing a user can cause shows a traceback: bad input is one line ``auh-formation: error:
...`` naming the path, field or flag and the fix (exit 2); an unexpected internal error
prints one line pointing to a log file that holds the traceback (exit 1).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import math
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

from .formation.scenario import MAX_CONTROLLER_NODES, ScenarioError
from .master.execution import available_cores
from .master.interrupts import catch_interrupts, interrupt_requested
from .master.osp import OspError
from .runner import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, InputError
from .tooling.run_folder import RunFolder, RunFolderError, check_folder, check_target, nearest_folder

PAPER = "scenarios/paper_lozenge.toml"


#: Errors that are the user's to fix: one line, exit 2.
BAD_INPUT = (ScenarioError, InputError, RunFolderError, OspError)


class UsageError(InputError):
    """A command line argparse refuses (unknown flag, a value of the wrong type)."""


class _Parser(argparse.ArgumentParser):
    """argparse with the project's one-line error format; :func:`main` returns 2 (no SystemExit)."""

    def error(self, message):
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _path(text: str) -> Path:
    """argparse type of every path argument: an empty path is refused, not read as '.'."""
    if not text.strip():
        raise argparse.ArgumentTypeError("the path is empty; give a file or folder name")
    return Path(text)


class Progress:
    """A one-line progress bar on stderr: simulated time and real-time factor."""

    def __init__(self, start: float, stop: float, stream=sys.stderr, min_interval: float = 0.25):
        self.start, self.stop, self.stream = start, stop, stream
        self.tty = stream.isatty()
        self.wall0 = time.perf_counter()
        self.last = -1.0
        self.next_mark = 0.25
        self.min_interval = min_interval

    def __call__(self, k: int, t: float) -> None:
        now = time.perf_counter()
        if k == 0:  # the stepping starts: its wall time, as the summary's, from here
            self.wall0 = now
            return
        fraction = (t - self.start) / (self.stop - self.start)
        if self.tty:
            if now - self.last < self.min_interval and fraction < 1.0:
                return
            self.last = now
            self.stream.write("\r" + self.line(t, fraction, now) + ("\n" if fraction >= 1.0 else ""))
            self.stream.flush()
        elif fraction >= self.next_mark - 1e-12:
            self.next_mark += 0.25
            self.stream.write(self.line(t, fraction, now) + "\n")
            self.stream.flush()

    def line(self, t: float, fraction: float, now: float) -> str:
        wall = max(now - self.wall0, 1e-9)
        bar = "#" * int(30 * fraction) + "-" * (30 - int(30 * fraction))
        rtf = (t - self.start) / wall
        eta = wall * (1.0 - fraction) / max(fraction, 1e-9)
        return f"[{bar}] t = {t:7.2f} / {self.stop:g} s   real-time factor {rtf:5.1f}x   wall {wall:5.1f} s   left {eta:4.0f} s"


def main(argv=None) -> int:

    parser = _Parser(
        prog="auh-formation",
        description="FMI co-simulation of AUH formation control (Wu, Song, Huang, JMSE 2024, 12, 2246).",
        epilog="Exit codes: 0 done, 1 simulation failure, 2 bad input.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("build", help="build the three FMUs (only what changed) and validate them",
                       description="Build auh_plant.fmu, formation_controller.fmu and leader.fmu with pythonfmu and check "
                                   "them with fmpy.validation.validate_fmu.")
    p.add_argument("--out", type=_path, default=None, help="build folder (default: build/fmus of the checkout)")
    p.add_argument("--force", action="store_true", help="rebuild even if nothing changed")
    p.add_argument("--nodes", type=int, default=None, metavar="Q",
                   help="also build a controller variant with Q RBF nodes per sub-network (e.g. 225 for a 15 x 15 lattice)")

    p = sub.add_parser("validate", help="check a scenario without running it",
                       description="Check a scenario file (keys, types, graph, step sizes, FMUs and their ports, "
                                   "parameter names, initial errors inside the funnel) without stepping.")
    p.add_argument("scenario", type=_path, help="scenario TOML file")

    p = sub.add_parser("run", help="run a scenario or an OSP system structure",
                       description="Co-simulate a scenario and write results, summary and plots; or run an OSP-IS "
                                   "system structure (OspSystemStructure.xml, or a folder holding one) of FMI 2.0 "
                                   "co-simulation FMUs in the same master.")
    p.add_argument("scenario", type=_path, nargs="?", default=Path(PAPER),
                   help=f"scenario TOML file, or an OSP system structure (default: {PAPER})")
    p.add_argument("--out", type=_path, default=None, help="output folder (default: runs/<name>-<timestamp>)")
    p.add_argument("--stop-time", type=float, default=None, metavar="T", help="stop at T s instead of the scenario's stop_time")
    p.add_argument("--no-plots", action="store_true", help="do not draw the figures")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing non-empty --out folder (only once the new run has produced its folder)")
    p.add_argument("--workers", type=int, default=None, metavar="K",
                   help="step the agents in K worker processes (1 .. the number of agents; overrides "
                        "simulation.workers; the results are the same)")
    p.add_argument("--step-size", type=float, default=None, metavar="H",
                   help="OSP systems only: the macro step (default: the file's BaseStepSize)")
    p.add_argument("--algorithm", choices=("jacobi", "gauss-seidel"), default=None,
                   help="OSP systems only (default jacobi, as libcosim's fixedStep); gauss-seidel steps the "
                        "simulators in the file's order")

    p = sub.add_parser("plot", help="draw the figures of a finished run", description="Draw the PNG figures of a run folder.")
    p.add_argument("run_dir", type=_path, help="a folder written by 'auh-formation run'")

    p = sub.add_parser("export", help="write a scenario as an SSP archive or an OSP system structure",
                       description="Export the formation (FMUs, parameters, connections) for OMSimulator, libcosim or ecos. "
                                   "OSP keeps the weight exchange (VectorSum functions); SSP 1.0 cannot sum, so its "
                                   "controllers adapt alone.")
    p.add_argument("scenario", type=_path, help="scenario TOML file")
    p.add_argument("--format", choices=("ssp", "osp"), required=True)
    p.add_argument("--out", type=_path, required=True, help="an .ssp file (ssp) or a folder (osp)")
    p.add_argument("--step-size", type=float, default=None, metavar="H", help="override the scenario's step size")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out (once the new export is written)")

    p = sub.add_parser("docs", help="write docs/fmus/*.md from the FMUs' modelDescriptions",
                       description="Generate one page per FMU (ports, units, defaults, host set-up, import notes).")
    p.add_argument("--out", type=_path, default=None, help="folder (default: docs/fmus of the checkout)")

    p = sub.add_parser("report", help="reproduce the paper's figures and Table 3 as a Markdown report",
                       description="Run the scenarios the paper's evidence needs and write report.md with PNG figures: "
                                   "Figures 2-7, Table 3, the deviations and the provenance of every number.")
    p.add_argument("--out", type=_path, default=Path("report"), help="output folder (default: report)")
    p.add_argument("--quick", action="store_true", help="shortened runs (for tests); the numbers are not the paper's")

    p = sub.add_parser("sweep", help="run a campaign (parameter grid, Monte Carlo) on Dask",
                       description="Run every case of a sweep file on a Dask cluster and gather campaign.csv, the cases' "
                                   "summaries and the campaign figures (docs/campaigns.md).")
    p.add_argument("sweep", type=_path, help="sweep TOML file")
    p.add_argument("--out", type=_path, default=None, help="campaign folder (default: campaigns/<sweep name>)")
    engine = p.add_mutually_exclusive_group()
    engine.add_argument("--workers", type=int, default=None, metavar="K",
                        help="worker processes of the local cluster (default: the cores this process may run on)")
    engine.add_argument("--scheduler", default=None, metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--resume", action="store_true", help="run only the cases the campaign folder does not have yet")
    p.add_argument("--keep-tables", action="store_true", help="keep every case's results.csv")
    p.add_argument("--no-plots", action="store_true", help="do not draw the campaign figures")

    try:
        args = parser.parse_args(argv)
    except UsageError as err:
        return _bad_input(err)
    if args.command is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        # Ctrl-C is a flag the run checks between steps (orchestrator/interrupts.py); as the
        # program (no argv) the handler stays installed until the process has ended
        # (sweep runs no FMU in this process: there Ctrl-C stays a KeyboardInterrupt the campaign catches)
        guard = contextlib.nullcontext() if args.command == "sweep" else catch_interrupts(restore=argv is not None)
        with guard:
            status = COMMANDS[args.command](args)
            if interrupt_requested() and status == EXIT_OK:
                print("auh-formation: interrupted (Ctrl-C); the command had finished", file=sys.stderr)
                status = EXIT_FAILED
            return status
    except BAD_INPUT as err:
        return _bad_input(err)
    except KeyboardInterrupt:  # outside the main thread, where no handler can be installed
        print("auh-formation: interrupted", file=sys.stderr)
        return EXIT_FAILED
    except Exception as err:  # a bug: one line and a log with the traceback, never a traceback on screen
        return _internal_error(err, args.command)


def _one_line(err) -> str:
    """A message on one line (FMU messages may carry line breaks)."""
    return " ".join(line.strip() for line in str(err).splitlines() if line.strip())


def _bad_input(err) -> int:
    print(f"auh-formation: error: {_one_line(err)}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _internal_error(err: Exception, command: str) -> int:
    """Write the traceback to a log file and print one line pointing to it (exit 1)."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    text = "".join(traceback.format_exception(err))
    log = None
    for folder in (Path.cwd(), Path(tempfile.gettempdir())):
        try:
            log = folder / f"auh-formation-error-{stamp}-{os.getpid()}.log"
            log.write_text(f"auh-formation {command}: internal error\n{text}")
            break
        except OSError:
            log = None
    where = f"the traceback is in {log}" if log else "no log file could be written"
    print(f"auh-formation: internal error ({type(err).__name__}: {_one_line(err)}); {where}; please report it",
          file=sys.stderr)
    return EXIT_FAILED


def _seconds(flag: str, value: float | None) -> float | None:
    """A time given on the command line: finite and positive (s)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise InputError(f"{flag}: {value} must be a finite number of seconds > 0")
    return value


def _override(flag: str, value: float, apply, *replaces: str):
    """``apply(value)``, a scenario rebuilt with a flag's value for the fields ``replaces``; its errors
    name the flag, and the scenario's field that no longer fits when it is another one."""
    try:
        return apply(value)
    except ScenarioError as err:
        if err.field and err.field not in replaces:
            raise InputError(f"{flag} {value:g}: with it, {err.field}: {err.detail}") from None
        raise InputError(f"{flag} {value:g}: {err.detail} (it replaces {err.field or replaces[0]})") from None


def cmd_build(args) -> int:
    from fmpy.validation import validate_fmu

    from .tooling.build import DEFAULT_BUILD_DIR, FMUS, BuildError, build_specs, controller_spec

    if args.nodes is not None and not 1 <= args.nodes <= MAX_CONTROLLER_NODES:
        return _bad_input(f"--nodes: {args.nodes} must be a whole number from 1 to {MAX_CONTROLLER_NODES}")
    out = check_folder(args.out if args.out is not None else DEFAULT_BUILD_DIR, "--out", create=True)
    specs = list(FMUS.values()) + ([controller_spec(args.nodes)] if args.nodes else [])
    try:
        built = build_specs(out, specs, force=args.force)
    except BuildError as err:
        print(f"auh-formation: build failed: {err}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as err:
        return _bad_input(f"--out: cannot write the FMUs in {out}: {err.strerror}; give a writable folder")
    status = EXIT_OK
    for name, path in built.items():
        problems = validate_fmu(str(path))
        print(f"{path}: {'valid (fmpy.validation: no problems)' if not problems else 'INVALID'}")
        for problem in problems:
            print(f"  - {problem}")
            status = EXIT_FAILED
    return status


def cmd_validate(args) -> int:
    from .formation.scenario import load_scenario
    from .master.execution import Execution
    from .master.slave import SimulationError
    from .runner import prepare

    scenario = load_scenario(args.scenario)
    form = prepare(scenario)
    try:
        with Execution(form.structure, form.algorithm(), form.fmu_descriptions) as execution:
            execution.initialize(form.check_initial_funnel)
    except SimulationError as err:
        raise InputError(f"initialization failed: {err}") from None
    print(f"{args.scenario}: valid ({len(scenario.agents)} agents, {scenario.steps} steps of {scenario.step_size:g} s, "
          f"{scenario.algorithm}, scenario hash {scenario.hash[:12]})")
    return EXIT_OK


def cmd_run(args) -> int:
    from .formation.scenario import load_scenario
    from .runner import run_scenario

    if args.out is not None:
        check_target(args.out, args.overwrite)  # before anything is built
    if args.scenario.suffix.lower() == ".xml" or args.scenario.is_dir():
        return _run_system(args)
    if args.step_size is not None or args.algorithm is not None:
        raise InputError("--step-size, --algorithm: these apply to OSP system structures; a scenario sets them in "
                         "[simulation] (step_size, algorithm)")
    scenario = load_scenario(args.scenario)
    if _seconds("--stop-time", args.stop_time) is not None:
        scenario = _override("--stop-time", args.stop_time, scenario.with_stop_time, "simulation.stop_time")
    if args.workers is not None:
        scenario = _override("--workers", args.workers, scenario.with_workers, "simulation.workers")
    print(f"{scenario.name}: {len(scenario.agents)} AUHs, {scenario.stop_time - scenario.start_time:g} s at "
          f"{scenario.step_size:g} s ({scenario.algorithm})", file=sys.stderr)
    if scenario.workers > (cores := available_cores()):  # the same numbers, but each process waits for a core (D53)
        print(f"auh-formation: warning: simulation.workers = {scenario.workers} processes on {cores} "
              f"core{'s' if cores > 1 else ''}: they step in lockstep and wait for each other's core; "
              f"workers = {cores} is likely faster here (the results are the same)", file=sys.stderr)
    result = run_scenario(scenario, args.out, progress=Progress(scenario.start_time, scenario.stop_time),
                          log=lambda text: print(text, file=sys.stderr), overwrite=args.overwrite)
    if not args.no_plots and not (result.outcome.interrupted or interrupt_requested()):
        from .outputs.plots import plot_run

        try:
            plot_run(result.run_dir)
        except Exception as err:  # a figure must never lose the results
            print(f"auh-formation: warning: plots failed: {err}", file=sys.stderr)
    print(report(result))
    return result.exit_code


def _run_system(args) -> int:
    """``run`` of an OSP-IS system structure: the generic master, no formation knowledge."""
    from .runner import run_system

    if args.workers is not None:
        raise InputError("--workers: applies to scenarios (TOML); an OSP system runs in one process")
    result = run_system(args.scenario, args.out, _seconds("--stop-time", args.stop_time),
                        _seconds("--step-size", args.step_size), args.algorithm or "jacobi",
                        log=lambda text: print(text, file=sys.stderr), overwrite=args.overwrite)
    s = result.summary
    print(f"run folder: {result.run_dir}")
    if not s["complete"]:
        print(f"INCOMPLETE: {s['error']}")
    print(f"{len(s['system']['simulators'])} simulators, {len(s['system']['functions'])} functions, "
          f"{s['steps']} steps of {s['step_size']:g} s ({s['algorithm']}), wall time {s['wall_time']:.2f} s")
    return result.exit_code


def report(result) -> str:
    s = result.summary
    lines = [f"run folder: {result.run_dir}"]
    if not s["complete"]:
        lines.append(f"INCOMPLETE: {s['error']}")
        recorded = s.get("time_recorded")
        recorded = s["time_reached"] if recorded is None else recorded
        lines.append(f"results up to t = {recorded:g} s (the table's last row) are in {result.run_dir / 'results.csv'}")
    lines.append(f"wall time {s['wall_time']:.2f} s for {s['time_reached']:g} s simulated "
                 f"(real-time factor {s['real_time_factor'] or 0:.1f}x)")
    agents = list(s["agents"].values())
    after = bool(agents) and agents[0]["t_f"] is not None and s["time_reached"] > agents[0]["t_f"]
    key = "max_abs_error_after_tf" if after else "max_abs_error"
    lines.append(f"max |e1| per AUH {'after t_f' if after else 'over the run (t_f not reached)'}, "
                 "m (x y z) and rad (phi theta psi); funnel violations; switch to experience:")
    for name, a in s["agents"].items():
        err = " ".join(f"{v:.2e}" for v in a[key])
        switch = f"{a['switch_time']:g} s" if a["switch_time"] is not None else "-"
        lines.append(f"  {name}: {err}   violations {a['funnel_violations']}   switch {switch}")
    return "\n".join(lines)


def cmd_plot(args) -> int:
    from .outputs.plots import PlotInputError, plot_run

    try:
        written = plot_run(args.run_dir)
    except PlotInputError as err:
        return _bad_input(err)
    for path in written:
        print(path)
    return EXIT_OK


def cmd_export(args) -> int:
    from .formation.scenario import load_scenario, with_overrides
    from .outputs.export import export_scenario

    out = _export_target(args.out, args.format, args.overwrite)
    scenario = load_scenario(args.scenario)
    if _seconds("--step-size", args.step_size) is not None:
        def with_step(h):
            return with_overrides(scenario, {"simulation.step_size": h, "simulation.exchange_period": h})

        scenario = _override("--step-size", args.step_size, with_step, "simulation.step_size", "simulation.exchange_period")
    if args.format == "ssp":  # one file, replaced atomically by the export
        print(export_scenario(scenario, args.format, out))
        return EXIT_OK
    folder = RunFolder(out, args.overwrite)  # a folder: staged, moved into place when complete
    try:
        written = export_scenario(scenario, args.format, folder.create())
    except BaseException:
        folder.discard()
        raise
    print(folder.publish() / written.name)
    return EXIT_OK


def _export_target(out: Path, fmt: str, overwrite: bool) -> Path:
    """Check ``export --out`` before anything is built: an .ssp file, or a folder (osp)."""
    if fmt == "osp":
        return check_target(out, overwrite, what="export")
    if str(out).strip() == "":
        raise RunFolderError("--out: the path is empty; give the .ssp file to write, e.g. --out formation.ssp")
    if out.is_dir():
        raise RunFolderError(f"--out: {out} is a folder; give the .ssp file to write")
    if out.exists() and not overwrite:
        raise RunFolderError(f"--out: {out} exists; give a new path, or add --overwrite to replace it")
    check_folder(out.absolute().parent if out.exists() else nearest_folder(out, "--out"), "--out")
    return out


def cmd_docs(args) -> int:
    from .tooling.build import build_all
    from .tooling.fmu_docs import DOCS, generate

    out = check_folder(args.out if args.out is not None else DOCS, "--out", create=True)
    for path in generate(build_all(log=lambda *a: None), out):
        print(path)
    return EXIT_OK


def cmd_report(args) -> int:
    from .outputs.report import build_report

    out = check_folder(args.out, "--out", create=True)
    try:
        path = build_report(out, quick=args.quick, log=lambda text: print(text, file=sys.stderr))
    except RuntimeError as err:
        print(f"auh-formation: report failed: {err}", file=sys.stderr)
        return EXIT_FAILED
    print(path)
    return EXIT_OK


def cmd_sweep(args) -> int:
    from .campaigns.campaign import run_campaign
    from .campaigns.sweep_file import SweepError

    if args.workers is not None and args.workers < 1:
        return _bad_input(f"--workers: {args.workers} must be >= 1")
    try:
        result = run_campaign(args.sweep, args.out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                              keep_tables=args.keep_tables, plots=not args.no_plots)
    except SweepError as err:
        return _bad_input(err)
    counts = {s: sum(r["status"] == s for r in result.rows) for s in ("ok", "failed", "interrupted")}
    print(f"{result.files['csv']}: {counts['ok']} ok, {counts['failed']} failed, {counts['interrupted']} interrupted")
    return result.exit_code


COMMANDS = {"build": cmd_build, "validate": cmd_validate, "run": cmd_run, "plot": cmd_plot, "export": cmd_export,
            "docs": cmd_docs, "report": cmd_report, "sweep": cmd_sweep}

def entry() -> None:
    """The ``auh-formation`` console script: :func:`main`, then the process ends with its exit code
    without the C libraries' destructors, which can abort after a complete run
    (:func:`~orchestrator.master.slave.exit_skipping_library_teardown`, docs/deviations.md D51)."""
    from .master.slave import run_then_exit

    run_then_exit(main)


if __name__ == "__main__":
    entry()
