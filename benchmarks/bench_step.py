"""Where a 2-process step goes: time stamps in the master and the worker, part by part.

    python benchmarks/bench_step.py --agents 16 --stop-time 3 [--repeat 3] [--master-agents M] [--json]

Each repeat runs ``bench_scale``'s ring formation of N AUHs once in one process (its mean step,
for reference) and once on 2 processes (the master and one worker) with
:data:`orchestrator.master.parallel.TRACE` set: both processes time-stamp the start and the points
of every step on one clock (``time.perf_counter``, system-wide on Linux), and the master the
arrival of the worker's answer. The parts of step ``k`` (us):

* ``step``: from the master's ring of step ``k`` to its ring of step ``k + 1``;
* ``worker``: the worker's step, from its wake-up to its ring of ``done`` (its agents, its rows of
  the exchange, publishing);
* ``master``: the master's own part, from its ring to its last read ahead (the observers of
  ``t_k``, its agents and the leader, publishing, its reads for the next step); ``observers`` is
  the observers' share of it;
* ``wait``: the master waiting for the answer (completing the observers' work meanwhile, such as
  writing a row of the results, docs/deviations.md D71); ``serial``: from the answer to the next ring (the
  late reads and the exchange's step 1, which both processes wait for);
* ``wake`` and ``answer``: the two rings' latencies (``answer`` from the later end of the two
  processes' parts to the master's taking the answer: it includes the rest of an observer's
  ``complete()`` the master had begun when the worker rang);
* ``m_sims`` and ``w_sims``: inside the master's and the worker's parts, the stepping of their
  simulators (their inputs and doSteps; the master's includes the leader, the worker's its wait for
  the master's rows of the exchange, D70, which has rung by then in a normal step).

Medians over the steps (step 0 and the last left out), for all steps and by kind: the step before
an output row (both processes read their record buffers), the row (the master's recorder and
communication monitor) and the others; then the mean step. And what an agent's step costs in each
process over the other steps (``agent_step_us``): the worker's part over its agents, and the master's
part less its observers (its agents, the leader, publishing and its reads) over its agents. The two
differ when one vCPU runs slower than the other, which a share (``--master-agents``, by default the
formation's own, ``simulation.master_agents``) can only follow a whole agent at a time. ``--json`` prints
``{"runs": [{"agents": N, "master_agents": M, "one_process_step_us": .., "two_process_step_mean_us": ..,
"parts_us": {part: median}, "by_kind_us": {kind: {part: median}}, "agent_step_us": {"worker": ..,
"master": ..}, "balanced_master_agents": .., "leader_step_us": .., "master_work_agent_steps": ..,
"master_work_model": .., "rings": {"late_steps": .., "latency_ms": ..}, "stalls": {"steps": ..,
"excess_ms": ..}, "one_process_agent_stepping_us": .., "agent_stepping_us": {"master": .., "worker": ..},
"agent_slowdown": {"master": .., "worker": ..}}, ...]}`` (``rings`` and ``stalls``: :func:`summarize`): the
share that the run's normal steps would balance best (:func:`balanced_share`; a VM whose vCPUs change
speed gives another one next run), the leader's doStep (timed in the master, :func:`timed_steps`), the
master's own work less the worker's in agent steps, each process's counted in its own agents' steps so
that the vCPUs' speeds cancel (:func:`master_work`), against what
:data:`~orchestrator.formation.structure.MASTER_WORK` gives; and what stepping an agent's simulators
costs in one process (:func:`timed_stepping`, less the leader's doSteps, over N) and in each of the two
(:func:`agent_stepping`), with their ratio (``agent_slowdown``): what moves the run's ratio to one
process besides the co-simulation, the VM's drift between the two runs and what two vCPUs computing at
once cost each other, which no share can recover (0.71-1.51 in three runs of one minute, 2026-12-22).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_args import count, seconds  # noqa: E402
from bench_patch import patched  # noqa: E402
from bench_scale import ring_scenario, stepping_time  # noqa: E402
from orchestrator.formation.structure import master_share, master_work as master_work_model  # noqa: E402
from orchestrator.master import algorithm, parallel  # noqa: E402
from orchestrator.master.slave import Slave  # noqa: E402

START, ANSWERED = -1, -2  # the trace's pseudo-points (parallel.TRACE)
#: the master's points (parallel.MASTER_POINTS) that bound its parts: after the ring and its rows of the
#: exchange, after the observers, after its last read ahead; the worker's last point (after publishing)
RUNG, OBSERVED, READ_AHEAD, PUBLISHED = 0, 1, parallel.MASTER_POINTS - 1, parallel.WORKER_POINTS - 1
#: the points around each process's stepping of its simulators (``step_simulators``: their inputs and doSteps)
MASTER_STEPS, WORKER_STEPS = (3, 4), (2, 3)
PARTS = ("step", "worker", "master", "observers", "wait", "serial", "wake", "answer", "m_sims", "w_sims")
LEADER = "leader"  # the simulator the master steps besides its agents (timed apart, master_work)
#: s: a ring answered later than this was blocked for in the kernel, not polled for (D53)
LATE_RING = 1e-4


def step_parts(master: list, worker: list) -> dict[int, dict[str, float]]:
    """The parts (s) of each step both traces cover completely, ``{k: {part: seconds}}`` (see the module
    docstring); ``master`` and ``worker`` are ``[(k, point, t), ...]`` as :data:`parallel.TRACE` writes them."""
    m = {(k, point): t for k, point, t in master}
    w = {(k, point): t for k, point, t in worker}
    parts = {}
    for k in sorted({k for k, _ in m}):
        keys_m = [(k, START), (k, RUNG), (k, OBSERVED), (k, READ_AHEAD), (k, ANSWERED), (k + 1, START),
                  (k, MASTER_STEPS[0]), (k, MASTER_STEPS[1])]
        keys_w = [(k, START), (k, WORKER_STEPS[0]), (k, WORKER_STEPS[1]), (k, PUBLISHED)]
        if not all(key in m for key in keys_m) or not all(key in w for key in keys_w):
            continue
        parts[k] = {
            "step": m[k + 1, START] - m[k, START],
            "worker": w[k, PUBLISHED] - w[k, START],
            "master": m[k, READ_AHEAD] - m[k, START],
            "observers": m[k, OBSERVED] - m[k, RUNG],
            "wait": m[k, ANSWERED] - m[k, READ_AHEAD],
            "serial": m[k + 1, START] - m[k, ANSWERED],
            "wake": w[k, START] - m[k, START],
            "answer": m[k, ANSWERED] - max(w[k, PUBLISHED], m[k, READ_AHEAD]),
            "m_sims": m[k, MASTER_STEPS[1]] - m[k, MASTER_STEPS[0]],
            "w_sims": w[k, WORKER_STEPS[1]] - w[k, WORKER_STEPS[0]],
        }
    return parts


def kind_of(k: int, every: int) -> str:
    """``before a row``, ``row`` or ``other`` for step ``k`` with an output row every ``every`` steps."""
    if every > 1 and k % every == every - 1:
        return "before a row"
    return "row" if k % every == 0 else "other"


def summarize(parts: dict[int, dict[str, float]], every: int, last: int) -> dict:
    """Medians (us) of each part over steps 1 .. ``last - 1``, for all of them and by :func:`kind_of`,
    the mean step (us), and what made steps late: ``rings`` (the steps with a ring answered more than
    :data:`LATE_RING` late, and both rings' latencies summed over the steps, ms) and ``stalls`` (the
    steps longer than twice the median step, and their time beyond the median, ms)."""
    steps = {k: p for k, p in parts.items() if 0 < k < last}
    if not steps:
        raise SystemExit("bench_step: the traces cover no whole step (is the run too short?)")

    def medians(ks):
        return {part: 1e6 * statistics.median(steps[k][part] for k in ks) for part in PARTS}

    kinds: dict[str, list[int]] = {}
    for k in steps:
        kinds.setdefault(kind_of(k, every), []).append(k)
    median_step = statistics.median(p["step"] for p in steps.values())
    stalled = [p["step"] - median_step for p in steps.values() if p["step"] > 2 * median_step]
    return {"parts_us": medians(list(steps)), "by_kind_us": {kind: medians(ks) for kind, ks in sorted(kinds.items())},
            "two_process_step_mean_us": 1e6 * statistics.mean(p["step"] for p in steps.values()),
            "rings": {"late_steps": sum(max(p["wake"], p["answer"]) > LATE_RING for p in steps.values()),
                      "latency_ms": 1e3 * sum(p["wake"] + p["answer"] for p in steps.values())},
            "stalls": {"steps": len(stalled), "excess_ms": 1e3 * sum(stalled)}}


def _other_steps(parts: dict[int, dict[str, float]], every: int, last: int) -> list[dict[str, float]]:
    """The parts of steps 1 .. ``last - 1`` of :func:`kind_of` ``other``."""
    steps = [p for k, p in parts.items() if 0 < k < last and kind_of(k, every) == "other"]
    if not steps:
        raise SystemExit("bench_step: the traces cover no step without an output row (is the run too short?)")
    return steps


def agent_step_costs(parts: dict[int, dict[str, float]], every: int, last: int, agents: int,
                     master_agents: int) -> dict[str, float]:
    """What an agent's step costs (us) in each process, over the steps 1 .. ``last - 1`` of
    :func:`kind_of` ``other``: the median worker part over the worker's ``agents - master_agents``
    agents, and the median of the master's part less its observers over its ``master_agents``."""
    steps = _other_steps(parts, every, last)
    return {"worker": 1e6 * statistics.median(p["worker"] for p in steps) / (agents - master_agents),
            "master": 1e6 * statistics.median(p["master"] - p["observers"] for p in steps) / master_agents}


