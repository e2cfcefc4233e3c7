"""Parallel stepping (orchestrator.master.parallel): the same bytes as one process, failures, shutdown.

The reference of every comparison is the one-process Execution (itself equal to the direct
run bit for bit, tests/test_direct.py); the scenarios are the benchmark's ring formations
made from the paper's settings, with the weight exchange on.
"""

import copy
import json
import multiprocessing
import os
import sys
from pathlib import Path

import pytest
import tomlw
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal

from conftest import ROOT
from orchestrator.cli import main
from orchestrator.formation.scenario import ScenarioError, parse_scenario
from auh_formation.controller import MODE_ADAPTIVE
from orchestrator.formation.structure import MASTER_WORK, master_share
from orchestrator.master.algorithm import _FunctionInput, _FunctionOutput
from orchestrator.master import parallel
from orchestrator.master.parallel import (MASTER, SPIN_TIMEOUT, Entry, SharedBlock, SharedInteger, _Clock, _SharedTransfers,
                                          assign_owners, check_partition)
from orchestrator.master.slave import BinaryBlock, SimulationError
from orchestrator.master.structure import Connection, Simulator, StructureError, SystemStructure
from orchestrator.runner import execution_of, prepare, run_scenario

sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_scale import ring_scenario  # noqa: E402

pytestmark = pytest.mark.scenario


def ring(agents, workers, algorithm="gauss-seidel", stop_time=0.35, learning=None, **simulation):
    """A ring formation with the paper's settings (``beta_inf`` widened for Jacobi, D7)."""
    raw = ring_scenario(agents, stop_time, workers, algorithm).raw
    raw["simulation"].update(simulation)
    raw["learning"].update(learning or {})
    if algorithm == "jacobi":
        raw["controller"]["parameters"]["beta_inf"] = 0.1
    return parse_scenario(raw, ROOT / "scenarios" / "paper_lozenge.toml")


def assert_no_workers_left(pids=()):
    """No child process of ours is alive (and the given pids are gone)."""
    assert multiprocessing.active_children() == []
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def worker_pids():
    return [p.pid for p in multiprocessing.active_children() if p.name.startswith("cosim-worker-")]


@pytest.mark.parametrize(
    "agents, workers, algorithm, exchange_period, window, master_agents",
    [
        (4, 2, "gauss-seidel", 0.01, None, None),  # the paper's size, even split
        (4, 2, "jacobi", 0.01, None, None),
        (5, 2, "gauss-seidel", 0.01, None, None),  # uneven split: 3 + 2 agents
        (5, 2, "jacobi", 0.01, None, None),
        (5, 3, "gauss-seidel", 0.03, None, None),  # 2 + 2 + 1, exchange every third step
        (5, 2, "jacobi", 0.03, None, None),  # 3 + 2, each process's rows of the exchange every third step (D68)
        # experience from 0.2 s: the broadcast counters stop, the gated exchange skips the weights
        (4, 2, "gauss-seidel", 0.01, [0.1, 0.2], None),
        (6, 3, "gauss-seidel", 0.01, None, 3),  # the scenario's share for the master: 2 + 1 + 3
        (65, 2, "gauss-seidel", 0.01, None, None),  # a big formation (36 + 29): its layout outgrows a pipe (D66)
    ],
)
def test_results_equal_one_process_byte_for_byte(tmp_path, agents, workers, algorithm, exchange_period, window,
                                                master_agents):
    runs = {}
    learning = {"window": window} if window else None
    share = {"master_agents": master_agents} if master_agents else {}
    for k in (1, workers):
        runs[k] = run_scenario(ring(agents, k, algorithm, learning=learning, exchange_period=exchange_period,
                                    **(share if k > 1 else {})), tmp_path / f"w{k}")
        assert runs[k].complete, runs[k].outcome.error
    one, many = runs[1], runs[workers]
    # 0.35 s: output rows at 0, 0.1, 0.2, 0.3 and the last step 0.35, off the grid
    assert_allclose(one.table()["time"], [0.0, 0.1, 0.2, 0.3, 0.35], rtol=0, atol=1e-12)
    assert (tmp_path / "w1" / "results.csv").read_bytes() == (tmp_path / f"w{workers}" / "results.csv").read_bytes()
    assert json.dumps(one.summary["agents"]) == json.dumps(many.summary["agents"])
    if window:
        assert all(a["switch_time"] == pytest.approx(0.2) for a in many.summary["agents"].values())
    assert one.summary["scenario"]["hash"] == many.summary["scenario"]["hash"]  # workers, master_agents: how, not what
    degrees = [sum(row) for row in ring(agents, 1).adjacency]
    assert min(degrees) >= 1  # every controller takes part in the weight exchange
    assert_no_workers_left()


def test_a_lossy_network_with_triggering_equals_one_process_byte_for_byte(tmp_path):
    """The NetworkExchange (seeded losses and delays) fed by event-triggered broadcasts: what the
    master prefetches from its own controllers and what the worker publishes is what one process reads."""
    runs = {}
    for k in (1, 2):
        scenario = ring(5, k)
        raw = copy.deepcopy(scenario.raw)
        raw["network"] = {"seed": 7, "loss": 0.3, "delay": 0.03}
        raw["controller"]["parameters"].update(trigger_rel=0.01, min_interval=0.02)
        runs[k] = run_scenario(parse_scenario(raw, ROOT / "scenarios" / "paper_lozenge.toml"), tmp_path / f"n{k}")
        assert runs[k].complete, runs[k].outcome.error
    for name in ("results.csv", "communication.csv"):
        assert (tmp_path / "n1" / name).read_bytes() == (tmp_path / "n2" / name).read_bytes()
    network = runs[1].summary["network"]
    assert json.dumps(network) == json.dumps(runs[2].summary["network"])
    assert 0 < network["totals"]["lost"] < network["totals"]["broadcasts"] * 2  # the channel did lose some
    assert all(5 <= a["broadcasts"] < 35 for a in network["agents"].values())  # triggered: fewer than every step


@pytest.mark.parametrize("agents, workers, algorithm, exchange_period, network", [
    (16, 2, "gauss-seidel", 0.01, None),  # each process computes its rows of the exchange (D68)
    (5, 2, "jacobi", 0.03, None),
    (5, 3, "gauss-seidel", 0.01, None),  # three processes: the exchange whole in the master
    (5, 2, "gauss-seidel", 0.01, {"seed": 7, "loss": 0.3, "delay": 0.03}),  # the NetworkExchange
])
def test_results_equal_one_process_byte_for_byte_with_a_late_process(tmp_path, monkeypatch, agents, workers,
                                                                    algorithm, exchange_period, network):
    """At each step one process pauses 2 ms at one point where another one may read or write the shared
    memory, in turn over the processes and points (parallel.DELAY): a read that races a write then meets
    the wrong step's values. Checked by hand: with the master's writes to the inputs of a worker's rows of
    the exchange made before that worker answered (the race D68 fixed) the first case fails here, while
    every case of the byte-for-byte test above passes."""
    tables, paused, sleep = [], [], parallel.wallclock.sleep
    monkeypatch.setattr(parallel.wallclock, "sleep", lambda s: (paused.append(s), sleep(s)))
    for k in (1, workers):
        raw = copy.deepcopy(ring(agents, k, algorithm, stop_time=0.3, exchange_period=exchange_period).raw)
        if network:
            raw["network"] = network
        monkeypatch.setattr(parallel, "DELAY", 2e-3 if k > 1 else 0.0)
        result = run_scenario(parse_scenario(raw, ROOT / "scenarios" / "paper_lozenge.toml"), tmp_path / f"w{k}")
        assert result.complete, result.outcome.error
        if k > 1:  # the master paused at every step of its turn (each of its points was reached)
            assert paused.count(2e-3) == len(range(0, result.outcome.steps, workers))
        tables.append(((tmp_path / f"w{k}" / "results.csv").read_bytes(), json.dumps(result.summary["agents"]),
                       (tmp_path / f"w{k}" / "communication.csv").read_bytes()))
    assert tables[0] == tables[1]  # the rows, the tracking errors of every step, the exchange
    assert_no_workers_left()


