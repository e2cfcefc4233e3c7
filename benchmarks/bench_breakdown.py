"""Where a step of the FMU co-simulation goes, against the same maths run without FMI.

    python benchmarks/bench_breakdown.py [--mode adaptive] [--stop-time 10] [--repeat 9] [--json]

Each repeat runs the paper scenario (``scenarios/paper_lozenge.toml``, 4 AUHs, one process) four
times for ``--stop-time`` simulated seconds, after a first 1-s run of each kind (what a process does
once), in two back-to-back pairs: through the FMUs and directly (``orchestrator.formation.direct``)
untimed, then both with every piece timed (the master's step, and the maths in either). The FMI
overhead is the ratio of the untimed pair; the pieces come from the timed one, in us per macro step:

* ``controllers``, ``plants``, ``leader``: the ``fmi2DoStep`` calls of each role (fmpy's ctypes call,
  pythonfmu's C++ layer, the FMU's adapter and the maths); ``controller_maths`` and ``plant_maths`` are
  the core maths inside them (``FormationController.step``, ``PlantModel.step``: the FMUs run in this
  process, each with its own copy of the package, whose classes are timed too);
* ``transfers``: the connections (step 2 of a macro step less its doSteps);
* ``exchange``: the functions of step 1 (the weight exchange over the graph);
* ``recorder``, ``tracking_monitor``, ``communication_monitor``: the observers (``observe`` and
  ``complete``);
* ``loop``: the rest of the stepping loop (its own Python, the clock, the checks).

The direct run's pieces: ``controller_maths``, ``plant_maths``, ``exchange`` (``Channel.exchange``) and
``loop`` (the leader's trajectory, the event checks, the tracking maxima, the lists). A co-simulation's
pieces are counted while its execution runs (not in its set-up or after it), and a piece inside itself
once. Medians over the repeats for the step times and the overhead; the pieces are those of one
repeat, the one whose timed step is the median, so that they add up (:func:`summarize`). ``--json``
prints ``{"mode": .., "steps": .., "repeat": .., "cosim_step_us": .., "direct_step_us": ..,
"instrumented_step_us": .., "instrumented_direct_step_us": .., "overhead": .., "overhead_paired": ..,
"pieces_of": {"instrumented_step_us": .., "instrumented_direct_step_us": ..}, "cosim_us": {piece: us},
"direct_us": {piece: us}, "extra_us": {part: us}}``; ``extra_us`` splits that repeat's timed cost above
its timed direct run (``pieces_of``' difference) into the FMUs' own cost beyond the maths, the maths'
difference, the transfers, the exchange's difference, the observers and the loop's difference
(:func:`extra_cost`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_args import completed, count, seconds, stop, valid_scenarios  # noqa: E402
from bench_paper import scenario  # noqa: E402
from bench_patch import patched  # noqa: E402
from orchestrator.formation.direct import run_direct  # noqa: E402
from orchestrator.formation.monitor import TrackingMonitor  # noqa: E402
from orchestrator.formation.network import Channel, CommunicationMonitor  # noqa: E402
from orchestrator.master import algorithm  # noqa: E402
from orchestrator.master.execution import ExecutionBase  # noqa: E402
from orchestrator.master.recorder import Recorder  # noqa: E402
from orchestrator.master.slave import Slave  # noqa: E402
from orchestrator.runner import run_scenario  # noqa: E402

ROLES = ("controllers", "plants", "leader")
OBSERVERS = {"recorder": Recorder, "tracking_monitor": TrackingMonitor, "communication_monitor": CommunicationMonitor}
#: the maths' pieces: (module, class) whose ``step`` is timed; each FMU carries its own copy of the package
#: (``<fmu>_core``), which this process imports when it first instantiates the FMU (:func:`maths_classes`)
MATHS = {"controller_maths": ("controller", "FormationController"), "plant_maths": ("plant", "PlantModel")}
#: the pieces a co-simulation step is split into, in the order printed; ``loop`` is what is left
COSIM = (*ROLES, *MATHS, "transfers", "exchange", *OBSERVERS, "loop")
DIRECT = (*MATHS, "exchange", "loop")


def maths_classes(piece: str) -> list[type]:
    """The classes of ``piece`` (:data:`MATHS`) loaded in this process: the package's own and each FMU's copy."""
    module, name = MATHS[piece]
    found = [getattr(m, name) for key, m in sorted(sys.modules.items())
             if key == f"auh_formation.{module}" or (key.endswith(f"_core.{module}") and hasattr(m, name))]
    return list({id(cls): cls for cls in found}.values())  # a class under two names is timed once


def role_of(slave: Slave) -> str:
    """``controllers``, ``plants`` or ``leader`` (a controller is the FMU with the ``degree`` parameter)."""
    if slave.name == "leader":
        return "leader"
    return "controllers" if "degree" in slave.variables else "plants"


class Timing:
    """What the wrappers of one run share: ``totals`` (s by piece), whether they count now (``counting``:
    inside the stepping, not in the set-up or the end of a run), and how deep each piece is (a piece
    calling itself, e.g. an observer's ``observe`` its own ``complete``, is counted once, outermost)."""

    def __init__(self, totals: dict, counting: bool = True):
        self.totals, self.counting, self.depth = totals, counting, {}


@contextlib.contextmanager
def timed(owner, attribute: str, timing: Timing, key):
    """While inside, every call of ``owner.attribute`` adds its duration (s) to ``timing.totals[key]``, or
    to ``[key(self)]`` when ``key`` is callable (a method), while ``timing.counting`` (:func:`patched`)."""
    totals, depth = timing.totals, timing.depth

    def make(original):
        def wrapper(*args, **kwargs):
            name = key(args[0]) if callable(key) else key
            if not timing.counting or depth.get(name):
                return original(*args, **kwargs)
            depth[name] = 1
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                totals[name] = totals.get(name, 0.0) + time.perf_counter() - start
                depth[name] = 0
        return wrapper

    with patched(owner, attribute, make):
        yield timing


@contextlib.contextmanager
def counting_while(owner, attribute: str, timing: Timing):
    """``timing.counting`` only during calls of ``owner.attribute`` (e.g. an execution's ``run``)."""
    def make(original):
        def wrapper(*args, **kwargs):
            timing.counting = True
            try:
                return original(*args, **kwargs)
            finally:
                timing.counting = False
        return wrapper

    with patched(owner, attribute, make):
        yield timing


@contextlib.contextmanager
def instrumented(totals: dict, direct: bool):
    """The timings of one run (see the module docstring) into ``totals``: a co-simulation's while its
    execution runs (``ExecutionBase.run``), the direct run's throughout (its maths and exchange are called
    in its stepping loop only)."""
    timing = Timing(totals, counting=direct)
    with contextlib.ExitStack() as stack:
        for piece in MATHS:
            for cls in maths_classes(piece):
                stack.enter_context(timed(cls, "step", timing, piece))
        if direct:
            stack.enter_context(timed(Channel, "exchange", timing, "exchange"))
        else:
            stack.enter_context(counting_while(ExecutionBase, "run", timing))
            stack.enter_context(timed(Slave, "do_step", timing, role_of))
            # step 1 and step 2 of FixedStepAlgorithm.step, looked up in the module at every step
            stack.enter_context(timed(algorithm, "calculate_functions", timing, "exchange"))
            stack.enter_context(timed(algorithm, "step_simulators", timing, "step_simulators"))
            for piece, cls in OBSERVERS.items():
                for method in ("observe", "complete"):
                    if hasattr(cls, method):
                        stack.enter_context(timed(cls, method, timing, piece))
        yield totals


def split(totals: dict, wall: float, steps: int, pieces: tuple) -> dict[str, float]:
    """``totals`` (s over the run) as us per step in ``pieces``' order, ``loop`` being ``wall`` less the
    top-level pieces (the maths lie inside the doSteps, the doSteps inside ``step_simulators``, whose
    remainder is ``transfers``)."""
    us = {k: v / steps * 1e6 for k, v in totals.items()}
    if "step_simulators" in us:
        us["transfers"] = us.pop("step_simulators") - sum(us.get(r, 0.0) for r in ROLES)
        top = [k for k in pieces if k not in MATHS and k != "loop"]
    else:
        top = [k for k in pieces if k != "loop"]
    us["loop"] = wall / steps * 1e6 - sum(us.get(k, 0.0) for k in top)
    return {k: us.get(k, 0.0) for k in pieces}


def extra_cost(cosim: dict, direct: dict) -> dict[str, float]:
    """The co-simulation's cost above the direct run's (us per step), piece by piece: ``fmus`` the doSteps
    beyond the maths inside them, ``maths`` the maths' own difference, ``transfers``, ``exchange`` the
    difference of the two exchanges, ``observers`` (the direct run has none but its maxima, which are in
    its loop) and ``loop`` the difference of the loops. Sums to the difference of the two totals."""
    maths = sum(cosim[k] for k in MATHS)
    return {
        "fmus": sum(cosim[r] for r in ROLES) - maths,
        "maths": maths - sum(direct[k] for k in MATHS),
        "transfers": cosim["transfers"],
        "exchange": cosim["exchange"] - direct["exchange"],
        "observers": sum(cosim[k] for k in OBSERVERS),
        "loop": cosim["loop"] - direct["loop"],
    }


def one_repeat(mode: str, stop_time: float, experience_dir, work: Path, r: int) -> dict:
    # each pair back to back (the untimed pair for the overhead, the timed pair for the pieces); the
    # untimed co-simulation first, which also loads the FMUs' copies of the maths (maths_classes)
    plain = completed(run_scenario(scenario(mode, stop_time, experience_dir), work / f"plain-{r}"), f"the {mode} run")
    plain_direct = run_direct(scenario(mode, stop_time, experience_dir))
    totals: dict = {}
    with instrumented(totals, direct=False):
        timed_run = completed(run_scenario(scenario(mode, stop_time, experience_dir), work / f"timed-{r}"),
                              f"the timed {mode} run")
    direct_totals: dict = {}
    with instrumented(direct_totals, direct=True):
        direct = run_direct(scenario(mode, stop_time, experience_dir))
    steps = timed_run.outcome.steps
    if not all(direct_totals.get(k) for k in MATHS) or not all(totals.get(k) for k in MATHS):
        stop("the FMUs did not call this process's maths classes (a host with its own copy of "
             "auh_formation?); the maths cannot be timed inside them")
    return {
        "steps": steps,
        "cosim_step_us": plain.outcome.wall_time / steps * 1e6,
        "instrumented_step_us": timed_run.outcome.wall_time / steps * 1e6,
        "direct_step_us": plain_direct.wall_time / plain_direct.steps * 1e6,
        "instrumented_direct_step_us": direct.wall_time / direct.steps * 1e6,
        "cosim_us": split(totals, timed_run.outcome.wall_time, steps, COSIM),
        "direct_us": split(direct_totals, direct.wall_time, direct.steps, DIRECT),
    }


def summarize(runs: list[dict], mode: str) -> dict:
    """The medians of the step times and the overhead over ``runs``, and the pieces of one run: the repeat
    whose timed step is the median (the lower one of an even count), so that they add up."""
    def med(key):
        return statistics.median(r[key] for r in runs)

    middle = sorted(runs, key=lambda r: r["instrumented_step_us"])[(len(runs) - 1) // 2]
    out = {"mode": mode, "steps": runs[0]["steps"], "repeat": len(runs)}
    for key in ("cosim_step_us", "direct_step_us", "instrumented_step_us", "instrumented_direct_step_us"):
        out[key] = med(key)
    out["overhead"] = out["cosim_step_us"] / out["direct_step_us"]
    out["overhead_paired"] = statistics.median(r["cosim_step_us"] / r["direct_step_us"] for r in runs)
    out["pieces_of"] = {k: middle[k] for k in ("instrumented_step_us", "instrumented_direct_step_us")}
    out["cosim_us"], out["direct_us"] = middle["cosim_us"], middle["direct_us"]
    out["extra_us"] = extra_cost(middle["cosim_us"], middle["direct_us"])
    return out


def report(m: dict) -> None:
    print(f"paper scenario, {m['mode']}, {m['steps']} steps, medians of {m['repeat']} repeats, us per macro step")
    print(f"co-simulation {m['cosim_step_us']:.0f} us, direct {m['direct_step_us']:.0f} us (untimed runs): FMI overhead "
          f"{m['overhead']:.2f}x (paired {m['overhead_paired']:.2f}x); timed {m['instrumented_step_us']:.0f} and "
          f"{m['instrumented_direct_step_us']:.0f} us")
    one = m["pieces_of"]
    print(f"the pieces of the median repeat (timed: {one['instrumented_step_us']:.0f} us, direct "
          f"{one['instrumented_direct_step_us']:.0f} us):")
    print(f"{'piece':24s} {'co-simulation':>14s} {'direct':>8s}")
    for piece in COSIM:
        direct = m["direct_us"].get(piece)
        print(f"{piece:24s} {m['cosim_us'][piece]:14.1f} {'' if direct is None else f'{direct:8.1f}'}")
    print("the co-simulation's cost above the direct run's (the same repeat; the parts add up to its difference):")
    for piece, us in m["extra_us"].items():
        print(f"  {piece:22s} {us:8.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=("adaptive", "experience", "as_shipped"), default="adaptive")
    parser.add_argument("--stop-time", type=seconds, default=10.0, help="simulated s per run (default 10)")
    parser.add_argument("--repeat", type=count(), default=9, help="repeats; medians reported (default 9)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args()
    valid_scenarios(parser, lambda: scenario("adaptive", args.stop_time, None))
    with tempfile.TemporaryDirectory(prefix="auh_breakdown_") as tmp, \
            contextlib.redirect_stdout(sys.stderr if args.json else sys.stdout):
        work = Path(tmp)
        experience_dir = None
        if args.mode == "experience":
            learn = completed(run_scenario(scenario("as_shipped", 90.0, None), work / "learn"), "the learning run")
            experience_dir = learn.run_dir / "experience"
        # a first run in a process pays for loading and compiling what later runs find ready
        run_scenario(scenario(args.mode, 1.0, experience_dir), work / "warm-up")
        run_direct(scenario(args.mode, 1.0, experience_dir))
        runs = [one_repeat(args.mode, args.stop_time, experience_dir, work, r) for r in range(args.repeat)]
        result = summarize(runs, args.mode)
    if args.json:
        print(json.dumps(result))
    else:
        report(result)


if __name__ == "__main__":
    from orchestrator.master.slave import run_then_exit  # D51: no C-library teardown at exit

    run_then_exit(main)
