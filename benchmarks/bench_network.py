"""Cost of the network features (issue 11), per call, on the paper's sizes (4 AUHs, 6 x 200 weights).

    python benchmarks/bench_network.py [--repeat 7] [--calls 2000]

* the event-trigger check a controller runs at the end of each step (two Frobenius norms);
* one weight exchange: the master's ``A @ W``, the ideal :class:`~orchestrator.formation.network.Channel`,
  and a lossy, delayed one (30 % loss, 10 exchange periods) with every AUH broadcasting.

Prints the median over ``--repeat`` batches of ``--calls`` calls, in microseconds, and the
ratios to ``A @ W``. On a shared machine the numbers are noisy: read the medians and ratios.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_args import count  # noqa: E402
from auh_formation.broadcast import TriggerParameters, broadcast_due  # noqa: E402
from orchestrator.formation.network import Channel, Link, NetworkSpec  # noqa: E402

A = np.array([[0, 1, 1, 0], [1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 1, 0]], dtype=float)  # the paper's 4-cycle


def per_call_us(fn, calls: int, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        for k in range(calls):
            fn(k)
        times.append((time.perf_counter() - t) / calls * 1e6)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=count(), default=7, help="timed batches; medians reported (default 7)")
    ap.add_argument("--calls", type=count(), default=2000, help="calls per batch (default 2000)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    W = rng.normal(size=(4, 1200))
    W_b = W + 1e-3 * rng.normal(size=(4, 1200))
    params = TriggerParameters(0.0, 0.05, 0.1)
    lossy = NetworkSpec(1, Link(delay=0.1, loss=0.3), {}, ())
    channels = {"ideal": Channel(None, A, 0.01, 0.0, W), "lossy": Channel(lossy, A, 0.01, 0.0, W)}
    rows = {
        "trigger check (one AUH, 6 x 200)": per_call_us(lambda k: broadcast_due(W[0], W_b[0], 1.0, params),
                                                        args.calls, args.repeat),
        "exchange, A @ W (the master today)": per_call_us(lambda k: A @ W, args.calls, args.repeat),
    }
    for name, ch in channels.items():
        offset = [0]

        def exchange(k, ch=ch, offset=offset):
            offset[0] += 1
            ch.exchange(offset[0] * 0.01, W)

        rows[f"exchange, Channel {name}"] = per_call_us(exchange, args.calls, args.repeat)
    base = rows["exchange, A @ W (the master today)"]
    print(f"median of {args.repeat} x {args.calls} calls")
    for name, us in rows.items():
        print(f"{name:40s} {us:9.2f} us   {us / base:7.2f} x A @ W")
    return 0


if __name__ == "__main__":
    from orchestrator.master.slave import run_then_exit  # D51: no C-library teardown at exit

    run_then_exit(main)