@pytest.mark.parametrize("processes", [2, 3])
def test_the_late_process_and_its_point_take_turns(monkeypatch, processes):
    """parallel._Pauses: one process at one point per step, and within processes * points steps each
    process has paused once at each of its points (the master's 8, a worker's 5)."""
    slept = []
    monkeypatch.setattr(parallel.wallclock, "sleep", lambda s: slept.append((me, point, s)))
    points = [parallel.MASTER_POINTS] + [parallel.WORKER_POINTS] * (processes - 1)
    pauses = [parallel._Pauses(0.002, me, processes, n) for me, n in enumerate(points)]
    steps = processes * parallel.MASTER_POINTS * parallel.WORKER_POINTS
    for k in range(steps):
        before = len(slept)
        for me, pause in enumerate(pauses):
            pause.step(k)
            for point in range(points[me]):
                pause()
        assert len(slept) == before + 1
    assert sorted(set(slept)) == [(me, p, 0.002) for me in range(processes) for p in range(points[me])]
    idle = parallel._Pauses(0.0, 0, processes, 8)
    idle.step(0)
    idle()
    assert len(slept) == steps


def test_workers_move_the_weights_through_the_pointer_ports(tmp_path):
    """In the worker the controller's W_hat buffer is copied into shared memory and W_sum is read
    from its slot by address (valid there: the slot is mapped in the worker); the master's own
    controllers use their pointers directly. Never 1,200 Reals each way."""
    form = prepare(ring(4, 2, stop_time=0.03))
    with execution_of(form) as execution:
        execution.initialize()
        outcome = execution.run(3)
        entries = list(execution.entries.values())
        ((_, inputs, outputs, _, moved),) = execution.functions
        owner = dict(execution.owner)
        assert len(execution.workers) == 1  # 2 processes step the agents: the master and one worker
    assert outcome.completed
    assert [n for n, w in owner.items() if w == MASTER] == ["auh3_controller", "auh3_plant", "auh4_controller",
                                                            "auh4_plant", "leader"]
    weights = {(e.kind, e.binary) for e in entries if e.names[0].startswith(("W_hat[", "W_sum["))}
    assert weights == {("Real", "W_hat"), ("input", "W_sum")}
    # the worker's two controllers, both directions, and the leader's reference the master publishes for them
    assert sorted((e.simulator, e.binary) for e in entries if e.binary is not None) == \
        [("auh1_controller", "W_hat"), ("auh1_controller", "W_sum"), ("auh2_controller", "W_hat"),
         ("auh2_controller", "W_sum"), ("leader", "reference")]
    mine = {"auh3_controller", "auh4_controller"}
    assert {i.source.slave.name for i in inputs if isinstance(i.source, BinaryBlock)} == mine
    assert {o.binary.slave.name for o in outputs if o.binary is not None} == mine
    assert_no_workers_left()


def test_the_exchange_s_ports_are_the_shared_memory_and_the_master_copies_no_worker_s_weights():
    """The function's X and Y live in shared memory: the worker publishes its controllers' W_hat into
    their rows of X and its controllers read their rows of Y, so the master copies neither; after the
    execution its ports are memory of their own again, with the values they had."""
    form = prepare(ring(4, 2, stop_time=0.03))
    (f,) = form.structure.functions
    with execution_of(form) as execution:
        execution.initialize()
        assert execution.run(3).completed
        ((_, inputs, outputs, _, moved),) = execution.functions
        data = execution.data
        assert np.shares_memory(f.X, data) and np.shares_memory(f.Y, data)
        assert f.X.flags.c_contiguous and [f.port(f"in[{k}]").ctypes.data for k in range(4)] == \
            [f.X.ctypes.data + k * f.X.strides[0] for k in range(4)]
        theirs = {"auh1_controller", "auh2_controller"}
        # the worker's ports are read and flagged together (_SharedTransfers), the master's one by one
        assert {i.source.simulator for i in moved.inputs} == theirs and moved.ports == ["in[0]", "in[1]"]
        assert {o.target.simulator for o in moved.outputs} == theirs
        assert not any(getattr(i, "in_place", False) for i in inputs) and not any(o.in_place for o in outputs)
        X, Y = f.X.copy(), f.Y.copy()
        assert np.count_nonzero(X) == X.size  # every row published (the worker's into shared memory)
    assert not np.shares_memory(f.X, data) and f.X.base is None and f.Y.base is None
    assert_array_equal(f.X, X)
    assert_array_equal(f.Y, Y)
    assert np.count_nonzero(Y) == Y.size  # the sums of the last exchange, kept
    assert_no_workers_left()


@pytest.mark.parametrize("agents, workers, split, late", [
    (16, 2, True, {"in[8]", "in[15]"}),  # the worker's rows 0..7 read the master's 8 and 15 (a ring)
    (4, 2, True, {"in[2]", "in[3]"}),
    (5, 3, False, set()),  # worker 1's rows read worker 2's inputs, which it may publish meanwhile
])
def test_the_workers_compute_their_own_rows_of_the_exchange(agents, workers, split, late):
    """D68: with 2 processes each computes its agents' rows of the neighbour sums; the master writes the
    inputs a worker's rows read (at t_{k+1}) only after that worker answered step k, the rest early."""
    form = prepare(ring(agents, workers, stop_time=0.02))
    with execution_of(form) as execution:
        execution.initialize()
        late_reads = []  # whether a worker still owed its answer when the late inputs were read
        prefetch = execution._prefetch_inputs

        def watched(k, t, which=None):
            if which is execution._prefetch_late:
                late_reads.append(bool(execution.pending))
            prefetch(k, t, which)

        execution._prefetch_inputs = watched
        assert execution.run(3).completed
        assert late_reads == [False] * 4  # at t_0 (before step 0) and after each step's answers
        ((calculation, *_),) = execution.functions
        ((_, early),), ((_, deferred),) = execution._prefetch, execution._prefetch_late
        assert {i.port for i in deferred} == late
        if split:
            own = calculation.own
            assert (own.first, own.rows) == (agents - master_share(agents, workers), master_share(agents, workers))
            assert not {i.port for i in early} & late
            # D70: the master's rows after the ring (its controllers take W_sum through their pointers), and the
            # one worker, whose inputs they read, waits for its bell before it publishes
            assert calculation.after_ring and execution._after_ring == [calculation]
            assert execution._rows_readers == {0} and not calculation.due
        else:
            assert calculation is form.structure.functions[0]
            assert execution._after_ring == [] and execution._rows_readers == frozenset()
    assert_no_workers_left()


def test_a_split_exchange_into_real_inputs_keeps_the_master_s_rows_before_the_ring():
    """D70 only where the master's controllers take W_sum through their pointers: with Real inputs
    (set with their values at once) the master computes its rows before it rings the worker (D68), and
    after 10 steps every plant's pose and every controller's tau equal one process's exactly."""
    import dataclasses

    states = []
    for k in (1, 2):
        form = prepare(ring(4, k, stop_time=0.1))
        outputs = form.structure.function_outputs
        outputs[:] = [dataclasses.replace(c, binary=None) for c in outputs]
        with execution_of(form) as execution:
            execution.initialize()
            assert execution.run(10).completed
            if k > 1:
                ((calculation, *_),) = execution.functions
                assert calculation.own is not None and not calculation.after_ring
                assert execution._after_ring == [] and execution._rows_readers == frozenset()
            states.append([execution.value(f"auh{i}_{role}", f"{name}[{j}]") for i in range(1, 5)
                           for role, name in (("plant", "eta"), ("controller", "tau")) for j in range(1, 7)])
    assert states[0] == states[1]
    assert_no_workers_left()


