"""Wall time of the paper scenario: FMU co-simulation vs the same maths without FMI.

    python benchmarks/bench_paper.py [--repeat 3] [--stop-time 200] [--json]

Modes, each run through the FMUs (``orchestrator.runner``) and directly (``orchestrator.formation.direct``):

* ``adaptive``: adaptive NN control for the whole run (the paper's Table 3, left column);
* ``experience``: experience-based control for the whole run, from the weights learned by a
  ``learn_then_experience`` run of the same scenario (Table 3, right column);
* ``as_shipped``: the scenario as shipped (learn until 20 + 20 pi s, then experience).

Prints medians over ``--repeat`` runs of the stepping loop's wall time (instantiation and
the FMU build excluded) and the ratios the issue asks for: FMI overhead (co-simulation /
direct: the ratio of the medians, and the median of each run's ratio to the direct run right
after it, ``paired``) and experience / adaptive. With ``--json`` it prints one JSON object instead,
``{"adaptive": {"cosim_s": .., "direct_s": .., ...}, "experience": {...}, "as_shipped": {...}}``
(anything the runs print goes to stderr). The paper: 97.62 s adaptive, 83.67 s experience
(ratio 0.857), MATLAB 2021a on an i5-11400.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import statistics
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from orchestrator.formation.direct import run_direct  # noqa: E402
from orchestrator.runner import run_scenario  # noqa: E402
from orchestrator.formation.scenario import parse_scenario  # noqa: E402
from bench_args import completed, count, seconds, valid_scenarios  # noqa: E402

PAPER = ROOT / "scenarios" / "paper_lozenge.toml"


def scenario(mode: str, stop_time: float, experience_dir: Path | None):
    raw = tomllib.loads(PAPER.read_text())
    raw["simulation"]["stop_time"] = stop_time
    if mode != "as_shipped":
        raw["learning"]["mode"] = mode
    if mode == "experience":
        raw["learning"]["experience_file"] = str(experience_dir / "{name}.json")
    return parse_scenario(copy.deepcopy(raw), PAPER)


def measure(mode: str, repeat: int, stop_time: float, experience_dir, work: Path) -> dict:
    cosim, direct, errors = [], [], []
    for r in range(repeat):
        result = completed(run_scenario(scenario(mode, stop_time, experience_dir), work / f"{mode}-{r}"), f"the {mode} run")
        cosim.append(result.summary["wall_time"])
        errors.append(max(max(a["max_abs_error_after_tf"]) for a in result.summary["agents"].values()))
        direct.append(run_direct(scenario(mode, stop_time, experience_dir)).wall_time)
    return {
        "cosim_s": statistics.median(cosim), "direct_s": statistics.median(direct),
        "overhead": statistics.median(cosim) / statistics.median(direct),
        # each direct run follows its co-simulation in the same process: a paired ratio is less
        # exposed to this VM's phases, which move both by 20 % and more within minutes
        "overhead_paired": statistics.median(c / d for c, d in zip(cosim, direct)),
        "cosim_runs_s": cosim, "direct_runs_s": direct, "max_error_after_tf": max(errors),
    }


def report(results: dict, repeat: int, stop_time: float) -> None:
    """The human table."""
    print(f"paper scenario, 4 AUHs, {stop_time:g} s at 0.01 s, median of {repeat} runs (stepping loop only)")
    print(f"{'mode':12s} {'co-simulation':>14s} {'direct':>10s} {'FMI overhead':>13s} {'paired':>7s} "
          f"{'max |e| after t_f':>18s}")
    for mode, r in results.items():
        print(f"{mode:12s} {r['cosim_s']:12.2f} s {r['direct_s']:8.2f} s {r['overhead']:12.2f}x "
              f"{r['overhead_paired']:6.2f}x {r['max_error_after_tf']:17.2e}")
    a, e, p = results["adaptive"], results["experience"], results["as_shipped"]
    print(f"experience / adaptive: co-simulation {e['cosim_s'] / a['cosim_s']:.3f}, direct "
          f"{e['direct_s'] / a['direct_s']:.3f} (paper: 83.67 / 97.62 = 0.857)")
    print(f"targets (issue 12): as shipped <= 10 s ({p['cosim_s']:.1f} s), adaptive <= 12 s ({a['cosim_s']:.1f} s), "
          f"FMI overhead <= 1.5x adaptive ({a['overhead']:.2f}x; paired {a['overhead_paired']:.2f}x)")


def arguments(doc: str, argv=None, check=None) -> argparse.Namespace:
    """``--repeat`` and ``--stop-time`` of the scenario benchmarks (also read by bench_event_exchange);
    ``check(args)`` makes the scenarios they will run, so that an invalid one is a usage error
    (:func:`bench_args.valid_scenarios`)."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--repeat", type=count(), default=3, help="runs per mode; medians reported (default 3)")
    parser.add_argument("--stop-time", type=seconds, default=200.0, help="simulated s per run (default 200)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args(argv)
    if check is not None:
        valid_scenarios(parser, lambda: check(args))
    return args


def main() -> None:
    args = arguments(__doc__, check=lambda a: scenario("adaptive", a.stop_time, None))
    with tempfile.TemporaryDirectory(prefix="auh_bench_") as tmp, \
            contextlib.redirect_stdout(sys.stderr if args.json else sys.stdout):
        work = Path(tmp)
        learn = completed(run_scenario(scenario("as_shipped", max(args.stop_time, 90.0), None), work / "learn"),
                          "the learning run")
        experience_dir = learn.run_dir / "experience"
        results = {mode: measure(mode, args.repeat, args.stop_time, experience_dir, work)
                   for mode in ("adaptive", "experience", "as_shipped")}
    if args.json:
        print(json.dumps(results))
    else:
        report(results, args.repeat, args.stop_time)


if __name__ == "__main__":
    from orchestrator.master.slave import run_then_exit  # D51: no C-library teardown at exit

    run_then_exit(main)