def master_work(parts: dict[int, dict[str, float]], every: int, last: int, agents: int, master_agents: int,
                leader: float) -> float:
    """The master's own work in a step less the worker's, in agent steps: ``e`` of
    :data:`~orchestrator.formation.structure.MASTER_WORK`, the share balancing ``m + e = N - m``.

    Over the steps 1 .. ``last - 1`` of :func:`kind_of` ``other`` (medians): an agent's step costs
    ``c_w = w_sims / (N - m)`` in the worker and ``c_m = (m_sims - leader) / m`` in the master (their
    simulators' inputs and doSteps, the master's less its ``leader`` doStep, s). Each process's work
    besides its agents, ``master - m c_m`` and ``worker - (N - m) c_w`` (the leader and the observers;
    the worker's rows of the exchange and its publishing), is counted in its own agents' steps, so
    the two vCPUs' speeds cancel: ``e = master / c_m - worker / c_w + N - 2 m``.
    """
    steps = _other_steps(parts, every, last)
    c_m, c_w = agent_stepping(parts, every, last, agents, master_agents, leader)
    return (statistics.median(p["master"] for p in steps) / c_m - statistics.median(p["worker"] for p in steps) / c_w
            + agents - 2 * master_agents)


def agent_stepping(parts: dict[int, dict[str, float]], every: int, last: int, agents: int, master_agents: int,
                   leader: float) -> tuple[float, float]:
    """``(c_m, c_w)``: what stepping an agent's simulators (their inputs and doSteps) costs (s) in the master and
    in the worker, over the steps of :func:`kind_of` ``other``: ``(median m_sims - leader) / m`` and ``median
    w_sims / (N - m)`` (:func:`master_work`)."""
    steps = _other_steps(parts, every, last)
    c_w = statistics.median(p["w_sims"] for p in steps) / (agents - master_agents)
    c_m = (statistics.median(p["m_sims"] for p in steps) - leader) / master_agents
    if not (c_w > 0 and c_m > 0):
        raise SystemExit(f"bench_step: an agent's step came out at {1e6 * c_m:.1f} us in the master and {1e6 * c_w:.1f} us "
                         "in the worker (the leader's doStep outweighs the master's agents?); give each process more agents")
    return c_m, c_w