def test_a_step_interrupted_between_the_ring_and_the_rows_bell_leaves_no_worker_waiting():
    """D70: a Ctrl-C right after the master rang the worker for a step, before its rows bell: the run
    ends interrupted; the bell still owed is rung before the next command, so a read of the worker
    answers, and closing lets the worker end by itself (exit code 0, not terminated)."""
    import threading

    class InterruptAtStep2(parallel._Pauses):  # the master's pauses: raise at its first point of step 2
        def __init__(self):
            super().__init__(0.0, 0, 2, parallel.MASTER_POINTS)

        def step(self, k):
            super().step(k)
            self.k, self.calls = k, 0

        def __call__(self):
            self.calls += 1
            if self.k == 2 and self.calls == 1:
                raise KeyboardInterrupt

    form = prepare(ring(4, 2, stop_time=0.05))
    with execution_of(form) as execution:
        execution.initialize()
        execution._pause = InterruptAtStep2()
        outcome = execution.run(5)
        assert outcome.interrupted and outcome.steps == 2
        read = {}
        reader = threading.Thread(target=lambda: read.update(value=execution.value("auh1_plant", "eta[1]")), daemon=True)
        reader.start()
        reader.join(30)  # (a worker left waiting for the bell never answers: fail, do not hang)
        assert not reader.is_alive() and isinstance(read["value"], float)
        (process,) = execution.workers
    assert process.exitcode == 0
    assert_no_workers_left()


def test_the_trace_of_a_parallel_run_follows_the_hand_shake(tmp_path, monkeypatch):
    """parallel.TRACE: each process time-stamps every step on one clock. In every step the master's
    start, its 8 points and the answer come in order, the worker's start and 5 points too; the worker
    starts after the master's ring and answers before the master takes the answer, which comes before
    the next ring; bench_step's parts of a step add up to it, and its timing of the leader's doSteps (in
    the master) times each once and leaves the class as it was. The table equals one process's."""
    from bench_step import step_parts, timed_steps

    from orchestrator.master.slave import Slave

    traces = tmp_path / "traces"
    traces.mkdir()
    assert run_scenario(ring(5, 1, stop_time=0.05), tmp_path / "one").complete
    monkeypatch.setattr(parallel, "TRACE", str(traces))
    do_step = Slave.do_step
    with timed_steps("leader") as leader:
        result = run_scenario(ring(5, 2, stop_time=0.05), tmp_path / "two")
    assert Slave.do_step is do_step and len(leader) == 5 and min(leader) > 0.0
    assert result.complete and result.outcome.steps == 5
    assert (tmp_path / "one" / "results.csv").read_bytes() == (tmp_path / "two" / "results.csv").read_bytes()
    master, worker = (json.loads((traces / f"trace-{me}.json").read_text()) for me in (0, 1))
    points = [-1, *range(parallel.MASTER_POINTS), -2]
    assert [(k, p) for k, p, _ in master] == [(k, p) for k in range(5) for p in points]
    assert [(k, p) for k, p, _ in worker] == [(k, p) for k in range(5) for p in [-1, *range(parallel.WORKER_POINTS)]]
    for trace in (master, worker):
        times = [t for *_, t in trace]
        assert times == sorted(times)
    m = {(k, p): t for k, p, t in master}
    w = {(k, p): t for k, p, t in worker}
    for k in range(5):
        assert m[k, -1] <= w[k, -1] and w[k, parallel.WORKER_POINTS - 1] <= m[k, -2]
        if k < 4:
            assert m[k, -2] <= m[k + 1, -1] <= w[k + 1, -1]
    parts = step_parts(master, worker)
    assert sorted(parts) == [0, 1, 2, 3]  # (the last step has no next ring)
    for p in parts.values():
        assert_allclose(p["master"] + p["wait"] + p["serial"], p["step"], rtol=1e-12)
        assert min(p.values()) >= 0.0
        assert p["m_sims"] < p["master"] and p["w_sims"] < p["worker"]
    for k, p in parts.items():  # only the master's stepping of its simulators holds the leader's doStep
        assert leader[k] <= p["m_sims"]
    assert_no_workers_left()


class _Completing:
    """An observer whose observations leave work for ``complete()``, which, as the Recorder, it does itself
    before the next one if nobody called it: when and by whom each was completed (perf_counter)."""

    def __init__(self):
        self.seen, self.completed, self.open = [], {}, None

    def observe(self, k, t):
        self._complete("itself")
        self.seen.append(k)
        self.open = k

    def complete(self):
        return self._complete("execution")

    def _complete(self, by):
        if self.open is None:
            return False
        self.completed[self.open], self.open = (by, parallel.wallclock.perf_counter()), None
        return True


def test_the_master_completes_the_observations_while_the_worker_steps(tmp_path, monkeypatch):
    """D71: the parallel master calls the observers' complete() for the observation of t_k in step k,
    once its own part of the step is done and while it waits for the worker: in the steps where the
    worker is the late process (parallel.DELAY, 30 ms at one of its points) after the master's last
    point and before the worker's answer is in (parallel.TRACE). In the steps where the master is the
    late one it completes what its wait left before the next observation, so no observer has to.
    One process completes each right after it. Checked by hand: completing right after the
    observation, as one process does, fails here, and so does leaving the rest to the observers."""
    traces = tmp_path / "traces"
    traces.mkdir()
    observers = []
    for workers in (1, 2):
        monkeypatch.setattr(parallel, "DELAY", 3e-2 if workers > 1 else 0.0)
        monkeypatch.setattr(parallel, "TRACE", str(traces) if workers > 1 else None)
        form = prepare(ring(5, workers, stop_time=0.13))
        with execution_of(form) as execution:
            execution.initialize()
            observer = _Completing()
            execution.add_observer(observer)
            outcome = execution.run(13)
        assert outcome.completed and observer.seen == list(range(14)) and sorted(observer.completed) == observer.seen
        observers.append(observer)
    for observer in observers:  # one process right after each observation, the master before the next one
        assert {by for by, _ in observer.completed.values()} == {"execution"}
    points = {(k, point): t for k, point, t in json.loads((traces / "trace-0.json").read_text())}
    for k in range(1, 13, 2):  # the worker's turn to be late: process k % 2 (parallel._Pauses)
        by, when = observers[1].completed[k]
        assert points[k, parallel.MASTER_POINTS - 1] < when < points[k, -2], k
    assert_no_workers_left()


def test_bench_step_parts_from_known_time_stamps():
    """bench_step's parts, kinds and medians of hand-made traces (a step of 1.2 s, the worker waking at
    0.05 s and answering at 0.9 s, the master's last read ahead at 0.8 s and the answer in at 1.0 s; the
    master's simulators stepping from 0.35 to 0.55 s and the worker's from 0.5 to 0.8 s, each the only
    gap of its length between two points of its process)."""
    from bench_step import agent_step_costs, kind_of, master_work, step_parts, summarize

    def master(k):
        start = 1.2 * k
        points = [0.1, 0.2, 0.3, 0.35, 0.55, 0.6, 0.7, 0.8]
        return [(k, -1, start), *[(k, p, start + at) for p, at in enumerate(points)], (k, -2, start + 1.0)]

    def worker(k):
        start = 1.2 * k
        return [(k, -1, start + 0.05), *[(k, p, start + at) for p, at in enumerate([0.1, 0.3, 0.5, 0.8, 0.9])]]

    parts = step_parts([e for k in range(4) for e in master(k)], [e for k in range(4) for e in worker(k)])
    assert sorted(parts) == [0, 1, 2]
    expected = {"step": 1.2, "worker": 0.85, "master": 0.8, "observers": 0.1, "wait": 0.2, "serial": 0.2,
                "wake": 0.05, "answer": 0.1, "m_sims": 0.2, "w_sims": 0.3}
    for p in parts.values():
        assert p.keys() == expected.keys()
        assert_allclose([p[n] for n in expected], list(expected.values()), rtol=1e-12, atol=1e-12)
    assert [kind_of(k, 10) for k in (0, 1, 8, 9, 10, 19, 20)] == ["row", "other", "other", "before a row", "row",
                                                                    "before a row", "row"]
    assert kind_of(3, 1) == "row"  # a row every step: no step before one
    summary = summarize(parts, 10, 3)  # steps 1 and 2 (step 0 and the last are left out)
    assert_allclose(summary["parts_us"]["worker"], 0.85e6, rtol=1e-12)
    assert summary["by_kind_us"].keys() == {"other"}
    assert_allclose(summary["two_process_step_mean_us"], 1.2e6, rtol=1e-12)
    # both steps' rings late (0.05 and 0.1 s), no step twice the median
    assert summary["rings"]["late_steps"] == 2 and summary["stalls"] == {"steps": 0, "excess_ms": 0.0}
    assert_allclose(summary["rings"]["latency_ms"], 2 * (0.05 + 0.1) * 1e3, rtol=1e-12)
    quick = {k: {**parts[1], "wake": 5e-5, "answer": 2e-4 if k == 3 else 1e-6, "step": 5.0 if k == 4 else 1.0}
             for k in range(1, 6)}  # steps 1 .. 4 counted: one late answer, one stall of 4 s beyond the median
    timing = summarize(quick, 10, 5)
    assert timing["rings"]["late_steps"] == 1 and timing["stalls"]["steps"] == 1
    assert_allclose([timing["rings"]["latency_ms"], timing["stalls"]["excess_ms"]],
                    [1e3 * (4 * 5e-5 + 2e-4 + 3e-6), 4e3], rtol=1e-12)
    with pytest.raises(SystemExit, match="cover no whole step"):
        summarize(parts, 10, 1)
    # an agent's step: the worker's 0.85 s over its 9 agents, the master's 0.8 s less 0.1 s of observers over 7
    assert_allclose(list(agent_step_costs(parts, 10, 3, 16, 7).values()), [0.85e6 / 9, 0.7e6 / 7], rtol=1e-12)
    with pytest.raises(SystemExit, match="no step without an output row"):
        agent_step_costs(parts, 1, 3, 16, 7)  # a row every step
    # the master's own work: an agent steps in 0.3 s / 9 in the worker and (0.2 - 0.06) s / 7 = 0.02 s in the
    # master; their parts are 0.85 / (0.3 / 9) = 25.5 and 0.8 / 0.02 = 40 agent steps, 9 and 7 of them agents'
    assert_allclose(master_work(parts, 10, 3, 16, 7, 0.06), (40 - 7) - (25.5 - 9), rtol=1e-12)
    with pytest.raises(SystemExit, match="an agent's step came out at -0.0 us in the master"):
        master_work(parts, 10, 3, 16, 7, 0.2 + 1e-9)  # the leader's doStep as long as the master's stepping
    with pytest.raises(SystemExit, match="no step without an output row"):
        master_work(parts, 1, 3, 16, 7, 0.06)


