"""Campaign speed-up: 8 cases of ``two_auh`` on a 2-worker LocalCluster vs 8 sequential runs.

    python benchmarks/bench_campaign.py [--repeat 3] [--cases 8] [--workers 2] [--stop-time 30] [--commands] [--json FILE]

The 8 cases differ in the adaptation gain ``Gamma`` (so no result is reused). Both sides
run the same cases with :func:`orchestrator.runner.run_scenario`:

* ``sequential``: one after the other in this process (FMUs built and extracted once,
  before timing);
* ``campaign``: :func:`orchestrator.campaigns.campaign.run_campaign` (the ``auh-formation sweep``
  code path, plots off) in a fresh process, its wall time with the cluster's start and stop included
  (``total``) and without the start (``cases``: from the cluster being up to the return,
  its stop included).

* ``commands`` (with ``--commands``): what a user types, each side a command in its own
  process (interpreter start, imports and FMU loading included): 8 ``auh-formation run
  CASE.toml --no-plots`` one after the other (how a study ran before campaigns: one command
  per run) against one ``auh-formation sweep SWEEP.toml --no-plots --workers 2``;

* ``pool`` (the machine's ceiling, no Dask): the same runs on a
  ``concurrent.futures.ProcessPoolExecutor`` of ``--workers`` spawned processes, its start and
  shutdown included: what plain worker processes reach on this machine, so the campaign's
  own cost is the gap between ``pool`` and ``campaign``.

Prints the medians over ``--repeat``, the ratios sequential / campaign (and sequential / pool)
of the medians and the median of the per-repeat ratios (robust to a load that drifts between
repeats). The issue's
target is a speed-up >= 1.7x on 2 workers; on a machine shared with other jobs the
workers get less than a core each, so say how loaded the machine was (load average).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_args import completed, count, seconds, stop, valid_scenarios  # noqa: E402
from orchestrator.campaigns.campaign import run_campaign  # noqa: E402
from orchestrator.runner import run_scenario  # noqa: E402
from orchestrator.formation.scenario import load_scenario, with_overrides  # noqa: E402

TWO_AUH = ROOT / "scenarios" / "two_auh.toml"


def gammas(cases: int) -> list[float]:
    return [0.001 * 2**i for i in range(cases)]


def sweep_text(cases: int, stop_time: float) -> str:
    return (f'base = "{TWO_AUH}"\n[overrides]\n"simulation.stop_time" = {stop_time!r}\n'
            f'[[axes]]\npath = "controller.parameters.Gamma"\nvalues = {gammas(cases)!r}\n')


def write_sweep(work: Path, cases: int, stop_time: float) -> Path:
    sweep = work / "bench.toml"
    sweep.write_text(sweep_text(cases, stop_time))
    return sweep


def case_scenario(gamma: float, stop_time: float):
    """One case as a scenario (what the sweep's case of this ``Gamma`` is)."""
    return with_overrides(load_scenario(TWO_AUH), {"simulation.stop_time": stop_time, "controller.parameters.Gamma": gamma})


def sequential(cases: int, stop_time: float, work: Path) -> float:
    scenarios = [case_scenario(g, stop_time) for g in gammas(cases)]
    wall0 = time.perf_counter()
    for i, scenario in enumerate(scenarios):
        completed(run_scenario(scenario, out_dir=work / f"s{i}"), f"case {i}")
    return time.perf_counter() - wall0


def _run_one(gamma: float, stop_time: float, out: Path) -> bool:
    """One case in a pool process (module level: the spawned processes import it)."""
    return run_scenario(case_scenario(gamma, stop_time), out_dir=out).complete


def pool(cases: int, workers: int, stop_time: float, work: Path) -> float:
    """The cases on a plain process pool, its start and shutdown included."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    wall0 = time.perf_counter()
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as executor:
        done = list(executor.map(_run_one, gammas(cases), [stop_time] * cases,
                                 [work / f"p{i}" for i in range(cases)]))
    if not all(done):
        stop(f"the plain pool's cases {[i for i, ok in enumerate(done) if not ok]} did not complete (their folders: {work})")
    return time.perf_counter() - wall0


def campaign(cases: int, workers: int, stop_time: float, work: Path) -> tuple[float, float]:
    """``(total, cases)`` of :func:`run_campaign` in a fresh process (this one has imported
    ``distributed`` and started the fork server by the second repeat, which a user's
    ``auh-formation sweep`` has not): timed there from the call, our package imported, as
    the sequential side is."""
    child = subprocess.run([sys.executable, __file__, "--one-campaign", str(write_sweep(work, cases, stop_time)),
                            str(work / "campaign"), str(workers)],
                           capture_output=True, text=True)
    if child.returncode != 0:
        stop(f"the campaign's process failed (exit code {child.returncode}):\n{child.stderr[-2000:]}")
    total, inner = json.loads(child.stdout.strip().splitlines()[-1])
    return total, inner


def one_campaign(sweep: Path, out: Path, workers: int) -> None:
    """The child of :func:`campaign`: prints ``[total, cases]`` as JSON."""
    marks = []
    wall0 = time.perf_counter()
    result = run_campaign(sweep, out, workers=workers, plots=False,
                          log=lambda text: marks.append((time.perf_counter(), text)))
    total = time.perf_counter() - wall0
    failed = [(r["id"], r["error"]) for r in result.rows if r["status"] != "ok"]
    if failed:
        stop(f"campaign cases failed: {failed}")
    first = next(t for t, text in marks if text.startswith("dashboard:"))  # just before the first submission
    print(json.dumps([total, total - (first - wall0)]))


def case_text(gamma: float, stop_time: float) -> str:
    """``two_auh.toml`` with ``Gamma`` and the stop time set: one case as a scenario file of its own."""
    text = TWO_AUH.read_text()
    for old, new in (("stop_time = 30.0\n", f"stop_time = {stop_time!r}\n"),
                     ("[controller.parameters]\n", f"[controller.parameters]\nGamma = {gamma!r}\n")):
        if text.count(old) != 1:
            stop(f"{TWO_AUH.name} no longer has exactly one {old.strip()!r} line, which the cases replace")
        text = text.replace(old, new)
    return text


def _command(*args: str) -> float:
    wall0 = time.perf_counter()
    done = subprocess.run([str(Path(sys.executable).with_name("auh-formation")), *args], capture_output=True, text=True)
    if done.returncode != 0:
        stop(f"'auh-formation {' '.join(args)}' failed (exit code {done.returncode}):\n{done.stderr[-2000:]}")
    return time.perf_counter() - wall0


def commands(cases: int, workers: int, stop_time: float, work: Path) -> tuple[float, float]:
    """``(runs, sweep)``: wall time of ``cases`` sequential ``auh-formation run`` commands and of one
    ``auh-formation sweep`` of the same cases, each a process of its own."""
    runs = 0.0
    for i, gamma in enumerate(gammas(cases)):
        case = work / f"case{i}.toml"
        case.write_text(case_text(gamma, stop_time))
        runs += _command("run", str(case), "--out", str(work / f"cmd{i}"), "--no-plots", "--overwrite")
    return runs, _command("sweep", str(write_sweep(work, cases, stop_time)), "--out", str(work / "cmd_campaign"), "--no-plots", "--workers", str(workers))


def main() -> None:
    if sys.argv[1:2] == ["--one-campaign"]:
        return one_campaign(Path(sys.argv[2]), Path(sys.argv[3]), int(sys.argv[4]))
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=count(), default=3, help="repeats; medians reported (default 3)")
    parser.add_argument("--cases", type=count(), default=8, help="cases of two_auh, each another Gamma (default 8)")
    parser.add_argument("--workers", type=count(), default=2, help="the campaign's workers (default 2)")
    parser.add_argument("--stop-time", type=seconds, default=30.0, help="simulated s per case (default 30)")
    parser.add_argument("--commands", action="store_true",
                        help="also time both sides as commands: N 'auh-formation run' against one 'auh-formation sweep'")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the results to FILE")
    args = parser.parse_args()
    valid_scenarios(parser, lambda: case_scenario(gammas(1)[0], args.stop_time))
    seq, total, inner, plain, cmd_runs, cmd_sweep = [], [], [], [], [], []
    with tempfile.TemporaryDirectory(prefix="bench_campaign_") as tmp:
        run_scenario(with_overrides(load_scenario(TWO_AUH), {"simulation.stop_time": 0.5}), out_dir=Path(tmp) / "warm")
        for r in range(args.repeat):
            work = Path(tmp) / f"r{r}"
            seq.append(sequential(args.cases, args.stop_time, work))
            t, c = campaign(args.cases, args.workers, args.stop_time, work)
            total.append(t)
            inner.append(c)
            plain.append(pool(args.cases, args.workers, args.stop_time, work))
            if args.commands:
                runs, sweep = commands(args.cases, args.workers, args.stop_time, work)
                cmd_runs.append(runs)
                cmd_sweep.append(sweep)
            print(f"repeat {r + 1}: sequential {seq[-1]:.1f} s, campaign {t:.1f} s (cases {c:.1f} s), "
                  f"plain pool {plain[-1]:.1f} s" + (f", {args.cases} run commands {cmd_runs[-1]:.1f} s, one sweep "
                                                     f"command {cmd_sweep[-1]:.1f} s" if args.commands else "")
                  + f", load average {os.getloadavg()[0]:.1f}", flush=True)
    m = {"sequential": statistics.median(seq), "campaign_total": statistics.median(total),
         "campaign_cases": statistics.median(inner), "pool": statistics.median(plain)}
    # paired ratios (each repeat's two sides ran minutes apart): robust to a load that drifts between repeats
    m |= {"speedup_paired": statistics.median(a / b for a, b in zip(seq, total)),
          "speedup_paired_cases": statistics.median(a / b for a, b in zip(seq, inner)),
          "speedup_paired_pool": statistics.median(a / b for a, b in zip(seq, plain))}
    m |= {"speedup_total": m["sequential"] / m["campaign_total"], "speedup_cases": m["sequential"] / m["campaign_cases"],
          "speedup_pool": m["sequential"] / m["pool"],
          "cases": args.cases, "workers": args.workers, "stop_time": args.stop_time, "repeat": args.repeat,
          "cpu_count": os.cpu_count(), "load_average_1min": os.getloadavg()[0]}
    print(f"median of {args.repeat}: {args.cases} cases of two_auh ({args.stop_time:g} s): sequential "
          f"{m['sequential']:.1f} s, campaign on {args.workers} workers {m['campaign_total']:.1f} s with the cluster's "
          f"start and stop ({m['campaign_cases']:.1f} s of cases): speed-up {m['speedup_total']:.2f}x "
          f"({m['speedup_cases']:.2f}x without start and stop); median of the per-repeat ratios "
          f"{m['speedup_paired']:.2f}x ({m['speedup_paired_cases']:.2f}x); a plain process pool, no Dask (the machine's "
          f"ceiling): {m['pool']:.1f} s, {m['speedup_pool']:.2f}x (per-repeat {m['speedup_paired_pool']:.2f}x)")
    if args.commands:
        m |= {"run_commands": statistics.median(cmd_runs), "sweep_command": statistics.median(cmd_sweep),
              "speedup_commands": statistics.median(cmd_runs) / statistics.median(cmd_sweep),
              "speedup_paired_commands": statistics.median(a / b for a, b in zip(cmd_runs, cmd_sweep))}
        print(f"as commands: {args.cases} 'auh-formation run' one after the other {m['run_commands']:.1f} s, one "
              f"'auh-formation sweep' {m['sweep_command']:.1f} s: speed-up {m['speedup_commands']:.2f}x "
              f"(per-repeat {m['speedup_paired_commands']:.2f}x)")
    if args.json:
        args.json.write_text(json.dumps(m, indent=2))


if __name__ == "__main__":
    from orchestrator.master.slave import run_then_exit  # D51: no C-library teardown at exit

    run_then_exit(main)