@contextmanager
def timed_calls(owner, attribute: str, select=None):
    """The durations (s) of the calls of ``owner.attribute`` in this process while inside (a list that fills,
    a call each), of those whose arguments ``select(*args)`` accepts when given (:func:`patched`)."""
    durations = []

    def make(original):
        def wrapper(*args):
            if select is not None and not select(*args):
                return original(*args)
            start = time.perf_counter()
            original(*args)
            durations.append(time.perf_counter() - start)
        return wrapper

    with patched(owner, attribute, make):
        yield durations


def timed_stepping():
    """:func:`timed_calls` of each stepping of the simulators (``algorithm.step_simulators``, their inputs and
    doSteps)."""
    return timed_calls(algorithm, "step_simulators")


def timed_steps(name: str):
    """:func:`timed_calls` of the doSteps of simulator ``name``: :class:`~orchestrator.master.slave.Slave.do_step`
    wrapped, which adds a call and a comparison (under 1 us) to every doStep of this process, and a timing
    to that name's only."""
    return timed_calls(Slave, "do_step", lambda slave, t, h: slave.name == name)


def balanced_share(worker: float, master: float, costs: dict[str, float], agents: int, master_agents: int) -> int:
    """The master's share of ``agents`` that a run's normal steps would balance best: moving ``d`` agents
    to the master makes its part ``master + d costs["master"]`` and the worker's ``worker - d
    costs["worker"]`` (us, :func:`agent_step_costs`), and a step waits for the longer one; from 1 to
    ``agents - 1``, the run's own share when no other is shorter."""
    def step(share):
        d = share - master_agents
        return max(master + d * costs["master"], worker - d * costs["worker"])

    return min(range(1, agents), key=lambda share: (step(share), share != master_agents))