@pytest.mark.parametrize("worker, master, expected", [
    (850.0, 800.0, 7),    # a step of 850 us; one more agent in the master: max(900, 756) -> worse
    (1200.0, 800.0, 9),   # 8: max(900, 1106), 9: max(1000, 1011), 10: max(1100, 917)
    (500.0, 1000.0, 4),   # 6: max(900, 594), 5: max(800, 689), 4: max(700, 783), 3: max(600, 878)
    (850.0, 850.0, 7),    # balanced: the run's own share
])
def test_bench_step_balanced_share_minimises_the_longer_part(worker, master, expected):
    """bench_step.balanced_share: moving d agents to the master adds d of its agents' cost to its part
    and takes d of the worker's from the worker's (100 and 94.4 us here, 7 of 16 agents in the master);
    the share whose longer part is shortest, computed by hand in the comments."""
    from bench_step import balanced_share

    assert balanced_share(worker, master, {"worker": 850.0 / 9, "master": 100.0}, 16, 7) == expected


def _shared_function_layout(data, clock, failed):
    """Three inputs in place, gated by counters of 1 and 2 slots, and three outputs in place, over ``data``."""
    inputs, outputs = [], []
    for j in range(3):
        port = Entry(0, f"c{j}", (f"W_hat[{j}]", "x"), "Real", offset=2 * j, port=True)
        counter = Entry(0, f"c{j}", ("broadcasts",), "Integer", slots=1 + j % 2, offset=6 + 2 * j)
        inputs.append(_FunctionInput(SharedBlock(port, clock, failed, data), data[2 * j:2 * j + 2], f"in[{j}]",
                                     SharedInteger(counter, clock, failed, data)))
        target = Entry(0, f"c{j}", (f"W_sum[{j}]", "x"), "input", offset=12 + 2 * j, port=True, flag_at=18 + j)
        outputs.append(_FunctionOutput(f"out[{j}]", data[12 + 2 * j:14 + 2 * j],
                                       SharedBlock(target, clock, failed, data), None))
    return inputs, outputs


def test_shared_transfers_answer_as_the_inputs_and_outputs_one_by_one():
    """_SharedTransfers against the same ports moved one at a time (each on its own copy of the memory):
    the same changed ports step after step (a counter in one slot and in two), the same flags raised for
    every written set, and the same error after a failure."""
    data, twin = np.zeros(21), np.zeros(21)
    clock, problem = _Clock(), {"text": None}
    failed = lambda: problem["text"]  # noqa: E731
    inputs, outputs = _shared_function_layout(data, clock, failed)
    one_by_one, their_outputs = _shared_function_layout(twin, clock, failed)
    moved = _SharedTransfers.of(inputs, outputs, data, clock)
    assert moved.inputs == inputs and moved.outputs == outputs  # every one qualifies
    counts = [[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 2, 0], [1, 2, 0], [2, 3, 4], [3, 4, 5]]
    written = [None, {"out[1]"}, (), {"out[0]", "out[2]"}, None, {"out[2]"}, {"out[0]", "out[1]", "out[2]"}]
    for k, (row, ports) in enumerate(zip(counts, written)):
        clock.k = k
        for memory in (data, twin):
            for j, count in enumerate(row):
                memory[6 + 2 * j + k % (1 + j % 2)] = count  # the counter's slot of now
            memory[18:21] = 0.0
        assert sorted(moved.read(0.01 * k)) == sorted(i.port for i in one_by_one if i(0.01 * k)), k
        moved.write(0.01 * k, ports)
        for o in their_outputs:
            if ports is None or o.port in ports:
                o(0.01 * k)
        assert_array_equal(data, twin)
    problem["text"] = "worker 1 died"
    with pytest.raises(SimulationError) as mine:
        moved.read(0.07)
    with pytest.raises(SimulationError) as theirs:
        one_by_one[0](0.07)
    assert str(mine.value) == str(theirs.value) == "c0: no values at t = 0.07 s (worker 1 died)"


def test_shared_transfers_leave_ports_that_are_copied_or_ungated_to_their_own_calls():
    data, clock = np.zeros(21), _Clock()
    inputs, outputs = _shared_function_layout(data, clock, lambda: None)
    inputs[0].revision = None  # every exchange a change: nothing to compare
    inputs[1].in_place = False  # copied from a slot of its own
    outputs[2].in_place = False
    moved = _SharedTransfers.of(inputs, outputs, data, clock)
    assert moved.inputs == inputs[2:] and moved.outputs == outputs[:2]


@pytest.mark.parametrize("cores, processes, spins", [(2, 2, True), (2, 3, False), (4, 4, True), (1, 2, False)])
def test_processes_poll_between_the_steps_only_when_each_has_a_core(monkeypatch, cores, processes, spins):
    """D53: polling instead of sleeping pays when every process has a core, and would take the
    core from a stepping process otherwise (the cores this process may run on)."""
    monkeypatch.setattr(parallel, "available_cores", lambda: cores)  # (its own name for it)
    execution = execution_of(prepare(ring(4, processes)))  # not entered: no process started
    assert len(execution.partition) == processes - 1
    assert execution.spin == (SPIN_TIMEOUT if spins else 0.0)


@pytest.mark.parametrize("cpu_max, affinity, cores", [
    (None, {3}, 1),  # taskset or a container's cpuset: the cores it leaves
    (None, None, 8),  # no affinity mask (macOS, Windows): the machine's
    ("max 100000\n", {0, 1, 2, 3}, 4),  # a cgroup without a CPU limit
    ("150000 100000\n", {0, 1, 2, 3}, 2),  # docker --cpus=1.5: rounded up
    ("50000 100000\n", None, 1),
    ("800000 100000\n", {0, 1}, 2),  # a limit above the mask's cores: the mask's
    ("garbage\n", {0, 1}, 2),  # unreadable: as counted
    ("100000 0\n", {0, 1}, 2),
])
def test_the_cores_available_are_the_affinity_mask_s_within_the_cgroup_s_cpu_limit(monkeypatch, tmp_path, cpu_max,
                                                                                    affinity, cores):
    """execution.available_cores: the cores this process may run on (D53)."""
    from orchestrator.master import execution

    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    if affinity is None:
        monkeypatch.delattr(os, "sched_getaffinity", raising=False)
    else:
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid: affinity, raising=False)
    path = tmp_path / "cpu.max"
    if cpu_max is not None:
        path.write_text(cpu_max)
    monkeypatch.setattr(execution, "CPU_MAX", path)  # (absent: no cgroup v2 limit)
    assert parallel.available_cores() == cores


