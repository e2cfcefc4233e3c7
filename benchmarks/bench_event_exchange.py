"""What event-triggered broadcasting saves in the co-simulation master (issue 11).

    python benchmarks/bench_event_exchange.py [--repeat 3] [--stop-time 200] [--json]

Runs ``scenarios/paper_lozenge.toml`` (every adaptive step changes the weights, so the
master transfers them every step until the switch) and ``scenarios/event_triggered.toml``
(the master transfers a controller's weights only after a new broadcast) through the
FMU co-simulation and prints, per scenario, the median wall time of the stepping loop and
what the weight exchange moved: weight reads (``fmi2GetReal`` of one controller's 1,200
``W_hat``), neighbour-sum writes (``fmi2SetReal`` of one controller's 1,200 ``W_sum``) and
the values they carried. The counts come from the exchange function itself (its changed
inputs and the outputs it returns). On a shared machine wall times are noisy: read the
medians and the ratio.
"""

from __future__ import annotations

import json
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_args import completed, stop  # noqa: E402
from bench_paper import arguments  # noqa: E402

from orchestrator.master.functions import AdjacencySum  # noqa: E402
from orchestrator.formation.scenario import load_scenario, with_overrides  # noqa: E402
from orchestrator.runner import run_scenario  # noqa: E402

SCENARIOS = {"paper": ROOT / "scenarios" / "paper_lozenge.toml",
             "event_triggered": ROOT / "scenarios" / "event_triggered.toml"}


class Counted(AdjacencySum):
    """AdjacencySum counting the inputs transferred to it and the outputs it has written."""

    reads = writes = 0

    def calculate(self, t, changed=None):
        written = super().calculate(t, changed)
        Counted.reads += len(self.inputs) if changed is None else len(changed)
        Counted.writes += len(self.outputs) if written is None else len(written)
        return written


def measure(path: Path, repeat: int, stop_time: float, work: Path) -> dict:
    import orchestrator.formation.structure as structure

    walls, counts = [], []
    original = structure.AdjacencySum
    structure.AdjacencySum = Counted
    try:
        for r in range(repeat):
            Counted.reads = Counted.writes = 0
            result = completed(run_scenario(path, work / f"{path.stem}-{r}", stop_time=stop_time), f"{path.name}")
            walls.append(result.summary["wall_time"])
            counts.append((Counted.reads, Counted.writes))
    finally:
        structure.AdjacencySum = original
    if len(set(counts)) != 1:  # deterministic: the same transfers every run
        stop(f"{path.name}: the runs moved different numbers of weights (reads, writes): {counts}")
    reads, writes = counts[0]
    values = 1200
    network = result.summary["network"]
    return {"wall_median": statistics.median(walls), "wall_runs": walls, "weight_reads": reads,
            "sum_writes": writes, "values_transferred": (reads + writes) * values,
            "broadcasts": network["totals"]["broadcasts"], "steps": result.summary["steps"],
            "max_error_after_tf": max(max(a["max_abs_error_after_tf"]) for a in result.summary["agents"].values()),
            "consensus_error": network["consensus_error"],
            "consensus_error_experience": network["consensus_error_experience"]}


def main() -> None:
    args = arguments(__doc__, check=lambda a: [with_overrides(load_scenario(path), {"simulation.stop_time": a.stop_time})
                                               for path in SCENARIOS.values()])
    with tempfile.TemporaryDirectory(prefix="auh_bench_") as tmp:
        results = {name: measure(path, args.repeat, args.stop_time, Path(tmp)) for name, path in SCENARIOS.items()}
    print(f"4 AUHs, {args.stop_time:g} s at 0.01 s, median of {args.repeat} runs (stepping loop only)")
    print(f"{'scenario':16s} {'wall':>9s} {'W_hat reads':>12s} {'W_sum writes':>13s} {'values moved':>13s} "
          f"{'max |e| after t_f':>18s}")
    for name, r in results.items():
        print(f"{name:16s} {r['wall_median']:7.2f} s {r['weight_reads']:12d} {r['sum_writes']:13d} "
              f"{r['values_transferred']:13d} {r['max_error_after_tf']:18.2e}")
    p, e = results["paper"], results["event_triggered"]
    print(f"event_triggered / paper: wall {e['wall_median'] / p['wall_median']:.3f}, values moved "
          f"{e['values_transferred'] / p['values_transferred']:.4f}")
    if args.json:
        print(json.dumps(results, indent=2))


if __name__ == "__main__":
    from orchestrator.master.slave import run_then_exit  # D51: no C-library teardown at exit

    run_then_exit(main)