def measure(agents: int, stop_time: float, master_agents: int | None = None) -> dict:
    """One run in one process and one traced run on 2 processes (the master stepping ``master_agents``
    agents, None: the formation's share); the 2-process step's parts."""
    with timed_stepping() as stepping, timed_steps(LEADER) as leader_alone:
        one_wall, steps, _ = stepping_time(agents, 1, stop_time)
    # an agent's stepping in one process, as agent_stepping counts it in each of two
    alone = (statistics.median(stepping) - statistics.median(leader_alone)) / agents
    with tempfile.TemporaryDirectory(prefix="auh_bench_step_") as traces, timed_steps(LEADER) as leader:
        parallel.TRACE = traces
        try:
            stepping_time(agents, 2, stop_time, master_agents)
        finally:
            parallel.TRACE = None
        master, worker = (json.loads(Path(traces, f"trace-{me}.json").read_text()) for me in (0, 1))
    every = ring_scenario(agents, stop_time).output_every
    share = master_share(agents, 2) if master_agents is None else master_agents
    parts = step_parts(master, worker)
    summary = summarize(parts, every, steps - 1)
    costs = agent_step_costs(parts, every, steps - 1, agents, share)
    other = summary["by_kind_us"]["other"]
    leader_step = statistics.median(leader)
    c_m, c_w = agent_stepping(parts, every, steps - 1, agents, share, leader_step)
    return {"agents": agents, "master_agents": share, "steps": steps, "one_process_step_us": 1e6 * one_wall / steps,
            **summary, "agent_step_us": costs,
            "balanced_master_agents": balanced_share(other["worker"], other["master"], costs, agents, share),
            "leader_step_us": 1e6 * leader_step,
            "master_work_agent_steps": master_work(parts, every, steps - 1, agents, share, leader_step),
            "master_work_model": master_work_model(agents), "one_process_agent_stepping_us": 1e6 * alone,
            "agent_stepping_us": {"master": 1e6 * c_m, "worker": 1e6 * c_w},
            "agent_slowdown": {"master": c_m / alone, "worker": c_w / alone}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", type=count(2), default=16, help="formation size N, at least 2 (default 16)")
    parser.add_argument("--stop-time", type=seconds, default=3.0, metavar="T", help="simulated s per run (default 3)")
    parser.add_argument("--repeat", type=count(), default=3, help="pairs of runs (default 3)")
    parser.add_argument("--master-agents", type=int, default=None, metavar="M",
                        help="agents the master steps itself (default: the formation's share, "
                             "simulation.master_agents)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    args = parser.parse_args(argv)
    if args.master_agents is not None and not 1 <= args.master_agents <= args.agents - 1:
        raise SystemExit(f"bench_step: --master-agents must be from 1 to {args.agents - 1} (the agents less one for "
                         f"the worker), got {args.master_agents}")
    runs = []
    for _ in range(args.repeat):
        run = measure(args.agents, args.stop_time, args.master_agents)
        runs.append(run)
        if not args.json:
            print(f"N = {run['agents']}, {run['steps']} steps: one process {run['one_process_step_us']:.0f} us a "
                  f"step (mean); two processes {run['two_process_step_mean_us']:.0f} us (mean), medians in us:")
            print(f"  {'kind':14s}" + "".join(f"{part:>10s}" for part in PARTS))
            for kind, parts in [("all", run["parts_us"]), *run["by_kind_us"].items()]:
                print(f"  {kind:14s}" + "".join(f"{parts[part]:10.0f}" for part in PARTS))
            cost, m = run["agent_step_us"], run["master_agents"]
            print(f"  an agent's step (other steps): {cost['worker']:.0f} us in the worker ({run['agents'] - m} "
                  f"agents), {cost['master']:.0f} us in the master ({m} agents, the leader and its reads included)")
            print(f"  this run's normal steps balance best with the master stepping {run['balanced_master_agents']} "
                  f"agents (--master-agents, simulation.master_agents)")
            rings, stalls = run["rings"], run["stalls"]
            print(f"  rings: {rings['late_steps']} steps with one answered over {1e3 * LATE_RING:.1f} ms late, "
                  f"{rings['latency_ms']:.1f} ms of latency in all; stalls: {stalls['steps']} steps over twice the "
                  f"median, {stalls['excess_ms']:.1f} ms beyond it")
            slow = run["agent_slowdown"]
            print(f"  an agent's stepping (its inputs and doSteps): {run['one_process_agent_stepping_us']:.0f} us in one "
                  f"process; with two, {slow['master']:.2f}x that in the master and {slow['worker']:.2f}x in the worker "
                  "(the VM's drift between the two runs and what two vCPUs computing at once cost each other)")
            print(f"  the master's own work less the worker's: {run['master_work_agent_steps']:.2f} agent steps, each "
                  f"process's in its own (the leader's doStep {run['leader_step_us']:.0f} us); MASTER_WORK gives "
                  f"{run['master_work_model']:.2f}")
    if args.json:
        print(json.dumps({"runs": runs}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
