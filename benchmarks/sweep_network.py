"""Tracking, consensus and communication load against the trigger threshold and the loss rate.

    python benchmarks/sweep_network.py [--stop-time 200] [--json FILE]

Runs the paper scenario with ``orchestrator.formation.direct`` (the same maths and the same channel
as the co-simulation, bit for bit, ``tests/test_network.py``, without the FMI calls) for each
trigger setting (``trigger_rel`` at ``min_interval = 0.1 s``, then longer ``min_interval``)
and each Bernoulli loss rate (0.1 s delay), and prints per run: the largest error after
``t_f`` (m or rad), broadcasts per AUH, values sent, messages lost, and the consensus error
(``max_i ||W_i - mean W||_F / ||mean W||_F``) of ``W_hat`` (largest over ``[t_f, t_b]``,
sampled at the output interval) and of the experience ``W_bar``.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_args import seconds, valid_scenarios  # noqa: E402
from orchestrator.formation.direct import run_direct  # noqa: E402
from orchestrator.formation.network import consensus_error  # noqa: E402
from orchestrator.formation.scenario import parse_scenario  # noqa: E402

PAPER = ROOT / "scenarios" / "paper_lozenge.toml"
TRIGGERS = [(0.02, 0.1), (0.05, 0.1), (0.2, 0.1), (0.5, 0.1), (1.0, 0.1), (0.05, 1.0), (0.05, 5.0)]
LOSSES = [0.3, 0.6, 0.9, 1.0]


def one_run(label: str, raw: dict) -> dict:
    run = run_direct(parse_scenario(raw, PAPER), record=True)
    h = run.history
    t_f, t_b = run.maxima.t_f.max(), run.maxima.t_b.min()
    window = (h["time"] >= t_f) & (h["time"] <= t_b)
    counts = run.channel.counters([str(i) for i in range(len(run.controllers))])
    return {
        "run": label,
        "max_error_after_tf": float(run.maxima.max_after_tf.max()),
        "broadcasts_per_auh": [b.broadcasts if b is not None else run.steps + 1 for b in run.triggers],
        "values_sent": counts["totals"]["values_sent"],
        "lost": counts["totals"]["lost"],
        "consensus_W_hat_max_tf_tb": float(h["consensus"][window].max()),
        "consensus_W_bar": consensus_error(np.array([c.W_bar for c in run.controllers])),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop-time", type=seconds, default=200.0, help="simulated s per run (default 200)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    base = tomllib.loads(PAPER.read_text())
    t_b = base["learning"]["window"][1]
    if not args.stop_time > t_b:
        ap.error(f"--stop-time: must exceed the end of the learning window t_b = {t_b:g} s (the consensus is measured over [t_f, t_b])")
    base["simulation"]["stop_time"] = args.stop_time
    valid_scenarios(ap, lambda: parse_scenario(copy.deepcopy(base), PAPER))
    runs = [("ideal, no triggering", base)]
    for rel, interval in TRIGGERS:
        raw = copy.deepcopy(base)
        raw["controller"]["parameters"].update(trigger_rel=rel, min_interval=interval)
        runs.append((f"trigger_rel {rel:g}, min_interval {interval:g} s", raw))
    for loss in LOSSES:
        raw = copy.deepcopy(base)
        raw["network"] = {"seed": 2024, "loss": loss, "delay": 0.1}
        runs.append((f"loss {loss:g}, delay 0.1 s", raw))
    rows = []
    for label, raw in runs:
        rows.append(one_run(label, raw))
        r = rows[-1]
        print(f"{label:38s} max|e1| after t_f {r['max_error_after_tf']:.3e}  broadcasts/AUH "
              f"{min(r['broadcasts_per_auh'])}-{max(r['broadcasts_per_auh'])}  values sent {r['values_sent']:>9d}  "
              f"lost {r['lost']:>6d}  consensus W_hat {r['consensus_W_hat_max_tf_tb']:.3g}  W_bar {r['consensus_W_bar']:.3g}",
              flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    from orchestrator.master.slave import run_then_exit  # D51: no C-library teardown at exit

    run_then_exit(main)
