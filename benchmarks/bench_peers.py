"""Our master against libcosim on the same OSP export: wall time per macro step.

    python benchmarks/bench_peers.py [--repeat 3] [--stop-time 30] [--json]

Systems: ``one_pair`` (the leader and one AUH, Jacobi at 0.005 s) and the paper formation
(4 AUHs, 4 ``VectorSum`` functions of 1,200 values, Jacobi at 0.005 s). Each is exported with
``auh-formation export --format osp`` and run (a) by our master from the OSP file
(``orchestrator.runner.run_system``, recording every output but the weight groups), (b) by our
master from the scenario (``run_scenario``: the formation's recorder and monitor), and (c) by
libcosim (``libcosimpy``, no observer). Times are the stepping loop only (libcosim: its
``step`` call), medians of ``--repeat``; the ratio is ours / libcosim.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_args import completed, count, seconds, valid_scenarios  # noqa: E402
from orchestrator.formation.scenario import load_scenario, with_overrides  # noqa: E402
from orchestrator.outputs.export import export_scenario  # noqa: E402
from orchestrator.runner import run_scenario, run_system  # noqa: E402

SYSTEMS = {
    "one_pair": ("one_pair", {}),
    "formation": ("paper_lozenge", {"simulation.step_size": 0.005, "simulation.exchange_period": 0.005,
                                    "simulation.algorithm": "jacobi", "simulation.output_interval": 0.05}),
}


def libcosim_seconds(osp: Path, steps: int) -> float:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_osp_config_file(str(osp))
    wall0 = time.perf_counter()
    if not execution.step(steps):
        raise RuntimeError("libcosim stopped with an error")
    return time.perf_counter() - wall0


def system_scenario(name: str, stop: float):
    """The scenario of system ``name`` (:data:`SYSTEMS`) run for ``stop`` s."""
    scenario_name, changes = SYSTEMS[name]
    return with_overrides(load_scenario(ROOT / "scenarios" / f"{scenario_name}.toml"), {**changes, "simulation.stop_time": stop})


def measure(name: str, stop: float, repeat: int, work: Path) -> dict:
    scenario = system_scenario(name, stop)
    osp = work / name / "osp"
    export_scenario(scenario, "osp", osp)
    steps = scenario.steps
    ours_osp, ours_scenario, libcosim = [], [], []
    for r in range(repeat):
        result = completed(run_system(osp, work / name / f"osp-{r}", algorithm="jacobi",
                                      output_interval=scenario.output_interval), f"{name} from the OSP file")
        ours_osp.append(result.summary["wall_time"])
        result = completed(run_scenario(scenario, work / name / f"scenario-{r}"), f"{name} from the scenario")
        ours_scenario.append(result.summary["wall_time"])
        libcosim.append(libcosim_seconds(osp, steps))
    us = {k: 1e6 * statistics.median(v) / steps for k, v in
          (("ours_osp", ours_osp), ("ours_scenario", ours_scenario), ("libcosim", libcosim))}
    return {"steps": steps, "us_per_step": us, "ratio_ours_osp_over_libcosim": us["ours_osp"] / us["libcosim"],
            "ratio_ours_scenario_over_libcosim": us["ours_scenario"] / us["libcosim"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=count(), default=3, help="interleaved repeats; medians reported (default 3)")
    parser.add_argument("--stop-time", type=seconds, default=30.0, help="simulated s of one_pair (default 30)")
    parser.add_argument("--formation-stop-time", type=seconds, default=2.0,
                        help="simulated s of the formation (default 2)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args()
    valid_scenarios(parser, lambda: [system_scenario("one_pair", args.stop_time),
                                     system_scenario("formation", args.formation_stop_time)])
    with tempfile.TemporaryDirectory(prefix="auh_peers_") as tmp:
        results = {"one_pair": measure("one_pair", args.stop_time, args.repeat, Path(tmp)),
                   "formation": measure("formation", args.formation_stop_time, args.repeat, Path(tmp))}
    if args.json:
        print(json.dumps(results, indent=2))
        return
    print(f"medians of {args.repeat}, us per macro step (stepping loop only)")
    print(f"{'system':10s} {'steps':>6s} {'ours (OSP)':>11s} {'ours (scenario)':>16s} {'libcosim':>9s} {'ours/libcosim':>14s}")
    for name, r in results.items():
        u = r["us_per_step"]
        print(f"{name:10s} {r['steps']:6d} {u['ours_osp']:11.0f} {u['ours_scenario']:16.0f} {u['libcosim']:9.0f} "
              f"{r['ratio_ours_osp_over_libcosim']:8.2f} / {r['ratio_ours_scenario_over_libcosim']:.2f}")


if __name__ == "__main__":
    from orchestrator.master.slave import run_then_exit  # D51: no C-library teardown at exit

    run_then_exit(main)