def test_a_failing_plant_in_a_worker_ends_with_exit_1_and_the_same_partial_table(tmp_path, capsys):
    outs = {}
    for k in (1, 2):
        raw = ring(4, k, stop_time=2.0).raw
        raw["agents"][3]["plant_parameters"] = {"theta_limit": 0.002}  # auh4, in worker 2: fails in the transient
        path = tmp_path / f"fail{k}.toml"
        path.write_text(tomlw.dumps(raw))
        outs[k] = tmp_path / f"run{k}"
        assert main(["run", str(path), "--out", str(outs[k]), "--no-plots", "--workers", str(k)]) == 1
    printed = capsys.readouterr()
    assert "INCOMPLETE" in printed.out
    one, two = (json.loads((outs[k] / "summary.json").read_text()) for k in (1, 2))
    assert not two["complete"] and "auh4_plant: fmi2DoStep" in two["error"] and "at t = " in two["error"]
    assert two["error"] == one["error"] and two["steps"] == one["steps"] and 0 < two["steps"] < 200
    assert (outs[1] / "results.csv").read_bytes() == (outs[2] / "results.csv").read_bytes()
    assert_no_workers_left()


def test_a_worker_that_dies_ends_the_run_with_an_error_naming_it(tmp_path):
    killed = []

    def kill_the_worker(k, t):
        if k == 5:
            pid = next(p.pid for p in multiprocessing.active_children() if p.name == "cosim-worker-1")
            os.kill(pid, 9)
            killed.append(pid)

    result = run_scenario(ring(4, 2, stop_time=0.2), tmp_path / "dead", progress=kill_the_worker)
    assert result.exit_code == 1 and not result.complete
    assert "worker 1 (auh1_controller .. auh2_plant" in result.summary["error"]
    assert "died with exit code -9 during step 5" in result.summary["error"]
    assert result.outcome.steps == 5
    assert result.table()["time"][-1] == pytest.approx(0.0)  # rows every 0.1 s; step 5 was mid-way
    assert_no_workers_left(killed)


def test_a_worker_dead_before_its_step_is_rung_ends_the_run_with_an_error_naming_it(tmp_path):
    """The worker is gone when the master rings the next step (nothing will answer it, D66):
    still an error naming it, exit 1, and the table up to the last completed step."""
    killed = []

    def kill_and_wait(k, t):
        if k == 5:
            process = next(p for p in multiprocessing.active_children() if p.name == "cosim-worker-1")
            os.kill(process.pid, 9)
            process.join(10)
            killed.append(process.pid)

    result = run_scenario(ring(4, 2, stop_time=0.2), tmp_path / "dead", progress=kill_and_wait)
    assert result.exit_code == 1 and not result.complete
    assert "worker 1 (auh1_controller .. auh2_plant" in result.summary["error"]
    assert "died with exit code -9 during step 5" in result.summary["error"]
    assert result.outcome.steps == 5
    assert result.table()["time"][-1] == pytest.approx(0.0)
    assert_no_workers_left(killed)


def test_a_dead_worker_leaves_no_other_worker_s_answer_owed():
    """With two workers, worker 1 killed in step 5: the run fails naming it, worker 2's answer to that
    step is read all the same (none is left owed, to be taken later for a command's answer), and a
    value of worker 2's simulators is answered right after."""
    form = prepare(ring(6, 3, stop_time=0.1, master_agents=2))  # workers: auh1-2 and auh3-4; the master auh5-6

    def kill_worker_1(k, t):
        if k == 5:
            os.kill(execution.workers[0].pid, 9)
            execution.workers[0].join(10)

    with execution_of(form) as execution:
        execution.initialize()
        before = execution.value("auh3_plant", "eta[1]")
        outcome = execution.run(10, kill_worker_1)
        assert not outcome.completed and outcome.steps == 5
        assert "worker 1 (auh1_controller .. auh2_plant" in outcome.error and "died" in outcome.error
        assert execution.pending == set() and execution._rung == {}
        value = execution.value("auh3_plant", "eta[1]")
    assert isinstance(value, float) and value != before  # worker 2 stepped: its plant moved


def test_a_worker_dead_before_the_run_starts_is_an_outcome_not_an_exception():
    form = prepare(ring(4, 2, stop_time=0.05))
    with execution_of(form) as execution:
        execution.initialize()
        (process,) = execution.workers
        os.kill(process.pid, 9)
        process.join(10)
        outcome = execution.run(5)
    assert not outcome.completed and outcome.steps == 0
    assert "worker 1 (auh1_controller .. auh2_plant" in outcome.error and "died with exit code -9" in outcome.error
    assert_no_workers_left([process.pid])


@pytest.mark.parametrize("fail_at", [0.0, 0.03])
def test_a_failing_prefetched_input_fails_the_step_that_reads_it(monkeypatch, fail_at):
    """The master reads its own controllers' function inputs while the worker still steps (for
    the next step's exchange; those of step 0 before the run's clock starts); a failure there belongs
    to the step that reads them, as in one process."""
    from orchestrator.master import parallel
    from orchestrator.master.slave import SimulationError

    prefetch = parallel._Prefetched.prefetch

    def failing(self, t):
        if t >= fail_at - 1e-12:
            raise SimulationError(f"{self.source.slave.name}.W_hat is not finite at t = {t:.6g} s", "x", t)
        prefetch(self, t)

    monkeypatch.setattr(parallel._Prefetched, "prefetch", failing)
    with execution_of(prepare(ring(4, 2, stop_time=0.1))) as execution:
        execution.initialize()
        outcome = execution.run(10)
    assert not outcome.completed and outcome.steps == round(fail_at / 0.01) and outcome.mid_step
    assert outcome.error == f"auh3_controller.W_hat is not finite at t = {fail_at:.6g} s"


def test_the_run_s_clock_starts_when_the_data_paths_are_complete(monkeypatch):
    """Outcome.wall_time is the stepping loop: laying out the shared memory and the first reads of the
    new data path (_start_run) stay outside it, as initialization does."""
    import time

    from orchestrator.master import parallel

    start_run = parallel.ParallelExecution._start_run

    def slow(self):
        start_run(self)
        time.sleep(0.5)

    monkeypatch.setattr(parallel.ParallelExecution, "_start_run", slow)
    with execution_of(prepare(ring(4, 2, stop_time=0.1))) as execution:
        execution.initialize()
        outcome = execution.run(3)
    assert outcome.completed and outcome.wall_time < 0.5


@pytest.mark.parametrize("workers", [1, 2])
def test_the_observers_first_reads_stay_outside_the_run_s_clock(monkeypatch, workers):
    """An observer's block (asked for after initialize) is first read at t_0 before the clock starts,
    in one process as in the parallel master (the first reads are the checked ones, D61), and the
    observation of t_0 finds it read."""
    import time

    from orchestrator.master.slave import RealBlock

    get, watched, reads = RealBlock.get, {}, []

    def slow_first_read(self, t):
        if self is watched.get("block") and self.version != self.slave.version:
            reads.append(round(t / 0.01))
            if t == 0.0:
                time.sleep(0.5)
        return get(self, t)

    monkeypatch.setattr(RealBlock, "get", slow_first_read)
    with execution_of(prepare(ring(4, workers, stop_time=0.1))) as execution:
        execution.initialize()
        log = []
        watcher = _Watcher(execution, "auh4_plant", 1, log)  # one of the master's own simulators
        watched["block"] = watcher.block
        execution.add_observer(watcher)
        outcome = execution.run(3)
    assert outcome.completed and outcome.wall_time < 0.5
    assert reads == [0, 1, 2, 3] and log[0] == ("observe", 0)  # one read per version, t_0's ahead


