"""Cost of the 1,200-value weight exchange and of one controller step, FMU vs core.

    python benchmarks/bench_weight_ports.py [--repeat 2000]

Prints medians (and 10th-90th percentiles) of:
* fmpy ``getReal``/``setReal`` and raw ``fmi2GetReal``/``fmi2SetReal`` of ``W_hat``/``W_sum``
  (6 x 200 = 1,200 values) on the controller FMU, with the slave's bulk override, and on a
  variant built without it (pythonfmu's per-variable default), for the ratio;
* ``fmi2DoStep`` of the controller FMU and ``FormationController.step`` called directly;
* the per-step weight exchange of one controller both ways: the Real ports (raw
  ``fmi2GetReal`` of ``W_hat`` + raw ``fmi2SetReal`` of ``W_sum``, as the orchestrator does) and
  the pointer path (``W_hat.base.*``/``W_sum.base.*``, ASAM OSMP's binary variable, through
  ``orchestrator.master.slave.BinaryBlock``: one ``fmi2GetInteger`` of 3 values and an in-place copy
  into the master's buffer), with the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_args import count, stop  # noqa: E402
from orchestrator.tooling.build import FMUS, FmuSpec, build_all, build_fmu  # noqa: E402
from orchestrator.master.slave import BinaryBlock, Slave, unpack  # noqa: E402


def timed(fn, repeat):
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    samples.sort()
    return statistics.median(samples), samples[len(samples) // 10], samples[(9 * len(samples)) // 10]


def fmt(label, stats):
    med, lo, hi = stats
    return f"{label:58s} {med * 1e6:9.1f} us   (p10 {lo * 1e6:7.1f}, p90 {hi * 1e6:7.1f})"


def controller_slave(fmu: Path) -> Slave:
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    slave = Slave("bench", md, unpack(fmu))
    slave.instantiate()
    slave.setup(0.0)
    slave.set_parameters({"eta_star[2]": 5.0}, 0.0)
    slave.enter_initialization(0.0)
    slave.block([f"eta[{i}]" for i in range(1, 7)]).set(0.0, np.array([20.0, -29.0, 0, 0, 0, 0]))
    slave.block([f"eta_d[{i}]" for i in range(1, 7)]).set(0.0, np.array([20.0, -30.0, 0, 0, 0, 0]))
    slave.exit_initialization(0.0)
    return slave


def exchange_both_ways(slave: Slave, names_out, names_in, repeat: int) -> dict:
    """Per-step cost of reading W_hat and writing W_sum: Real ports vs the pointer path.

    ``slave.version`` is bumped before each read, as a doStep does, so neither path serves a
    cached value; the values handed over are a fresh neighbour sum each time.
    """
    out, inp = slave.block(names_out), slave.block(names_in)
    w_hat, w_sum = BinaryBlock(slave, "W_hat", len(names_out)), BinaryBlock(slave, "W_sum", len(names_in))
    values = np.linspace(-1e-3, 1e-3, len(names_in))

    def real():
        slave.version += 1
        W = out.get(0.0)
        inp.set(0.0, values + W)  # the master's sum would combine neighbours' W

    def pointer():
        slave.version += 1
        W = w_hat.get(0.0)
        np.add(values, W, out=w_sum.values)  # in place: the FMU reads it at its next doStep

    stats = {"Real ports (raw get + set)": timed(real, repeat)}
    w_sum.attach(0.0)
    stats["pointer (BinaryBlock get + in-place set)"] = timed(pointer, repeat)
    w_sum.detach(0.0)
    return stats


def plain_variant(tmp: Path) -> Path:
    """The controller FMU without its bulk get/set override (pythonfmu's default path)."""
    spec = FMUS["formation_controller"]
    source = (spec.folder / spec.script).read_text()
    stripped = source.replace(
        "class FormationController(PortSlave):\n",
        "from pythonfmu import Fmi2Slave\n\n\nclass FormationController(PortSlave):\n"
        "    get_real = Fmi2Slave.get_real  # pythonfmu's per-variable default, for the ratio\n"
        "    set_real = Fmi2Slave.set_real\n",
    )
    if stripped == source:
        stop(f"{spec.script} no longer declares 'class FormationController(PortSlave):'; cannot restore "
             "pythonfmu's default get/set")
    folder = tmp / "formation_controller"
    folder.mkdir()
    script = "formation_controller_plain_fmu.py"  # a unique module name: both load in this process
    (folder / script).write_text(stripped)
    plain = FmuSpec("formation_controller", script, spec.options)
    import orchestrator.tooling.build as b

    saved = b.FMU_SOURCES
    b.FMU_SOURCES = tmp
    try:
        return build_fmu(plain, tmp / "plain_controller.fmu")
    finally:
        b.FMU_SOURCES = saved


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=count(), default=2000, help="timed calls; medians reported (default 2000)")
    args = parser.parse_args()
    fmus = build_all(log=lambda *a: None)
    names_out = [f"W_hat[{j},{k}]" for j in range(1, 7) for k in range(1, 201)]
    names_in = [f"W_sum[{j},{k}]" for j in range(1, 7) for k in range(1, 201)]
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        variants = {"override": fmus["formation_controller"], "pythonfmu default": plain_variant(Path(tmp))}
        for label, path in variants.items():
            slave = controller_slave(path)
            out, inp = slave.block(names_out), slave.block(names_in)
            vr_out = [slave.reference(n) for n in names_out]
            vr_in = [slave.reference(n) for n in names_in]
            values = list(np.linspace(-1e-3, 1e-3, 1200))
            repeat = args.repeat if label == "override" else max(args.repeat // 10, 50)
            results[label] = {
                "fmpy getReal": timed(lambda: slave.fmu.getReal(vr_out), repeat),
                "fmpy setReal": timed(lambda: slave.fmu.setReal(vr_in, values), repeat),
                "raw fmi2GetReal": timed(lambda: (setattr(out, "version", -1), out.get(0.0)), repeat),
                "raw fmi2SetReal": timed(lambda: inp.set(0.0), repeat),
            }
            if label == "override":
                k = [0]

                def step():
                    slave.do_step(k[0] * 0.01, 0.01)
                    k[0] += 1

                results[label]["fmi2DoStep (controller FMU)"] = timed(step, args.repeat)
                exchange = exchange_both_ways(slave, names_out, names_in, args.repeat)
            slave.close()
    from auh_formation.controller import ControllerParameters, FormationController
    from auh_formation.trajectories import paper_orbit

    core = FormationController(ControllerParameters(eta_star=np.array([0, 5.0, 0, 0, 0, 0])))
    eta_d, eta_d_dot, _ = paper_orbit()(0.0)
    y = np.array([20.0, -29.0, 0, 0, 0, 0])
    core.initialize(0.0, y, eta_d, eta_d_dot)
    nbr = np.zeros((6, 200))
    k = [0]

    def core_step():
        core.step(k[0] * 0.01, 0.01, y, eta_d, eta_d_dot, nbr, 2.0)
        k[0] += 1

    core_stats = timed(core_step, args.repeat)
    print("1,200-value weight ports of formation_controller.fmu (q = 200), median of", args.repeat)
    for label, table in results.items():
        print(f"[{label}]")
        for name, stats in table.items():
            print(fmt("  " + name, stats))
    print(fmt("FormationController.step (core, no FMI)", core_stats))
    print()
    for name in ("raw fmi2GetReal", "raw fmi2SetReal", "fmpy getReal", "fmpy setReal"):
        ratio = results["pythonfmu default"][name][0] / results["override"][name][0]
        print(f"{name:16s}: override {results['override'][name][0] * 1e3:.3f} ms vs pythonfmu default "
              f"{results['pythonfmu default'][name][0] * 1e3:.3f} ms ({ratio:.1f}x faster); target <= 0.2 ms")
    print("(fmpy's getReal/setReal convert Python lists to ctypes arrays on every call; the orchestrator uses the raw path)")
    print(f"controller step: core {core_stats[0] * 1e6:.0f} us (target <= 100 us); FMU doStep "
          f"{results['override']['fmi2DoStep (controller FMU)'][0] * 1e6:.0f} us")
    print()
    print("per-step weight exchange of one controller (read W_hat, write W_sum), median of", args.repeat)
    for name, stats in exchange.items():
        print(fmt("  " + name, stats))
    (real_med, *_), (pointer_med, *_) = exchange.values()
    print(f"pointer path {pointer_med * 1e6:.1f} us vs Real ports {real_med * 1e6:.1f} us: "
          f"{real_med / pointer_med:.1f}x faster")


if __name__ == "__main__":
    from orchestrator.master.slave import run_then_exit  # D51: no C-library teardown at exit

    run_then_exit(main)
