"""Cost of the co-simulation per AUH and step against the formation size and the worker count.

    python benchmarks/bench_scale.py --agents 4,16,64 --workers 1,2 --stop-time 2 [--repeat 3] [--json]

Each scenario is made in memory from ``scenarios/paper_lozenge.toml``'s settings with ``N``
AUHs whose slots are evenly spaced on a circle of 5 m radius around the leader (the paper's
lozenge for N = 4), each starting 1 m from the leader's start towards its slot (initial error
4 m = 0.8 beta_0, inside the funnel, as the paper scenario), and a ring graph
(``i -- i+1 mod N``). The time is the stepping loop only (``Outcome.wall_time``: the
observers and the recorder included, instantiation, initialization and process start-up
excluded); the median of ``--repeat`` runs. ``run_s`` is the whole run (``run_scenario``: the
FMUs loaded and instantiated, the workers started, the stepping, the results written), and ``start_s``
what it spends before the first step and after the last, ``run_s - wall_s``. ``--json`` prints
``{"runs": [{"agents": N, "workers": K, "steps": S, "wall_s": .., "us_per_agent_step": .., "run_s": ..,
"start_s": ..}, ...]}`` (and, for ``K > 1``, ``ratio_paired``: the median of each run's time over the
one-process run just before it, ``ratios_paired_all``: each of those, with 4 runs or more
``ratio_paired_quartiles``: their first and third quartile, and ``ratio_sandwiched``: the median of each
run's time over the mean of the one-process runs just before and just after it, :func:`sandwiched`) with ``load_average`` and ``cores_available``: how many cores the largest K busy processes got
at once, before and after the runs (:func:`cores_available`; 2.0 on two free cores; this VM
gave 1.5-2.0 within minutes), since a speed-up can only be read against it.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import statistics
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_args import count, seconds  # noqa: E402
from orchestrator.formation.scenario import Scenario, parse_scenario  # noqa: E402
from orchestrator.master.execution import available_cores  # noqa: E402
from orchestrator.runner import run_scenario  # noqa: E402

PAPER = ROOT / "scenarios" / "paper_lozenge.toml"
RADIUS = 5.0  # m, the paper's slot distance from the leader
START_FRACTION = 0.2  # of the way from the leader's start to the slot: |e1(0)| = 0.8 RADIUS < beta_0 = 5


def ring_scenario(agents: int, stop_time: float, workers: int = 1, algorithm: str | None = None,
                  master_agents: int | None = None) -> Scenario:
    """The paper's settings with ``agents`` AUHs on a circle of slots and a ring graph (see the module
    docstring); ``master_agents`` as ``simulation.master_agents`` (None: the formation's own share)."""
    raw = copy.deepcopy(tomllib.loads(PAPER.read_text()))
    start = raw["agents"][0]["eta0"][:2]  # [20, -29]: 1 m from the leader's start [20, -30] towards (0, 5)
    leader_start = [start[0], start[1] - START_FRACTION * RADIUS]
    raw["agents"] = []
    for i in range(agents):
        angle = math.pi / 2 - 2 * math.pi * i / agents  # auh1 at (0, 5), then clockwise as the paper's lozenge
        offset = [RADIUS * math.cos(angle), RADIUS * math.sin(angle)]
        eta0 = [leader_start[j] + START_FRACTION * offset[j] for j in range(2)]
        raw["agents"].append({"name": f"auh{i + 1}", "offset": offset + [0.0] * 4, "eta0": eta0 + [0.0] * 4})
    names = [a["name"] for a in raw["agents"]]
    raw["graph"] = {"kind": "undirected", "edges": [[names[i], names[(i + 1) % agents]] for i in range(agents)]
                    if agents > 2 else [names[:2]] if agents == 2 else []}
    raw["simulation"].update(stop_time=stop_time, workers=workers)
    if master_agents is not None:
        raw["simulation"]["master_agents"] = master_agents
    if algorithm is not None:
        raw["simulation"]["algorithm"] = algorithm
    raw["scenario"]["name"] = f"ring_{agents}"
    return parse_scenario(raw, PAPER)


def stepping_time(agents: int, workers: int, stop_time: float,
                  master_agents: int | None = None) -> tuple[float, int, float]:
    """Wall time (s) of one run's stepping loop, its step count, and the wall time of the whole run (s)."""
    scenario = ring_scenario(agents, stop_time, workers, master_agents=master_agents)
    with tempfile.TemporaryDirectory(prefix="auh_bench_scale_") as out:
        wall0 = time.perf_counter()
        result = run_scenario(scenario, out)
        whole = time.perf_counter() - wall0
    if not result.complete:
        raise SystemExit(f"bench_scale: N = {agents}, K = {workers} failed: {result.outcome.error}")
    return result.outcome.wall_time, result.outcome.steps, whole


def measure(agents: int, workers: list[int], stop_time: float, repeat: int) -> list[dict]:
    """Median stepping-loop wall time of ``repeat`` runs per worker count. The worker counts take
    turns (K = 1, 2, 1, 2, ...), so a load that drifts on the shared machine hits all of them alike."""
    walls, wholes = {k: [] for k in workers}, {k: [] for k in workers}
    steps = 0
    for _ in range(repeat):
        for k in workers:
            wall, steps, whole = stepping_time(agents, k, stop_time)
            walls[k].append(wall)
            wholes[k].append(whole)
    runs = []
    for k in workers:
        wall = statistics.median(walls[k])
        runs.append({"agents": agents, "workers": k, "steps": steps, "wall_s": wall,
                     "us_per_agent_step": 1e6 * wall / (steps * agents), "run_s": statistics.median(wholes[k]),
                     "start_s": statistics.median(b - a for a, b in zip(walls[k], wholes[k])), "wall_s_all": walls[k]})
        if k != 1 and 1 in walls:  # each run against the one-process run just before it: a slow phase
            # of this VM that spans both cancels (the ratio of the medians can pair runs minutes apart)
            ratios = [b / a for a, b in zip(walls[1], walls[k])]
            runs[-1]["ratio_paired"] = statistics.median(ratios)
            runs[-1]["ratios_paired_all"] = ratios
            if len(ratios) >= 4:  # the middle half of them: how far this VM moved the ratio
                q1, _, q3 = statistics.quantiles(ratios, n=4, method="inclusive")
                runs[-1]["ratio_paired_quartiles"] = [q1, q3]
            runs[-1]["ratio_sandwiched"] = statistics.median(sandwiched(walls[1], walls[k]))
    return runs


def sandwiched(ones: list[float], others: list[float]) -> list[float]:
    """Each of ``others`` (the runs of a worker count, one per round) over the mean of the one-process runs
    around it: the one of its round, just before it, and the next round's, just after (the last has only
    the one before). A VM whose speed drifts linearly over the three runs cancels exactly; pairing with
    the run before only leaves the drift of one run in each ratio."""
    return [b / ((ones[i] + ones[i + 1]) / 2 if i + 1 < len(ones) else ones[i]) for i, b in enumerate(others)]


def _busy_loop(n: int) -> float:
    """Seconds of a pure-Python loop of ``n`` iterations (one core's speed, no memory traffic)."""
    wall0 = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i
    return time.perf_counter() - wall0


def cores_available(processes: int, n: int = 10_000_000) -> float:
    """How many cores ``processes`` busy processes get at once: ``processes * t_alone / t_together``.

    On a VM the second vCPU can be slower, or shared, at times; a parallel speed-up can only
    be read against what the machine delivered while it was measured.
    """
    import multiprocessing

    alone = _busy_loop(n)
    with multiprocessing.get_context("spawn").Pool(processes) as pool:
        together = pool.map(_busy_loop, [n] * processes)
    return processes * alone / statistics.median(together)


def _counts(text: str, flag: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise SystemExit(f"bench_scale: {flag}: expected whole numbers separated by commas, got {text!r}") from None
    if not values or min(values) < 1:
        raise SystemExit(f"bench_scale: {flag}: every count must be >= 1, got {text!r}")
    return values


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", default="4,16,64", help="formation sizes N, comma-separated (default 4,16,64)")
    parser.add_argument("--workers", default=f"1,{available_cores()}",
                        help="worker counts K, comma-separated (default 1 and the cores this process may run on)")
    parser.add_argument("--stop-time", type=seconds, default=2.0, metavar="T", help="simulated s per run (default 2)")
    parser.add_argument("--repeat", type=count(), default=3, help="runs per (N, K); the median is reported (default 3)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--figure", type=Path, default=None, metavar="PNG",
                        help="also draw the cost per AUH-step against N, one line per worker count")
    args = parser.parse_args(argv)
    agents, workers = _counts(args.agents, "--agents"), _counts(args.workers, "--workers")
    parallel = max(workers)
    capacity = [cores_available(parallel)] if parallel > 1 else []
    runs = []
    for n in agents:
        # more workers than agents: simulation.workers refuses it
        for r in measure(n, [k for k in workers if k <= n], args.stop_time, args.repeat):
            runs.append(r)
            if not args.json:
                paired = (f"  {r['ratio_paired']:.3f} of 1 process (paired; {r['ratio_sandwiched']:.3f} against the "
                          "runs before and after)") if "ratio_paired" in r else ""
                if "ratio_paired_quartiles" in r:
                    paired += " [quartiles {:.3f}, {:.3f}; at or below 0.6 in {} of {}]".format(
                        *r["ratio_paired_quartiles"], sum(x <= 0.6 for x in r["ratios_paired_all"]),
                        len(r["ratios_paired_all"]))
                print(f"N = {n:3d}  K = {r['workers']}  {r['steps']} steps  {r['wall_s']:8.3f} s  "
                      f"{r['us_per_agent_step']:7.1f} us per AUH-step  (whole run {r['run_s']:.2f} s, "
                      f"{r['start_s']:.2f} s of it outside the stepping){paired}", flush=True)
    if capacity:
        capacity.append(cores_available(parallel))
    if args.json:
        print(json.dumps({"runs": runs, "load_average": list(os.getloadavg()), "cores_available": capacity}))
    elif capacity:
        print(f"cores delivered to {parallel} busy processes (pure-Python loop, before and after): "
              + " and ".join(f"{c:.2f}" for c in capacity))
    if args.figure is not None:
        draw(runs, args.figure)
    return 0


def draw(runs: list[dict], path: Path) -> Path:
    """The scaling figure: us per AUH-step against N (log axis), one line per worker count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for k in sorted({r["workers"] for r in runs}):
        mine = sorted((r["agents"], r["us_per_agent_step"]) for r in runs if r["workers"] == k)
        ax.plot([n for n, _ in mine], [c for _, c in mine], "o-", label=f"{k} worker{'s' if k > 1 else ''}"
                if k > 1 else "1 process")
    ax.set_xscale("log", base=2)
    ax.set_xticks(sorted({r["agents"] for r in runs}), [str(n) for n in sorted({r["agents"] for r in runs})])
    ax.set_xlabel("AUHs in the formation N")
    ax.set_ylabel("wall time per AUH and step (us)")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title("Stepping cost per AUH-step (ring graphs, medians)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


if __name__ == "__main__":
    from orchestrator.master.slave import run_then_exit  # D51: no C-library teardown at exit

    run_then_exit(main)