@pytest.mark.parametrize("workers", [1, 2])
def test_the_observers_first_integer_reads_stay_outside_the_run_s_clock(monkeypatch, workers):
    """An observer's Integer reader (asked for after initialize) is first read at t_0 before the clock
    starts, as its blocks are, and the observation of t_0 gets what that read answered."""
    import time

    from orchestrator.master.slave import Slave

    integer_reader, reads = Slave.integer_reader, []

    def slow_at_t0(self, name):
        read = integer_reader(self, name)
        if (self.name, name) != ("auh4_controller", "mode"):
            return read

        def first_slow(t):
            reads.append(round(t / 0.01))
            if len(reads) == 1:
                time.sleep(0.5)
            return read(t)
        return first_slow

    class ModeWatcher:
        def __init__(self, execution):
            self.read, self.seen = execution.integer("auh4_controller", "mode"), []

        def observe(self, k, t):
            self.seen.append(self.read(t))

    monkeypatch.setattr(Slave, "integer_reader", slow_at_t0)
    with execution_of(prepare(ring(4, workers, stop_time=0.1))) as execution:
        execution.initialize()
        reads.clear()  # (the formation's own checks read it during initialization)
        watcher = ModeWatcher(execution)
        execution.add_observer(watcher)
        outcome = execution.run(3)
    assert outcome.completed and outcome.wall_time < 0.5
    assert reads[0] == 0 and watcher.seen == [MODE_ADAPTIVE] * 4  # its first read at t_0, ahead of the clock


def test_spin_answers_the_readable_connections_or_nothing_after_its_time():
    from multiprocessing import Pipe

    from orchestrator.master.parallel import _spin, _spin_connections

    for spin in (_spin, _spin_connections):
        quiet, loud = Pipe(), Pipe()
        assert spin([quiet[0], loud[0]], 0.001) == []
        loud[1].send_bytes(b"s")
        assert spin([quiet[0], loud[0]], 1.0) == [loud[0]]
        assert loud[0].recv_bytes() == b"s"
        quiet[1].close()  # a worker gone: readable, and its reader meets the end of the file
        assert spin([quiet[0], loud[0]], 1.0) == [quiet[0]]
        with pytest.raises(EOFError):
            quiet[0].recv_bytes()
    assert _spin([loud[0]], 0.0) == []  # no spin: the caller blocks at once


@pytest.mark.parametrize("timed", [True, False])  # False: macOS's way, napping between tries (D66)
@pytest.mark.parametrize("spin", [0.0, 0.01])
def test_a_bell_wakes_its_waiter_once_per_ring_or_reports_the_other_side_gone(monkeypatch, spin, timed):
    import threading
    import time

    from orchestrator.master import parallel
    from orchestrator.master.parallel import ALIVE_CHECK, _Bell

    monkeypatch.setattr(parallel, "TIMED_WAIT", timed)

    context = multiprocessing.get_context("spawn")
    bell = _Bell(context.Semaphore(0), context.Semaphore(0))
    bell.ring()
    bell.ring(letter=True)
    assert bell.wait(spin, lambda: True) and bell.wait(spin, lambda: True)  # two rings, two wakes
    assert bell.letter() and not bell.letter()  # one of them with a letter
    looks = []

    def gone():
        looks.append(time.perf_counter())
        return False

    started = time.perf_counter()
    assert not bell.wait(spin, gone)  # not rung and the other side is gone: answered, not hung
    assert len(looks) == 1 and looks[0] - started >= ALIVE_CHECK * 0.9
    looks.clear()
    later = threading.Timer(3.5 * ALIVE_CHECK, bell.ring)
    later.start()
    assert bell.wait(spin, lambda: looks.append(0) or True) and not bell.letter()  # rung while blocked
    later.join()
    assert 2 <= len(looks) <= 4  # it looked at the other side every ALIVE_CHECK meanwhile
    assert not bell.semaphore.acquire(False)  # nothing left over


def test_a_letter_larger_than_the_pipe_flows_while_it_is_written():
    """The ring comes before the letter, so the reader drains the pipe while the writer writes: a
    message of 4 MB (a pipe holds 64 kB) arrives whole instead of blocking the writer forever."""
    import threading

    from orchestrator.master.parallel import _Bell

    context = multiprocessing.get_context("spawn")
    bell, (reader, writer) = _Bell(context.Semaphore(0), context.Semaphore(0)), context.Pipe(duplex=False)
    letter = bytes(range(256)) * (1 << 14)

    def send():
        bell.ring(letter=True)
        writer.send_bytes(letter)

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    assert bell.wait(0.0, lambda: True) and bell.letter()
    assert reader.recv_bytes() == letter
    sender.join(10)
    assert not sender.is_alive()


def test_a_worker_s_step_letter_larger_than_the_pipe_reaches_the_master():
    """The worker's own loop (served in a thread here): a step whose FMU logs are 4 MB rings done with a
    letter first and writes them while the master reads; then the quit byte ends the loop."""
    import pickle
    import threading
    import time

    from orchestrator.master.parallel import QUIT, _Bell, _Plan, _serve

    context = multiprocessing.get_context("spawn")
    go, done = (_Bell(context.Semaphore(0), context.Semaphore(0)) for _ in range(2))
    master_end, worker_end = context.Pipe()
    logs, text = [], "x" * 4_000_000

    class LoudPartition:  # an FMU that logs 4 MB in a step
        def step(self, method, k, t, h):
            logs.append(("auh1_plant", 0, text))

        def publish(self, k, t, flush=False):
            pass

    plan = _Plan(0, ["auh1_plant"], None, [], "gauss-seidel", 0.0, 0.01, True)
    state = {"partition": LoudPartition(), "memory": None}
    rows = _Bell(context.Semaphore(0), None)  # (not attached: the worker does not wait for it)
    worker = threading.Thread(target=_serve, args=(plan, worker_end, go, done, rows, state, logs), daemon=True)
    worker.start()
    go.ring()  # a step
    deadline = time.monotonic() + 10  # a worker that wrote before it rang blocks: fail, do not hang
    assert done.wait(0.0, lambda: time.monotonic() < deadline) and done.letter()
    answer = pickle.loads(master_end.recv_bytes())
    assert answer[0] == "ok" and answer[-1] == [("auh1_plant", 0, text)]
    go.ring(letter=True)
    master_end.send_bytes(QUIT)
    worker.join(10)
    assert not worker.is_alive() and logs == []


def _write_a_long_letter(conn):
    conn.send_bytes(b"x" * 4_000_000)  # blocks until the other end reads it


def test_closing_reads_what_a_worker_still_writes_so_that_it_ends_by_itself():
    """close() joins each worker reading its pipe: one blocked writing a letter larger than the pipe
    (a step's logs when the run was interrupted) finishes it and ends with exit code 0 at once,
    instead of being terminated after SHUTDOWN_TIMEOUT."""
    import time

    from orchestrator.master.parallel import SHUTDOWN_TIMEOUT, _join_reading

    context = multiprocessing.get_context("spawn")
    mine, theirs = context.Pipe()
    process = context.Process(target=_write_a_long_letter, args=(theirs,), daemon=True)
    process.start()
    theirs.close()
    started = time.monotonic()
    _join_reading(process, mine, started + SHUTDOWN_TIMEOUT)
    assert process.exitcode == 0 and time.monotonic() - started < SHUTDOWN_TIMEOUT / 2
    mine.close()


def _master_script(path, body: str):
    """A script at ``path`` that opens and initializes a 2-process ring of 4 AUHs, then runs ``body``
    (indented by 8 spaces) with ``execution`` (for tests that need a master in a process of its own)."""
    path.write_text(f"""
import sys, time
sys.path[:0] = [{str(ROOT)!r}, {str(ROOT / "tests")!r}]
from test_parallel import ring
from orchestrator.master.slave import SimulationError
from orchestrator.runner import execution_of, prepare
if __name__ == "__main__":
    with execution_of(prepare(ring(4, 2, stop_time=0.05))) as execution:
        execution.initialize()
{body}""")
    return path


