"""Command line: ``auh-formation build | validate | run | plot``.

Exit codes: 0 done, 1 simulation failure, 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .runner import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, InputError

PAPER = "scenarios/paper_lozenge.toml"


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
    parser = argparse.ArgumentParser(
        prog="auh-formation",
        description="FMI co-simulation of AUH formation control (Wu, Song, Huang, JMSE 2024, 12, 2246).",
        epilog="Exit codes: 0 done, 1 simulation failure, 2 bad input.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("build", help="build the three FMUs (only what changed) and validate them",
                       description="Build auh_plant.fmu, formation_controller.fmu and leader.fmu with pythonfmu and check "
                                   "them with fmpy.validation.validate_fmu.")
    p.add_argument("--out", type=Path, default=None, help="build folder (default: build/fmus of the checkout)")
    p.add_argument("--force", action="store_true", help="rebuild even if nothing changed")
    p.add_argument("--nodes", type=int, default=None, metavar="Q",
                   help="also build a controller variant with Q RBF nodes per sub-network (e.g. 225 for a 15 x 15 lattice)")

    p = sub.add_parser("validate", help="check a scenario without running it",
                       description="Check a scenario file (keys, types, graph, step sizes, FMUs and their ports, "
                                   "parameter names, initial errors inside the funnel) without stepping.")
    p.add_argument("scenario", type=Path, help="scenario TOML file")

    p = sub.add_parser("run", help="run a scenario or an OSP system structure",
                       description="Co-simulate a scenario and write results, summary and plots; or run an OSP-IS "
                                   "system structure (OspSystemStructure.xml, or a folder holding one) of FMI 2.0 "
                                   "co-simulation FMUs in the same master.")
    p.add_argument("scenario", type=Path, nargs="?", default=Path(PAPER),
                   help=f"scenario TOML file, or an OSP system structure (default: {PAPER})")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: runs/<name>-<timestamp>)")
    p.add_argument("--stop-time", type=float, default=None, metavar="T", help="stop at T s instead of the scenario's stop_time")
    p.add_argument("--no-plots", action="store_true", help="do not draw the figures")
    p.add_argument("--step-size", type=float, default=None, metavar="H",
                   help="OSP systems only: the macro step (default: the file's BaseStepSize)")
    p.add_argument("--algorithm", choices=("jacobi", "gauss-seidel"), default=None,
                   help="OSP systems only (default jacobi, as libcosim's fixedStep); gauss-seidel steps the "
                        "simulators in the file's order")

    p = sub.add_parser("plot", help="draw the figures of a finished run", description="Draw the PNG figures of a run folder.")
    p.add_argument("run_dir", type=Path, help="a folder written by 'auh-formation run'")

    p = sub.add_parser("export", help="write a scenario as an SSP archive or an OSP system structure",
                       description="Export the formation (FMUs, parameters, connections) for OMSimulator, libcosim or ecos. "
                                   "OSP keeps the weight exchange (VectorSum functions); SSP 1.0 cannot sum, so its "
                                   "controllers adapt alone.")
    p.add_argument("scenario", type=Path, help="scenario TOML file")
    p.add_argument("--format", choices=("ssp", "osp"), required=True)
    p.add_argument("--out", type=Path, required=True, help="an .ssp file (ssp) or a folder (osp)")
    p.add_argument("--step-size", type=float, default=None, metavar="H", help="override the scenario's step size")

    p = sub.add_parser("docs", help="write docs/fmus/*.md from the FMUs' modelDescriptions",
                       description="Generate one page per FMU (ports, units, defaults, host set-up, import notes).")
    p.add_argument("--out", type=Path, default=None, help="folder (default: docs/fmus of the checkout)")

    p = sub.add_parser("report", help="reproduce the paper's figures and Table 3 as a Markdown report",
                       description="Run the scenarios the paper's evidence needs and write report.md with PNG figures: "
                                   "Figures 2-7, Table 3, the deviations and the provenance of every number.")
    p.add_argument("--out", type=Path, default=Path("report"), help="output folder (default: report)")
    p.add_argument("--quick", action="store_true", help="shortened runs (for tests); the numbers are not the paper's")

    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return COMMANDS[args.command](args)
    except KeyboardInterrupt:
        print("auh-formation: interrupted", file=sys.stderr)
        return EXIT_FAILED


def _bad_input(err) -> int:
    print(f"auh-formation: error: {err}", file=sys.stderr)
    return EXIT_BAD_INPUT


def cmd_build(args) -> int:
    from fmpy.validation import validate_fmu

    from .tooling.build import DEFAULT_BUILD_DIR, FMUS, BuildError, build_specs, controller_spec

    specs = list(FMUS.values()) + ([controller_spec(args.nodes)] if args.nodes else [])
    try:
        if args.nodes is not None and args.nodes < 1:
            return _bad_input(f"--nodes: {args.nodes} must be >= 1")
        built = build_specs(args.out or DEFAULT_BUILD_DIR, specs, force=args.force)
    except BuildError as err:
        print(f"auh-formation: build failed: {err}", file=sys.stderr)
        return EXIT_FAILED
    status = EXIT_OK
    for name, path in built.items():
        problems = validate_fmu(str(path))
        print(f"{path}: {'valid (fmpy.validation: no problems)' if not problems else 'INVALID'}")
        for problem in problems:
            print(f"  - {problem}")
            status = EXIT_FAILED
    return status


def cmd_validate(args) -> int:
    from .formation.scenario import ScenarioError, load_scenario
    from .master.execution import Execution
    from .master.slave import SimulationError
    from .runner import prepare

    try:
        scenario = load_scenario(args.scenario)
        form = prepare(scenario)
        try:
            with Execution(form.structure, form.algorithm(), form.fmu_descriptions) as execution:
                execution.initialize(form.check_initial_funnel)
        except SimulationError as err:
            raise InputError(f"initialization failed: {err}") from None
    except (ScenarioError, InputError) as err:
        return _bad_input(err)
    print(f"{args.scenario}: valid ({len(scenario.agents)} agents, {scenario.steps} steps of {scenario.step_size:g} s, "
          f"{scenario.algorithm}, scenario hash {scenario.hash[:12]})")
    return EXIT_OK


def cmd_run(args) -> int:
    from .formation.scenario import ScenarioError, load_scenario
    from .runner import run_scenario

    if args.scenario.suffix.lower() == ".xml" or args.scenario.is_dir():
        return _run_system(args)
    try:
        if args.out is not None and args.out.exists() and not args.out.is_dir():
            raise InputError(f"--out: {args.out} is a file; give a folder for the run")
        if args.step_size is not None or args.algorithm is not None:
            raise InputError("--step-size and --algorithm apply to OSP system structures; a scenario sets them in "
                             "[simulation]")
        scenario = load_scenario(args.scenario)
        if args.stop_time is not None:
            if not args.stop_time > scenario.start_time:
                raise ScenarioError(f"--stop-time: {args.stop_time} must exceed start_time = {scenario.start_time}")
            scenario = scenario.with_stop_time(args.stop_time)
        print(f"{scenario.name}: {len(scenario.agents)} AUHs, {scenario.stop_time - scenario.start_time:g} s at "
              f"{scenario.step_size:g} s ({scenario.algorithm})", file=sys.stderr)
        result = run_scenario(scenario, args.out, progress=Progress(scenario.start_time, scenario.stop_time),
                              log=lambda text: print(text, file=sys.stderr))
    except (ScenarioError, InputError) as err:
        return _bad_input(err)
    if not args.no_plots:
        from .outputs.plots import plot_run

        try:
            plot_run(result.run_dir)
        except Exception as err:  # a figure must never lose the results
            print(f"auh-formation: warning: plots failed: {err}", file=sys.stderr)
    print(report(result))
    return result.exit_code


def _run_system(args) -> int:
    """``run`` of an OSP-IS system structure: the generic master, no formation knowledge."""
    from .master.osp import OspError
    from .runner import run_system

    try:
        result = run_system(args.scenario, args.out, args.stop_time, args.step_size, args.algorithm or "jacobi",
                            log=lambda text: print(text, file=sys.stderr))
    except (OspError, InputError) as err:
        return _bad_input(err)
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
        lines.append(f"results up to t = {s['time_reached']:g} s are in {result.run_dir / 'results.csv'}")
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
    from .outputs.plots import plot_run

    if not (args.run_dir / "results.csv").is_file():
        return _bad_input(f"{args.run_dir}: no results.csv here; give a folder written by 'auh-formation run'")
    for path in plot_run(args.run_dir):
        print(path)
    return EXIT_OK


def cmd_export(args) -> int:
    from .formation.scenario import ScenarioError, load_scenario, parse_scenario
    from .outputs.export import export_scenario

    try:
        scenario = load_scenario(args.scenario)
        if args.step_size is not None:
            raw = dict(scenario.raw)
            raw["simulation"] = {**raw.get("simulation", {}), "step_size": args.step_size,
                                 "exchange_period": args.step_size}
            scenario = parse_scenario(raw, scenario.source)
        path = export_scenario(scenario, args.format, args.out)
    except (ScenarioError, InputError) as err:
        return _bad_input(err)
    print(path)
    return EXIT_OK


def cmd_docs(args) -> int:
    from .tooling.build import build_all
    from .tooling.fmu_docs import DOCS, generate

    for path in generate(build_all(log=lambda *a: None), args.out or DOCS):
        print(path)
    return EXIT_OK


def cmd_report(args) -> int:
    from .formation.scenario import ScenarioError
    from .outputs.report import build_report

    try:
        path = build_report(args.out, quick=args.quick, log=lambda text: print(text, file=sys.stderr))
    except (ScenarioError, InputError) as err:
        return _bad_input(err)
    except RuntimeError as err:
        print(f"auh-formation: report failed: {err}", file=sys.stderr)
        return EXIT_FAILED
    print(path)
    return EXIT_OK


COMMANDS = {"build": cmd_build, "validate": cmd_validate, "run": cmd_run, "plot": cmd_plot, "export": cmd_export,
            "docs": cmd_docs,
            "report": cmd_report}

if __name__ == "__main__":
    sys.exit(main())
