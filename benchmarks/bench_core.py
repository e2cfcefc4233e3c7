"""Cost of the core maths per call: PlantModel.step and FormationController.step (issue 12).

    python benchmarks/bench_core.py [--rounds 200] [--batch 20] [--json]

Each round times a batch of calls of the current implementation and of the frozen previous
formulation (tests/reference_core.py), interleaved, so machine load hits both alike; the
medians over the rounds are reported with the ratio new / previous and against the targets
(plant RK4 step <= 30 us, one sub-step; controller step <= 35 us at q = 200). On a loaded
machine the absolute numbers are noisy; the ratio is the robust figure, and
``normalised_us`` scales it to the issue's baseline (70 us and 58 us, measured on an idle
machine before the work).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from reference_core import ReferenceController, ReferencePlantStep  # noqa: E402

from auh_formation.controller import ControllerParameters, FormationController  # noqa: E402
from auh_formation.plant import PlantModel  # noqa: E402
from auh_formation.trajectories import paper_orbit  # noqa: E402
from auh_formation.vehicles import vehicle  # noqa: E402

#: target (us) and the issue's baseline before the work (us, idle machine)
TARGETS = {"plant_step": (30.0, 70.0), "controller_step": (35.0, 58.0)}


def plant_calls():
    """``(new, previous)`` zero-argument calls of one RK4 step (one sub-step) at a realistic state."""
    x = np.array([20.0, -29.0, 0.1, 0.01, 0.02, 0.3, 0.5, 0.2, 0.01, 0.01, 0.02, 0.1])
    tau = np.array([120.0, -40.0, 15.0, 2.0, -3.0, 6.0])
    new, old = PlantModel(vehicle()), ReferencePlantStep(vehicle())
    return (lambda: new.step(3.0, x, tau, 0.01)), (lambda: old.step(3.0, x, tau, 0.01))


def closed_loop_inputs(steps: int, h: float = 0.01) -> list[tuple]:
    """``(t, eta, eta_d, eta_d_dot)`` of the paper's first AUH in closed loop with the plant, from t = 0."""
    leader, plant = paper_orbit(), PlantModel(vehicle())
    ctrl = FormationController(ControllerParameters(eta_star=np.array([0, 5.0, 0, 0, 0, 0])))
    x = np.r_[20.0, -29.0, 0, 0, 0, 0, np.zeros(6)]
    eta_d, eta_d_dot, _ = leader(0.0)
    ctrl.initialize(0.0, x[:6], eta_d, eta_d_dot)
    out = []
    for k in range(steps):
        t = k * h
        eta_d, eta_d_dot, _ = leader(t)
        out.append((t, x[:6].copy(), eta_d, eta_d_dot))
        x = plant.step(t, x, ctrl.step(t, h, x[:6], eta_d, eta_d_dot), h)
    return out


def controller_calls(steps: int):
    """``(new, previous)`` controller steps at q = 200 (paper defaults, degree 2) replaying a closed loop.

    Both replay the same recorded inputs in order from t = 0 (the funnel is active until
    t_f = 20 s, the learning window from t_a = 20 s), as a master would feed them.
    """
    inputs = closed_loop_inputs(steps)
    nbr = np.zeros((6, 200))
    calls = []
    for cls in (FormationController, ReferenceController):
        core = cls(ControllerParameters(eta_star=np.array([0, 5.0, 0, 0, 0, 0])))
        core.initialize(0.0, inputs[0][1], inputs[0][2], inputs[0][3])
        clock = iter(inputs)

        def step(core=core, clock=clock):
            t, y, eta_d, eta_d_dot = next(clock)
            core.step(t, 0.01, y, eta_d, eta_d_dot, nbr, 2.0)

        calls.append(step)
    return tuple(calls)


def per_call(fn, batch: int) -> float:
    t0 = time.perf_counter()
    for _ in range(batch):
        fn()
    return (time.perf_counter() - t0) / batch


def measure(new, old, rounds: int, batch: int) -> dict:
    for _ in range(batch):  # warm up (the controller replays these steps first)
        new(), old()
    samples = {"new": [], "previous": []}
    for _ in range(rounds):
        samples["new"].append(per_call(new, batch))
        samples["previous"].append(per_call(old, batch))
    med = {k: statistics.median(v) * 1e6 for k, v in samples.items()}
    ratios = [n / o for n, o in zip(samples["new"], samples["previous"])]
    return {"new_us": med["new"], "previous_us": med["previous"], "ratio": statistics.median(ratios),
            "p10_new_us": sorted(samples["new"])[rounds // 10] * 1e6}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=200, help="interleaved rounds (medians over them)")
    parser.add_argument("--batch", type=int, default=20, help="calls per timed batch")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    if args.rounds < 1 or args.batch < 1:
        parser.error("--rounds and --batch must be >= 1")
    results = {}
    steps = (args.rounds + 1) * args.batch
    for name, calls in (("plant_step", plant_calls()), ("controller_step", controller_calls(steps))):
        r = measure(*calls, args.rounds, args.batch)
        target, baseline = TARGETS[name]
        r.update(target_us=target, baseline_us=baseline, normalised_us=r["ratio"] * baseline,
                 new_over_target=r["new_us"] / target)
        results[name] = r
    if args.json:
        print(json.dumps(results, indent=1))
        return
    print(f"medians of {args.rounds} interleaved rounds of {args.batch} calls (new vs frozen previous formulation); "
          f"controller: a closed loop from t = 0 to {(args.rounds + 1) * args.batch * 0.01:.1f} s")
    for name, r in results.items():
        print(f"{name:16s} new {r['new_us']:7.1f} us  previous {r['previous_us']:7.1f} us  ratio {r['ratio']:.3f}  "
              f"-> {r['normalised_us']:.1f} us on the {r['baseline_us']:.0f}-us baseline (target <= {r['target_us']:.0f}); "
              f"new / target {r['new_over_target']:.2f}")


if __name__ == "__main__":
    from orchestrator.master.slave import run_then_exit  # D51: no C-library teardown at exit

    run_then_exit(main)