def test_a_command_larger_than_the_pipe_reaches_the_worker(tmp_path):
    """A command of more than a pipe's 64 kB to a worker that waits for its bell (a 64-AUH run's layout
    hung so before the letters came first, D66), in a process of its own with a time limit."""
    import subprocess

    script = _master_script(tmp_path / "big_command.py", """\
        names = [f"no_such_variable_{i}" for i in range(20_000)]  # some 500 kB pickled
        try:
            execution._ask("auh1_plant", "get", "auh1_plant", names, 0.0)
        except SimulationError as err:
            print("answered:", str(err)[:60])
        print("completed" if execution.run(3).completed else "failed")
""")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "answered: auh1_plant: no variable 'no_such_variable_0'" in done.stdout and "completed" in done.stdout


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_end_by_themselves_when_the_master_is_killed(tmp_path):
    """A master killed with SIGKILL (no quit byte, no close) leaves no worker behind: each notices
    that its parent is gone within ALIVE_CHECK of blocking (D66)."""
    import signal
    import subprocess
    import time

    script = _master_script(tmp_path / "master.py", """\
        execution.run(2)
        print(*[p.pid for p in execution.workers], flush=True)
        time.sleep(60)
""")
    master = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        (pid,) = [int(p) for p in master.stdout.readline().split()]
    finally:
        master.send_signal(signal.SIGKILL)
        master.wait(10)

    def running(pid):  # a zombie (ended, not yet reaped by its new parent) counts as ended
        try:
            return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except (FileNotFoundError, ProcessLookupError):
            return False

    deadline = time.monotonic() + 10
    while running(pid) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not running(pid)


class _Watcher:
    """An observer of one of the master's own blocks, logging its reads and observations."""

    def __init__(self, execution, simulator, every, log):
        self.block, self.log, self.every = execution.block(simulator, ["eta[1]", "eta[2]"], every), log, every

    def observe(self, k, t):
        self.log.append(("observe", k))
        if k % self.every == 0:
            self.block.get(t)


def test_the_master_reads_its_observers_blocks_while_the_workers_step(monkeypatch):
    """The observers of t_k run in step k; the master's own blocks they read at t_k are read at the
    end of step k - 1, while the worker publishes its own (balancing the output rows)."""
    from orchestrator.master.slave import RealBlock

    log, get, watched = [], RealBlock.get, {}

    def logged(self, t):
        if self is watched.get("block") and self.version != self.slave.version:
            log.append(("read", round(t / 0.01), bool(execution.pending)))
        return get(self, t)

    monkeypatch.setattr(RealBlock, "get", logged)
    with execution_of(prepare(ring(4, 2, stop_time=0.1))) as execution:
        execution.initialize()
        watcher = _Watcher(execution, "auh4_plant", 2, log)  # auh3 and auh4 are the master's
        watched["block"] = watcher.block
        execution.add_observer(watcher)
        assert execution.run(8).completed
    assert log.index(("read", 0, False)) < log.index(("observe", 0))  # t_0's before the run's first step
    for k in (2, 4, 6, 8):
        read, observed = log.index(("read", k, True)), log.index(("observe", k))
        assert read < observed  # read while the worker stepped, before the observers of t_k
    assert [e for e in log if e[0] == "read" and e[1] % 2] == []  # every 2 steps only


@pytest.mark.parametrize("fail_at", [0.0, 0.04])
def test_a_failing_read_ahead_is_left_for_the_observer_as_in_one_process(monkeypatch, fail_at):
    from orchestrator.master.slave import RealBlock, SimulationError

    get, outcomes, watched, calls_after_failure = RealBlock.get, {}, {}, []

    def failing(self, t):
        if self is watched.get("block") and t >= fail_at - 1e-12:
            calls_after_failure[-1] += 1
            raise SimulationError(f"{self.slave.name}.eta[1] is not finite at t = {t:.6g} s", self.slave.name, t)
        return get(self, t)

    monkeypatch.setattr(RealBlock, "get", failing)
    for workers in (1, 2):
        with execution_of(prepare(ring(4, workers, stop_time=0.1))) as execution:
            execution.initialize()
            watcher = _Watcher(execution, "auh4_plant", 2, [])
            watched["block"], calls_after_failure[len(calls_after_failure):] = watcher.block, [0]
            execution.add_observer(watcher)
            outcomes[workers] = execution.run(8)
    for outcome in outcomes.values():  # failed between the steps, after step 4 (or at t_0), as one process fails
        assert not outcome.completed and outcome.steps == round(fail_at / 0.01) and not outcome.mid_step
        assert outcome.error == f"auh4_plant.eta[1] is not finite at t = {fail_at:.6g} s"
    assert calls_after_failure == [1, 1]  # the failed read is not repeated: one read of the failing block each


def test_a_failing_pointer_check_after_the_last_step_fails_the_run_and_leaves_no_answer_behind(monkeypatch):
    """The end-of-run check of the fixed pointers (D62) runs in every process; one that fails fails the
    run, and every worker's answer to it is read, so the next question gets its own answer."""
    from orchestrator.master.slave import SimulationError, Slave

    recheck = Slave.recheck_pointers

    def failing(self, t):
        if self.name == "auh4_controller":  # one of the master's own
            raise SimulationError("auh4_controller.W_hat: the FMU moved its buffer", self.name, t)
        recheck(self, t)

    monkeypatch.setattr(Slave, "recheck_pointers", failing)
    with execution_of(prepare(ring(4, 2, stop_time=0.1))) as execution:
        execution.initialize()
        outcome = execution.run(5)
        assert not outcome.completed and outcome.steps == 5
        assert outcome.error == "auh4_controller.W_hat: the FMU moved its buffer"
        assert execution.value("auh1_controller", "mode") == 1  # a worker's answer, not a stale one
        assert execution.value("auh2_controller", "funnel_violations") == 0
    assert_no_workers_left()


def test_a_worker_that_dies_after_the_last_step_fails_the_run(monkeypatch):
    from orchestrator.master import parallel

    settle_last = parallel.ParallelExecution._settle_last

    def killing(self):
        self.processes[0].kill()
        self.processes[0].join(10)
        settle_last(self)

    monkeypatch.setattr(parallel.ParallelExecution, "_settle_last", killing)
    with execution_of(prepare(ring(4, 2, stop_time=0.1))) as execution:
        execution.initialize()
        outcome = execution.run(5)
    assert not outcome.completed and outcome.steps == 5
    assert "worker 1 (auh1_controller .. auh2_plant" in outcome.error and "died" in outcome.error
    assert_no_workers_left()


def test_a_structure_s_functions_serve_one_parallel_execution_at_a_time():
    from orchestrator.master.slave import SimulationError

    form = prepare(ring(4, 2, stop_time=0.1))
    refused = []

    def open_a_second(k, t):  # between the first one's steps 1 and 2, while its ports are placed
        if k == 1:
            with execution_of(form) as second:
                second.initialize()
                with pytest.raises(StructureError, match="weight_exchange: its ports are in the shared memory .+ of "
                                                         "another parallel execution; close that one first"):
                    second.run(2)
            refused.append(t)

    with execution_of(form) as first:
        first.initialize()
        watcher = first.block("auh1_plant", ["eta[1]"])  # a worker's block, read through shared memory
        assert first.run(4, progress=open_a_second).completed  # its ports stayed where its workers write them
        assert refused == [0.01]
    with pytest.raises(SimulationError, match="its execution is closed"):
        watcher.get(0.02)  # no read of unmapped memory
    assert_no_workers_left()


@pytest.mark.parametrize("stop_at", [7, 20])
def test_stop_ends_cleanly_with_the_same_table_and_no_worker_left(tmp_path, stop_at):
    tables = {}
    for k in (1, 2):
        seen = []
        pids = []

        def stop():
            seen.append(None)
            if k > 1 and not pids:
                pids.extend(worker_pids())
            return len(seen) > stop_at

        result = run_scenario(ring(4, k, stop_time=0.5), tmp_path / f"s{k}", stop=stop)
        assert result.outcome.interrupted and result.outcome.steps == stop_at
        assert result.summary["error"].startswith("interrupted")
        tables[k] = (tmp_path / f"s{k}" / "results.csv").read_bytes()
        if k > 1:
            assert len(pids) == 1  # the master steps the other two agents
            assert_no_workers_left(pids)
    assert tables[1] == tables[2]  # including the last completed step, off the output grid


@pytest.mark.parametrize(
    "agents, workers, master_agents, blocks",
    [
        (4, 2, None, [[1, 2], [3, 4]]),
        (5, 2, None, [[1, 2, 3], [4, 5]]),
        (5, 3, None, [[1, 2], [3, 4], [5]]),
        (4, 4, None, [[1], [2], [3], [4]]),
        (16, 2, None, [list(range(1, 9)), list(range(9, 17))]),
        (64, 2, None, [list(range(1, 34)), list(range(34, 65))]),  # the master's own work: one agent less
        (16, 3, None, [list(range(1, 7)), list(range(7, 12)), list(range(12, 17))]),
        (16, 2, 7, [list(range(1, 10)), list(range(10, 17))]),  # as the scenario says
        (6, 3, 3, [[1, 2], [3], [4, 5, 6]]),
        (4, 1, 2, [[1, 2, 3, 4]]),  # one process steps them all
    ],
)
def test_the_formation_assigns_agents_in_contiguous_blocks(agents, workers, master_agents, blocks):
    form = prepare(ring(agents, workers, master_agents=master_agents) if master_agents else ring(agents, workers))
    expected = [[n for i in block for n in (f"auh{i}_controller", f"auh{i}_plant")] for block in blocks]
    assert form.partition(workers) == expected
    owner = assign_owners(form.structure, [s.name for s in form.structure.simulators], expected)
    assert owner["leader"] == MASTER
    check_partition(form.structure, [s.name for s in form.structure.simulators], owner)  # accepted


@pytest.mark.parametrize("agents, workers", [(n, k) for n in (2, 3, 4, 5, 8, 16, 17, 33, 64, 65, 128, 256)
                                             for k in (2, 3, 4) if k <= n])
def test_the_master_s_share_balances_its_own_work_against_a_worker_s(agents, workers):
    """The share is the whole number of agents that brings the master's step, its agents plus its own work
    less a worker's (MASTER_WORK, in agent steps), closest to a worker's (its agents), found here by trying
    every one."""
    extra = MASTER_WORK[0] + MASTER_WORK[1] * agents
    candidates = range(1, agents - (workers - 1) + 1)
    best = min(candidates, key=lambda m: (abs(m + extra - (agents - m) / (workers - 1)), m))
    assert master_share(agents, workers) == best
    assert master_share(agents, 1) == agents


def _pair_structure():
    sims = [Simulator(n, "x.fmu") for n in ("a_controller", "a_plant", "leader")]
    connections = [Connection("leader", ("y",), "a_controller", ("u",)),
                   Connection("a_plant", ("y",), "a_controller", ("v",)),
                   Connection("a_controller", ("y",), "a_plant", ("u",))]
    return SystemStructure(sims, connections)


@pytest.mark.parametrize(
    "partition, message",
    [
        ([["a_controller"], ["a_plant"]],
         "partition: connection a_controller -> a_plant goes from worker 1 to worker 2, but a_controller steps first"),
        ([["leader", "a_plant"]], "connection a_controller -> a_plant goes from the master to worker 1"),
        ([["a_controller"], ["a_controller"]], "partition: a_controller is in worker 1 and worker 2"),
        ([["a_controller", "nobody"]], "partition: worker 1: no simulator 'nobody'"),
        ([[]], "partition: worker 1 has no simulators"),
        ([], "partition: give at least one worker's simulators"),
    ],
)
def test_a_partition_that_would_change_the_numbers_is_refused(partition, message):
    structure = _pair_structure()
    order = [s.name for s in structure.simulators]
    with pytest.raises(StructureError) as err:
        check_partition(structure, order, assign_owners(structure, order, partition))
    assert message in str(err.value)


@pytest.mark.parametrize(
    "workers, message",
    [
        (0, "simulation.workers: must be a whole number from 1 to the number of agents (4), got 0"),
        (5, "simulation.workers: must be a whole number from 1 to the number of agents (4), got 5"),
        (1.5, "simulation.workers: must be a whole number from 1 to the number of agents (4), got 1.5"),
        ("two", "simulation.workers: expected a number, got 'two'"),
    ],
)
def test_the_workers_field_is_validated(workers, message):
    raw = ring(4, 1).raw
    raw["simulation"]["workers"] = workers
    with pytest.raises(ScenarioError) as err:
        parse_scenario(raw, ROOT / "scenarios" / "paper_lozenge.toml")
    assert message in str(err.value)


@pytest.mark.parametrize(
    "workers, master_agents, message",
    [
        (2, 0, "simulation.master_agents: must be a whole number from 1 to 3 (the 4 agents less one for the worker), got 0"),
        (2, 4, "simulation.master_agents: must be a whole number from 1 to 3 (the 4 agents less one for the worker), got 4"),
        (3, 3, "simulation.master_agents: must be a whole number from 1 to 2 (the 4 agents less one for each of the 2 "
               "workers), got 3"),
        (2, 1.5, "simulation.master_agents: must be a whole number from 1 to 3"),
        (1, 5, "simulation.master_agents: must be a whole number from 1 to 4, got 5"),
        (2, "all", "simulation.master_agents: expected a number, got 'all'"),
    ],
)
def test_the_master_agents_field_is_validated(workers, master_agents, message):
    raw = ring(4, workers).raw
    raw["simulation"]["master_agents"] = master_agents
    with pytest.raises(ScenarioError) as err:
        parse_scenario(raw, ROOT / "scenarios" / "paper_lozenge.toml")
    assert message in str(err.value)


def test_a_workers_override_checks_master_agents_again(tmp_path, capsys):
    """master_agents = 3 suits 2 workers of 4 agents, not 4: the run stops with exit code 2 before it starts."""
    raw = ring(4, 2).raw
    raw["simulation"]["master_agents"] = 3
    path = tmp_path / "s.toml"
    path.write_text(tomlw.dumps(raw))
    code = main(["run", str(path), "--out", str(tmp_path / "x"), "--workers", "4"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert "--workers 4: with it, simulation.master_agents: must be a whole number from 1 to 1 (the 4 agents less one " \
           "for each of the 3 workers), got 3" in err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("cores, warned", [(1, True), (2, False)])
def test_more_processes_than_cores_is_warned_of_and_runs_the_same(tmp_path, capsys, monkeypatch, cores, warned):
    """workers = 2 on one core: the command says that the processes wait for each other's core, and runs."""
    import orchestrator.cli

    monkeypatch.setattr(orchestrator.cli, "available_cores", lambda: cores)
    path = tmp_path / "s.toml"
    path.write_text(tomlw.dumps(ring(2, 2, stop_time=0.02).raw))
    code = main(["run", str(path), "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    warning = ("auh-formation: warning: simulation.workers = 2 processes on 1 core: they step in lockstep and wait "
               "for each other's core; workers = 1 is likely faster here (the results are the same)")
    assert code == 0 and (warning in err) == warned and ("warning" in err) == warned
    assert (tmp_path / "x" / "results.csv").exists()
    assert_no_workers_left()


@pytest.mark.parametrize("flag, message", [
    ("0", "--workers 0: must be a whole number from 1 to the number of agents (2), got 0 (it replaces simulation.workers)"),
    ("3", "--workers 3: must be a whole number from 1 to the number of agents (2), got 3 (it replaces simulation.workers)"),
])
def test_the_workers_flag_is_checked_with_exit_2(tmp_path, capsys, flag, message):
    code = main(["run", str(ROOT / "scenarios" / "two_auh.toml"), "--out", str(tmp_path / "x"), "--workers", flag])
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize("workers", [1, 2])
def test_an_execution_runs_this_process_s_blas_on_one_thread_and_restores_it(workers):
    """OpenBLAS's threads spun on the cores the workers step on (N = 64: 1.13x of one process with
    them, 0.62x without); the limit holds while the execution is open, then the caller's is back."""
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads():
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    form = prepare(ring(4, workers, stop_time=0.02))
    with threadpool_limits(limits=2, user_api="blas"):
        assert blas_threads() and set(blas_threads()) == {2}
        with execution_of(form) as execution:
            execution.initialize()
            assert execution.run(2).completed
            assert set(blas_threads()) == {1}
        assert set(blas_threads()) == {2}
    assert_no_workers_left()
