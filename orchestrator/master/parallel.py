"""ParallelExecution: the simulators of a system structure stepped in K worker processes.

The same life cycle and interface as :class:`~orchestrator.master.execution.Execution`::

    partition = [["a_controller", "a_plant"], ["b_controller", "b_plant"]]
    with ParallelExecution(structure, FixedStepAlgorithm(0.01, "gauss-seidel"), partition) as execution:
        execution.initialize(check)
        execution.add_observer(recorder)
        outcome = execution.run(steps=1000)

Each worker (a ``spawn`` process) loads the FMUs of its simulators with fmpy through
:class:`~orchestrator.master.slave.Slave`; the master process keeps the simulators of no
worker (a formation's master steps a share of the agents itself, see
:func:`orchestrator.runner.execution_of`) and evaluates the functions. Per macro step ``k``:

1. the master calculates the functions from the outputs at ``t_k`` and writes their
   outputs (with a "set me" flag) into shared memory; a function that splits by rows
   (:meth:`~orchestrator.master.functions.Function.split`) it calculates for its own
   simulators only, and each worker calculates its rows at the start of its step (D68);
   where its own simulators take their rows through binary inputs, it only reports and
   flags here and computes its rows right after step 2's ring (D70);
2. it rings each worker's ``go`` semaphore (:class:`_Bell`); every worker steps its simulators in the global
   order (Gauss-Seidel or Jacobi, :func:`~orchestrator.master.algorithm.step_simulators`),
   reading the outputs of other processes at ``t_k`` from shared memory, and then
   *publishes* its outputs at ``t_{k+1}`` (a worker whose inputs the master's rows read: after the
   master's ``rows`` bell, which it rings once it computed them after the ring);
3. meanwhile the master runs the observers at ``t_k`` (deferred from the end of step
   ``k - 1``: its own simulators have not stepped yet, and the workers publish into the
   other slot), then steps its own simulators the same way and reads their function inputs
   for step ``k + 1`` (:class:`_Prefetched`);
4. each worker rings its ``done`` semaphore, with a letter (a message on its pipe, written
   after the ring) when the step failed or its FMUs logged; until then the master completes
   the observations of ``t_k`` (their ``complete()``: formatting and writing a row, D71), and
   what a step leaves of them at the start of the next one.

Waiting for a ring, a process polls the semaphore for up to :data:`SPIN_TIMEOUT` before it
blocks, when there are no more processes than cores it may run on (docs/deviations.md D53); a blocked one
looks every :data:`ALIVE_CHECK` s whether the other side still lives (D66). Commands other
than a step are pickled messages on the pipe, each announced by a ring of ``go`` with a letter.

Shared memory holds one slot per published block (one ``fmi2GetReal`` per block and
step): the outputs another process reads through a connection (two slots, ``t_k`` and
``t_{k+1}``, since the owner writes the new one while the others read the old one), the
revision counters of the function inputs, and the blocks the observers asked for with
:meth:`ParallelExecution.block` before :meth:`ParallelExecution.run` (two slots: they are read
while the workers step). It also holds the functions' ports themselves
(:meth:`~orchestrator.master.functions.Function.place`): a worker publishes a function input
straight into its port, when its revision counter moved (as one process reads it), and its
simulators read a function output from its port when the master flagged it, so the master
copies neither way (a connection that declares an OSMP binary variable moves through it: the
owner copies the FMU's buffer into the port, or hands the FMU the port's address, valid in the
owner's process). When the execution closes, the ports move back into memory of their own.
The master reads its own blocks that the observers of ``t_{k+1}`` read at the end of step
``k``, while the workers publish theirs, and before a completed run's last observation every
worker publishes every block once more. An observer that fails while the workers step ends
the run inside that step (``Outcome.mid_step``).

The numbers equal one process bit for bit when every connection between two processes
comes from a simulator that steps *later* in the order than its target (it then reads the
``t_k`` value in one process too, and at initialization the value before propagation);
other partitions are refused with :class:`~orchestrator.master.structure.StructureError`.
Occasional reads (:meth:`~ParallelExecution.value`, blocks asked for during
:meth:`~ParallelExecution.initialize`) are messages to the worker. Workers ignore SIGINT (the master
stops them between steps) and are always shut down: leaving the ``with`` block sends them
the quit byte, then terminates (and kills) any that do not exit; a worker whose master died
ends by itself.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import pickle
import select
import signal
import sys
import time as wallclock
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import wait
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path

import numpy as np

from .algorithm import (FixedStepAlgorithm, binary_block, block_of, calculate_functions, propagate,
                        resolve_connections, resolve_functions, step_simulators)
from .execution import (SINGLE_THREADED_BLAS, ExecutionBase, IntegerSource, available_cores, exit_initialization,
                        instantiate, read_descriptions, resolve_descriptions, temporary_environment)
from .slave import BinaryBlock, SimulationError, Slave, exit_skipping_library_teardown, unpack
from .structure import StructureError, SystemStructure

MASTER = -1  # owner index of the master process's simulators
QUIT = b"q"
SHUTDOWN_TIMEOUT = 10.0  # s a worker gets to free its instances after the quit byte
#: s a process polls for the other side of a step's hand-shake before it blocks in the kernel (when
#: there are no more processes than cores): a process that sleeps between the steps wakes up late, and
#: on a VM whose vCPUs the host pauses for milliseconds a 2-ms poll (until stop 23) still blocked in
#: one step in 15-50 and stalled the next ones (D53)
SPIN_TIMEOUT = 0.05
#: s between two looks at whether the other side of a blocked hand-shake still lives (D66)
ALIVE_CHECK = 0.05
#: whether a semaphore wait with a time-out blocks in the kernel: macOS has no ``sem_timedwait``, and
#: CPython's stand-in sleeps up to 20 ms between tries, so there a blocked wait naps :data:`NAP` between
#: tries itself (D66)
TIMED_WAIT = sys.platform != "darwin"
NAP = 0.0002  # s
#: s, how long one process pauses at one point of a step where another one may be reading or writing the
#: shared memory (0: never, the default). For tests: a late process makes a race between the processes
#: visible, as results that no longer equal one process's. The pauses take turns (:class:`_Pauses`)
DELAY = 0.0
#: points of a step at which the master and a worker pause (the calls of their ``_Pauses`` in a step)
MASTER_POINTS, WORKER_POINTS = 8, 5
#: a folder (None: off), read when an execution is made: each process then time-stamps the start and the
#: points of every step (and the master the arrival of the answers) and writes them there as
#: ``trace-<process>.json`` when it ends, ``[[k, point, perf_counter s], ...]`` (point -1 the start of step k,
#: -2 the master's answers in); ``benchmarks/bench_step.py`` reads them
TRACE: str | None = None


class _Pauses:
    """A process's pauses of :data:`DELAY`: at step ``k`` process ``k % processes`` (0 the master, ``w + 1``
    worker ``w``) pauses at its point ``(k // processes) % points``, so that within ``processes * points``
    steps each process has been late at each of its ``points`` once while the others ran on. :meth:`step`
    starts a step; each call is the next point. Nothing if ``delay`` is 0 and there is no ``folder``
    (a comparison a call).

    With a ``folder`` (:data:`TRACE`) it also time-stamps the start of each step and each point, and
    :meth:`write` puts them there.
    """

    def __init__(self, delay: float, me: int, processes: int, points: int, folder: str | None = None):
        self.delay, self.me, self.processes, self.points, self.folder = delay, me, processes, points, folder
        self.trace = [] if folder else None
        self.active = delay > 0 or self.trace is not None
        self.k, self.point, self.at = -1, 0, -1  # the step, its next point, the one to pause at (-1: none)

    def step(self, k: int) -> None:
        if self.active:
            self.k, self.point = k, 0
            if self.trace is not None:
                self.trace.append((k, -1, wallclock.perf_counter()))
            if self.delay > 0:
                late = k % self.processes
                self.at = (k // self.processes) % self.points if late == self.me else -1

    def __call__(self) -> None:
        if self.active:
            if self.trace is not None:
                self.trace.append((self.k, self.point, wallclock.perf_counter()))
            if self.point == self.at:
                wallclock.sleep(self.delay)
            self.point += 1

    def answered(self) -> None:
        """The master has every worker's answer to the step (a time stamp when tracing)."""
        if self.trace is not None:
            self.trace.append((self.k, -2, wallclock.perf_counter()))

    def write(self) -> None:
        """The time stamps into ``folder/trace-<process>.json``; never raises (a measurement's: an
        unwritable folder loses them only)."""
        if self.trace:
            try:
                Path(self.folder, f"trace-{self.me}.json").write_text(json.dumps(self.trace))
            except OSError:
                pass


class _Bell:
    """One direction of a step's hand-shake: a semaphore that one process rings and the other waits
    for, and a second one that says a ring comes with a letter, a message on the pipe (D66). A round
    trip costs 0.3 us where a byte each way on a pipe costs 13.5 us.

    The master rings a worker's ``go`` bell for every step, and with a letter for every command; the
    worker rings its ``done`` bell after every step, with a letter when the step has a message (a
    failure, FMU logs). The letter is written after the ring and read once rung, so a message larger
    than the pipe holds flows while it is written. A third bell, ``rows``, never has letters: the
    master rings it once for each step it rang a worker for whose inputs its rows of a split exchange
    read (D70).
    """

    def __init__(self, semaphore, letters):
        self.semaphore, self.letters = semaphore, letters

    def ring(self, letter: bool = False) -> None:
        if letter:  # first: the other side, woken by the ring, must see it
            self.letters.release()
        self.semaphore.release()

    def rung(self) -> bool:
        """Whether it rang, without waiting (the ring is taken)."""
        return self.semaphore.acquire(False)

    def letter(self) -> bool:
        """After a ring was waited for: whether it came with a letter (then read it from the pipe)."""
        return self.letters.acquire(False)

    def wait(self, spin: float, alive: Callable[[], bool]) -> bool:
        """Wait for a ring: poll for up to ``spin`` s, then block, asking ``alive()`` every
        :data:`ALIVE_CHECK` s. True when rung; False when ``alive()`` answered False first."""
        acquire = self.semaphore.acquire
        if acquire(False):
            return True
        if spin > 0:
            deadline = wallclock.perf_counter() + spin
            while wallclock.perf_counter() < deadline:
                if acquire(False):
                    return True
        while not self._acquire_within(ALIVE_CHECK):
            if not alive():
                return acquire(False)
        return True

    def _acquire_within(self, seconds: float) -> bool:
        """A ring within ``seconds``, blocked in the kernel (:data:`TIMED_WAIT`) or napping :data:`NAP`
        between tries."""
        if TIMED_WAIT:
            return self.semaphore.acquire(True, seconds)
        deadline = wallclock.monotonic() + seconds
        while not self.semaphore.acquire(False):
            if wallclock.monotonic() >= deadline:
                return False
            wallclock.sleep(NAP)
        return True


def _spin(conns, seconds: float) -> list:
    """Poll ``conns`` without sleeping until one is readable or ``seconds`` have passed; the readable
    ones (``[]`` after the time-out). A ``select.poll`` of the descriptors costs 0.5 us a round where
    ``Connection.poll`` costs 4 and ``multiprocessing.connection.wait`` 10 (it builds a selector)."""
    if seconds <= 0:
        return []
    if not hasattr(select, "poll"):  # Windows: the connections' own poll
        return _spin_connections(conns, seconds)
    poller, by_descriptor = select.poll(), {}
    for conn in conns:
        by_descriptor[conn.fileno()] = conn
        poller.register(conn.fileno(), select.POLLIN)
    deadline = wallclock.perf_counter() + seconds
    while True:
        ready = poller.poll(0)  # a closed pipe answers POLLHUP: the reader meets the end of file
        if ready:
            return [by_descriptor[fd] for fd, _ in ready]
        if wallclock.perf_counter() >= deadline:
            return []


def _spin_connections(conns, seconds: float) -> list:
    deadline = wallclock.perf_counter() + seconds
    while wallclock.perf_counter() < deadline:
        ready = [conn for conn in conns if _readable(conn)]
        if ready:
            return ready
    return []


def _readable(conn) -> bool:
    try:
        return conn.poll()
    except OSError:  # a broken pipe (Windows raises here): readable, the reader meets the end
        return True


# -- the shared-memory layout ------------------------------------------------------
@dataclass
class Entry:
    """One published block (or one function output) in shared memory.

    ``kind``: ``"Real"`` / ``"Integer"`` (outputs published by ``owner`` after every step) or
    ``"input"`` (values the master writes into ``owner``'s simulator, with a set flag: after them,
    or at ``flag_at`` when they are a function's port).
    ``slots``: 2 for a block read through a connection while its owner steps, else 1.
    ``gate``: the Integer revision counter: the owner publishes only when it moved (a function
    input's port, or a block only gated function inputs read).
    ``binary``: the prefix of the FMU's OSMP-style pointer variables standing for the block (a
    function connection that declares one); the owner then copies the FMU's buffer into the
    slot, or hands the FMU the slot's address (valid in the owner's process, where it is mapped).
    """

    owner: int
    simulator: str
    names: tuple[str, ...]
    kind: str
    slots: int = 1
    gate: str | None = None
    ungated: bool = False
    every: int = 1  # published after the steps k with k % every == 0 (and at the end of a run)
    offset: int = 0
    binary: str | None = None  # the owner moves it through this OSMP binary variable of its FMU
    #: the values are a slice of a function's port, placed in shared memory (``offset`` points into
    #: it): the owner publishes into the port, or its FMU reads the port, and the master copies nothing
    port: bool = False
    flag_at: int = 0  # an input entry's set flag, when its values are a port

    @property
    def size(self) -> int:
        """Values of shared memory it takes besides a port's."""
        if self.port:
            return 1 if self.kind == "input" else 0
        return len(self.names) * self.slots + (1 if self.kind == "input" else 0)

    def views(self, data: np.ndarray) -> list[np.ndarray]:
        n = len(self.names)
        return [data[self.offset + i * n:self.offset + (i + 1) * n] for i in range(self.slots)]

    @property
    def flag_index(self) -> int:
        """Where an input entry's set flag is in the shared memory's values."""
        return self.flag_at if self.port else self.offset + len(self.names)

    def flag(self, data: np.ndarray) -> np.ndarray:
        return data[self.flag_index:self.flag_index + 1]


def _open_shared(size: int, name: str | None = None) -> tuple[SharedMemory, np.ndarray]:
    """The shared memory and its float64 view. The view holds an export of the mapping, so the mapping
    cannot be unmapped while any view of it lives (``np.ndarray(buffer=...)`` would not pin it)."""
    memory = SharedMemory(name=name, create=name is None, size=max(8 * size, 8))
    return memory, np.frombuffer(memory.buf, dtype=np.float64, count=size)


#: shared memory that could not be closed because a view of it outlived its execution: kept mapped
#: (and out of the garbage collector's reach) rather than unmapped under that view
_LINGERING: list[SharedMemory] = []


def _close_shared(memory: SharedMemory) -> None:
    try:
        memory.close()
    except BufferError:
        _LINGERING.append(memory)


class _Clock:
    """Which slot holds the values of now: ``k`` completed steps -> slot ``k % 2``."""

    def __init__(self):
        self.k = 0


class SharedBlock:
    """A block of another process, read from (or, for a function output, written to) shared memory.

    Same use as :class:`~orchestrator.master.slave.RealBlock`: ``get(t)``, ``values``, ``set(t, values)``.
    """

    def __init__(self, entry: Entry, clock: _Clock, failed: Callable[[], str | None], data: np.ndarray | None = None):
        self.entry, self.names, self.n, self.simulator = entry, list(entry.names), len(entry.names), entry.simulator
        self.in_place = entry.port  # its values are a function's port (see Entry.port)
        self._clock, self._failed = clock, failed
        self._views = self._flag = None
        if data is not None:
            self.bind(data)

    def bind(self, data: np.ndarray) -> None:
        """Point at the slots in ``data`` (once the shared memory exists)."""
        self._views = self.entry.views(data)
        self._flag = self.entry.flag(data) if self.entry.kind == "input" else None

    def unbind(self) -> None:
        """Let go of the shared memory (its execution closed): a later read fails with the reason."""
        self._views = self._flag = None

    @property
    def values(self) -> np.ndarray:
        return self._views[self._clock.k % len(self._views)]

    def get(self, t: float) -> np.ndarray:
        problem = self._failed() if self._views is not None else "its execution is closed"
        if problem:  # after a failure the slots may hold half a step: never hand them out
            raise SimulationError(f"{self.simulator}: no values at t = {t:.6g} s ({problem})", self.simulator, t)
        return self._views[self._clock.k % len(self._views)]

    def set(self, t: float, values: np.ndarray | None = None) -> None:
        if values is not None and not self.in_place:
            self._views[0][:] = values
        self._flag[0] = 1.0


class SharedInteger(SharedBlock):
    """An Integer of another process: ``read(t) -> int``."""

    def __call__(self, t: float) -> int:
        return int(self.get(t)[0])


class _Periodic:
    """Things done every ``every`` steps, grouped by period: a step touches only those due."""

    def __init__(self):
        self.groups: dict[int, list] = {}

    def add(self, every: int, item) -> None:
        self.groups.setdefault(every, []).append(item)

    def all(self) -> list:
        return [item for items in self.groups.values() for item in items]

    def due(self, k: int):
        """The items due after ``k`` steps (``k % every == 0``)."""
        for every, items in self.groups.items():
            if k % every == 0:
                yield from items


class _Publisher:
    """Copies one block of an own simulator into its shared slot after a step (when it is due)."""

    def __init__(self, entry: Entry, source, data: np.ndarray, revision=None):
        self.views, self.source, self.revision, self.seen = entry.views(data), source, revision, None

    def __call__(self, k: int, t: float) -> None:
        if self.revision is not None:  # gated: read only when the counter moved (one process does the same)
            count = self.revision(t)
            if count == self.seen:
                return
            self.seen = count
        self.views[k % len(self.views)][:] = self.source.get(t)


class _SetInput:
    """A function output for an own simulator: set it before the step when the master flagged it.

    A :class:`BinaryBlock` target whose buffer is the slot itself is attached at the first
    flag; from then on the FMU reads the slot at each doStep and a flag costs nothing.
    """

    def __init__(self, entry: Entry, data: np.ndarray, target):
        self.values, self.flag, self.target = entry.views(data)[0], entry.flag(data), target
        self.binary, self.attached = isinstance(target, BinaryBlock), False

    def __call__(self, t: float) -> None:
        if self.flag[0]:
            self.flag[0] = 0.0
            if not self.binary:
                self.target.set(t, self.values)
            elif not self.attached:  # before, the FMU keeps its Real inputs' values
                self.target.attach(t)
                self.attached = True


class _SharedTransfers:
    """The inputs and outputs of one function that other processes move through the function's ports in
    shared memory, read and flagged with one numpy call each per step instead of one call per port.

    An input qualifies when its values are the port itself (a worker publishes into it) and a revision
    counter in shared memory gates it: its port changed when the counter differs from the one seen last
    (every port at the first read), as :class:`~orchestrator.master.algorithm._FunctionInput` decides one
    at a time. An output qualifies when its target reads the port itself: writing it is raising the
    target's set flag. At N = 64 on 2 processes that is 35 inputs and 35 outputs a step.
    """

    def __init__(self, inputs: list, outputs: list, data: np.ndarray, clock: _Clock):
        self.inputs, self.outputs, self.data, self.clock = inputs, outputs, data, clock
        self.output_ports = frozenset(o.port for o in outputs)
        self.ports = [i.port for i in inputs]
        # a counter's slot at k completed steps: k % slots (SharedBlock.get), by the parity of k
        counters = [i.revision.entry for i in inputs]
        self.counter_at = [np.array([e.offset + parity % e.slots for e in counters], dtype=np.intp) for parity in (0, 1)]
        self.seen = np.full(len(inputs), np.nan)  # nan: differs from every count
        self.flags = np.array([o.target.entry.flag_index for o in outputs], dtype=np.intp)

    @classmethod
    def of(cls, inputs: list, outputs: list, data: np.ndarray, clock: _Clock) -> "_SharedTransfers":
        def shared(x):
            return isinstance(x, SharedBlock) and x.in_place

        movable_inputs = [i for i in inputs if i.in_place and shared(i.source) and isinstance(i.revision, SharedInteger)]
        movable_outputs = [o for o in outputs if o.binary is None and o.in_place and shared(o.target)]
        return cls(movable_inputs, movable_outputs, data, clock)

    def read(self, t: float) -> list[str]:
        """The ports that changed since the last read (as each input's own call would answer)."""
        if not self.ports:
            return []
        self.inputs[0].source.get(t)  # after a failure, or once closed: the error one input would raise
        counts = self.data[self.counter_at[self.clock.k % 2]]
        moved = counts != self.seen
        self.seen[:] = counts  # (the same as taking the moved ones: the others are equal)
        if moved.all():  # (an adaptive exchange, every step)
            return self.ports
        return [self.ports[i] for i in np.flatnonzero(moved)]

    def write(self, t: float, written) -> None:
        """Flag the outputs whose port the calculation wrote (``None``: every port)."""
        if written is None or self.output_ports.issubset(written):  # (an adaptive exchange: every port)
            self.data[self.flags] = 1.0
        elif written:
            chosen = [at for o, at in zip(self.outputs, self.flags.tolist()) if o.port in written]
            self.data[chosen] = 1.0


class _SplitCalculation:
    """A split function as the parallel master calculates it (D68): its own rows only (``own``, or none);
    each worker calculates its rows at the start of its step when the master raised one of their flags,
    which happens for the outputs this calculation reports, as the whole function would report them.

    With ``after_ring`` (D70) the calculation only reports, and the master computes its rows in
    :meth:`finish`, once it has rung the workers: its own simulators read them only when they step.
    """

    def __init__(self, function, own, after_ring: bool = False):
        self.function, self.own, self.period, self.name = function, own, function.period, function.name
        self.after_ring, self.due = after_ring, False

    def calculate(self, t: float, changed=None):
        if not self.after_ring:
            return self.function.calculate_part(self.own, changed)
        self.due = self.function.part_due(changed)
        return self.function.reports(changed) if self.due else ()

    def finish(self) -> None:
        """The master's rows, if the last :meth:`calculate` left them to compute."""
        if self.due:
            self.due = False
            self.own()


class _Prefetched:
    """A function input from one of the master's own simulators, read as soon as that simulator
    has stepped (while the workers still step); the next calculation takes what it read.

    Nothing of this process steps in between, so the port holds what the calculation would have
    read; without a prefetch (the first step) the calculation reads it itself.
    """

    def __init__(self, inner):
        self.inner, self.source, self.port, self.revision = inner, inner.source, inner.port, inner.revision
        self.read = None  # what the prefetch answered (the port changed), until the calculation takes it

    def prefetch(self, t: float) -> None:
        self.read = self.inner(t)

    def __call__(self, t: float) -> bool:
        if self.read is None:
            return self.inner(t)
        changed, self.read = self.read, None
        return changed


# -- one process's share of the system ---------------------------------------------
class _Partition:
    """The simulators one process owns, stepped as the one-process algorithm would step them.

    Used by the workers and by the master for its own simulators; the blocks of simulators
    other processes own are :class:`_Fixed` values during propagation and :class:`SharedBlock`
    slots once :meth:`attach` laid them out.
    """

    def __init__(self, structure: SystemStructure, names: list[str], descriptions: dict, log=None):
        self.structure, self.order = structure, [s.name for s in structure.simulators if s.name in set(names)]
        self.slaves: dict[str, Slave] = {}
        folders = {}
        for name in self.order:
            path = Path(structure.simulator(name).fmu)
            if path not in folders:
                folders[path] = unpack(path)
            self.slaves[name] = Slave(name, descriptions[path], folders[path], log)
        self.publishers, self.inputs, self.incoming = _Periodic(), [], {}
        self.parts: list[tuple] = []  # (this process's rows of a split function, the flags of their outputs)
        self.data = None
        self.pause = _Pauses(0.0, 0, 1, 1)  # between the phases of a step (DELAY)

    def block(self, simulator: str, variables, binary: str | None = None, every: int = 1):
        """An own simulator's Real block, or (``binary``) the OSMP binary output standing for it
        (``every`` as for :func:`~orchestrator.master.algorithm.block_of`)."""
        return block_of(self.slaves[simulator], variables, binary, every=every)

    def enter_initialization(self, t0: float, wanted: list[tuple[str, tuple]]) -> dict:
        """Instantiate, set the initial values, enter Initialization Mode; the values of ``wanted``
        own blocks (read by other processes during propagation, so before it)."""
        instantiate(self.slaves.values(), t0)
        for name in self.order:
            values = self.structure.simulator(name).initial_values
            if values:
                self.slaves[name].set_parameters(dict(values), t0)
        for name in self.order:
            self.slaves[name].enter_initialization(t0)
        return {key: self.block(*key).get(t0).copy() for key in wanted}

    def propagate(self, t0: float, remote_values: dict) -> None:
        """The one-process propagation restricted to the own simulators; other processes' blocks
        hold their values before propagation (``remote_values``)."""
        init = {key: _Fixed(values) for key, values in remote_values.items()}
        incoming = resolve_connections(self.structure, lambda s, v: init[(s, tuple(v))] if s not in self.slaves
                                       else self.block(s, v), self.order)
        propagate(self.order, incoming, t0)

    def exit_initialization(self, t0: float, names=None) -> None:
        """Leave Initialization Mode: ``names`` (default: all own simulators) still in it, in order."""
        exit_initialization([self.slaves[name] for name in (self.order if names is None else names)], t0)

    def attach(self, data: np.ndarray, entries: list[Entry], owner: int, clock: _Clock) -> None:
        """Resolve the stepping data path over the shared slots of ``entries``."""
        self.data = data
        by_key = {(e.simulator, e.names, e.kind): e for e in entries if not e.port}

        def block(simulator, variables):
            if simulator in self.slaves:
                return self.block(simulator, variables)
            return SharedBlock(by_key[(simulator, tuple(variables), "Real")], clock, lambda: None, data)

        def binary(simulator, prefix, variables):  # a pointer is valid in its own process only
            return binary_block(self.slaves[simulator], prefix, list(variables)) if simulator in self.slaves else None

        self.incoming = resolve_connections(self.structure, block, self.order, binary)
        self.publishers, self.inputs = _Periodic(), []
        for e in entries:
            if e.owner != owner:
                continue
            slave = self.slaves[e.simulator]
            if e.kind == "input":
                self.inputs.append(_SetInput(e, data, block_of(slave, e.names, e.binary, e.views(data)[0])))
            elif e.kind == "Integer":
                (name,) = e.names  # an Integer entry holds one variable (a revision counter)
                self.publishers.add(e.every, _Publisher(e, IntegerSource(slave.integer_reader(name)), data))
            else:
                gate = slave.integer_reader(e.gate) if e.gate else None
                source = self.block(e.simulator, e.names, binary=e.binary, every=e.every)
                self.publishers.add(e.every, _Publisher(e, source, data, gate))

    def bind_parts(self, parts: list[tuple]) -> None:
        """Bind the split functions' rows this process computes (:meth:`ParallelExecution._split_functions`)
        to the shared memory: ``(part, [(offset, shape) of each of its matrices], flag indices)``."""
        self.parts = [(part.bind(*[self.data[at:at + math.prod(shape)].reshape(shape) for at, shape in places]),
                       np.array(flags, dtype=np.intp)) for part, places, flags in parts]

    def step(self, method: str, k: int, t: float, h: float) -> None:
        for part, flags in self.parts:
            if self.data[flags].any():  # the master wrote some of these outputs: this process's rows, now
                part()
        self.pause()
        for set_input in self.inputs:
            set_input(t)
        self.pause()
        step_simulators(method, self.order, self.incoming, self.slaves, t, h)

    def publish(self, k: int, t: float, flush: bool = False) -> None:
        """Copy the blocks due at step ``k`` (all of them if ``flush``) into their slots."""
        for publisher in self.publishers.all() if flush else self.publishers.due(k):
            publisher(k, t)

    def recheck_pointers(self, t: float) -> None:
        """:meth:`~orchestrator.master.slave.Slave.recheck_pointers` of every simulator of this process."""
        for slave in self.slaves.values():
            slave.recheck_pointers(t)

    def close(self) -> None:
        for slave in self.slaves.values():
            slave.close()


@dataclass
class _Fixed:
    """A block with given values (another process's output during propagation)."""

    values: np.ndarray

    def get(self, t: float) -> np.ndarray:
        return self.values


# -- the worker process --------------------------------------------------------------
@dataclass
class _Plan:
    """What a worker needs to know (pickled to it once)."""

    index: int
    names: list[str]
    structure: SystemStructure
    fmus: list[Path]  # read by the worker (faster than pickling the descriptions)
    method: str
    start: float
    h: float
    log: bool
    spin: float = 0.0  # s, see SPIN_TIMEOUT
    delay: float = 0.0  # s, see DELAY
    processes: int = 2  # the master and the workers
    trace: str | None = None  # see TRACE


def _worker_main(plan: _Plan, conn, go: _Bell, done: _Bell, rows: _Bell) -> None:
    """A worker: serve the master's commands and steps (rung on the ``go`` semaphore, answered on
    ``done``, D66; before it publishes a step, waiting for ``rows`` if the master said so, D70) until
    the quit byte or the master's end; then the process ends without the C
    libraries' destructors (:func:`exit_skipping_library_teardown`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group; the master decides
    logs: list = []
    log = (lambda instance, status, text: logs.append((instance, status, text))) if plan.log else None
    state = {"partition": None, "memory": None}
    try:
        if _answer(conn, "load", plan, logs, lambda: state.update(partition=_Partition(
                plan.structure, plan.names, read_descriptions(plan.fmus), log))):
            _serve(plan, conn, go, done, rows, state, logs)
    except (EOFError, BrokenPipeError):
        pass  # the master is gone
    finally:
        if state["partition"] is not None:
            state["partition"].close()
            state["partition"].data, state["partition"].parts = None, []
        if state["memory"] is not None:
            _close_shared(state["memory"])
    exit_skipping_library_teardown(0)


def _serve(plan: _Plan, conn, go: _Bell, done: _Bell, rows: _Bell, state: dict, logs: list) -> None:
    partition, clock, parent = state["partition"], _Clock(), multiprocessing.parent_process()
    waits_for_rows = False  # whether the master's rows of a split exchange read this worker's inputs (D70)
    pause = partition.pause = _Pauses(plan.delay, plan.index + 1, plan.processes, WORKER_POINTS, plan.trace)
    master_alive = parent.is_alive if parent is not None else (lambda: True)  # (None: served in-process, tests)

    def attach(name, entries, size, parts, master_reads):
        nonlocal waits_for_rows
        waits_for_rows = master_reads
        state["memory"], data = _open_shared(size, name)
        partition.attach(data, entries, plan.index, clock)
        partition.bind_parts(parts)
        partition.publish(0, plan.start)

    def now():
        return plan.start + clock.k * plan.h

    def step() -> bool:
        """Step ``k``; False if the master is gone."""
        k = clock.k
        t = plan.start + k * plan.h
        pause.step(k)
        pause()
        answer = _attempt("step", plan, lambda: partition.step(plan.method, k, t, plan.h))  # (two points inside)
        # the master computes its rows of t_k from this worker's inputs while it steps: publish new ones
        # only after its bell, rung once a step (D70; a failed step takes it too, to stay in step)
        if waits_for_rows and not rows.wait(plan.spin, master_alive):
            return False
        if answer[0] == "ok":
            clock.k = k + 1
            pause()
            answer = _attempt("publish", plan, lambda: partition.publish(k + 1, t + plan.h))
        pause()
        if answer[0] == "ok" and not logs:
            done.ring()
        else:
            done.ring(letter=True)
            _reply(conn, answer, logs)
        return True

    while True:
        if not go.wait(plan.spin, master_alive):
            return  # the master is gone
        if not go.letter():  # rung without a letter: a step
            if not step():
                return
            continue
        message = conn.recv_bytes()
        if message == QUIT:
            pause.write()
            return
        else:
            command, *args = pickle.loads(message)
            call = {"attach": lambda: attach(*args),  # the end of a run: every block published, and then
                    "flush": lambda: partition.publish(clock.k, now(), True),  # (completed) every fixed pointer
                    "recheck": lambda: partition.recheck_pointers(now())}.get(  # checked once more
                command, lambda: _COMMANDS[command](partition, *args))
            _answer(conn, command, plan, logs, call)


def _answer(conn, what: str, plan: _Plan, logs: list, call) -> bool:
    """Run ``call`` and answer its result or its failure (:func:`_attempt`). True if it succeeded."""
    answer = _attempt(what, plan, call)
    _reply(conn, answer, logs)
    return answer[0] == "ok"


def _attempt(what: str, plan: _Plan, call) -> tuple:
    """Run ``call``: ``("ok", result)``, or ``("error", what, text, instance, time)``."""
    try:
        return "ok", call()
    except SimulationError as err:
        return "error", what, str(err), err.instance, err.time
    except Exception as err:  # a bug must reach the master as a message, not kill the worker silently
        return ("error", what, f"worker {plan.index + 1}: {what} failed: {type(err).__name__}: {err}", plan.names[0],
                math.nan)


def _reply(conn, message: tuple, logs: list) -> None:
    conn.send_bytes(pickle.dumps((*message, list(logs))))
    logs.clear()


_COMMANDS = {
    "enter": lambda p, t0, wanted: p.enter_initialization(t0, wanted),
    "propagate": lambda p, t0, values: p.propagate(t0, values),
    "exit": lambda p, t0, names=None: p.exit_initialization(t0, names),
    "values": lambda p, simulator, names: p.block(simulator, names).values.copy(),
    "get": lambda p, simulator, names, t: p.block(simulator, names).get(t).copy(),
    "value": lambda p, simulator, name, t: p.slaves[simulator].get(name, t),
}


# -- the master ----------------------------------------------------------------------
class WorkerError(SimulationError):
    """A worker process died or broke the protocol."""


class _RemoteBlock:
    """A block of a worker asked for during initialization: read by a message (occasional reads)."""

    def __init__(self, execution: "ParallelExecution", simulator: str, names: list[str]):
        self.execution, self.simulator, self.names, self.n = execution, simulator, names, len(names)

    @property
    def values(self) -> np.ndarray:
        return self.execution._ask(self.simulator, "values", self.simulator, self.names)

    def get(self, t: float) -> np.ndarray:
        return self.execution._ask(self.simulator, "get", self.simulator, self.names, t)


class ParallelExecution(ExecutionBase):
    """Runs a :class:`SystemStructure` over worker processes (see the module docstring).

    Parameters
    ----------
    structure : SystemStructure
    algorithm : FixedStepAlgorithm
        Its ``order`` (default: the structure's) is the global stepping order.
    partition : list of list of str
        The simulators of each worker (at least one worker); the others stay in the master.
    descriptions : dict, optional
        ModelDescription per FMU path (read from the FMUs if not given).
    log : callable, optional
        ``log(instance, status, message)`` for every FMU log message (a worker's arrive
        with its next answer, so messages of different workers may interleave differently
        from one process).
    """

    def __init__(self, structure: SystemStructure, algorithm: FixedStepAlgorithm, partition, descriptions=None,
                 log=None):
        structure.check()
        self.structure, self.algorithm, self.log = structure, algorithm, log
        self.order = list(algorithm.order) if algorithm.order else [s.name for s in structure.simulators]
        if sorted(self.order) != sorted(s.name for s in structure.simulators):
            raise StructureError(f"algorithm order {self.order} must name every simulator once")
        self.owner = assign_owners(structure, self.order, partition)
        check_partition(structure, self.order, self.owner)
        self.partition = [list(names) for names in partition]
        self.descriptions = resolve_descriptions(structure, descriptions)
        self.variables_of = {s.name: {v.name: v for v in self.descriptions[Path(s.fmu)].modelVariables}
                             for s in structure.simulators}
        self.observers: list = []
        self.processes: list = []
        self.conns: list = []
        self._go: list[_Bell] = []  # per worker: rung for each step and after each command (D66)
        self._done: list[_Bell] = []  # per worker: rung by it after each step
        self._rows: list[_Bell] = []  # per worker: rung after the master computed its rows of a step (D70)
        self.pending: set[int] = set()  # workers owing the answer to a step
        self._rung: dict[int, bool] = {}  # of those, whose ring was taken: whether a letter is still to be read
        self.local: _Partition | None = None
        self.entries: dict[tuple, Entry] = {}
        self.proxies: list[SharedBlock] = []
        self.clock = _Clock()
        self.memory = self.data = None
        self.failure: str | None = None
        self.initialized = False
        self._deferred = None  # the observation (k, t) that the next step runs (see _step)
        self._prefetch: list = []  # (function, its _Prefetched inputs)
        self._prefetch_late: list = []  # (function, its _Prefetched inputs a worker's rows read: after the step)
        self._observed = _Periodic()  # own blocks the observers asked for, read ahead (_step)
        self._placed: list = []  # the functions whose ports are in the shared memory
        # split function -> (the master's part of it or None, whether it comes after the ring, D70), _split_functions
        self._own_rows: dict = {}
        self._late_ports: dict = {}  # split function -> the master's input ports a worker's part reads
        self._after_ring: list = []  # the _SplitCalculations whose master rows come after the workers' ring
        self._rows_readers: frozenset = frozenset()  # the workers whose inputs those rows read: they wait for them
        self._rows_owed: set[int] = set()  # of those, the ones rung for the current step and not yet rung rows
        self._flushed_at: int | None = None  # the step the workers last published everything at
        self.functions: list = []
        self._prefetch_failure: SimulationError | None = None
        # this process and the workers each on a core of their own: poll, do not sleep, between steps
        self.spin = SPIN_TIMEOUT if len(self.partition) + 1 <= available_cores() else 0.0
        # DELAY and TRACE are read when the execution is made (tests and bench_step set them)
        self._pause = _Pauses(DELAY, 0, len(self.partition) + 1, MASTER_POINTS, TRACE)

    # -- life cycle ------------------------------------------------------------
    def open(self) -> None:
        """Start the workers, which load their FMUs, and load the master's own (``with`` calls it)."""
        context = multiprocessing.get_context("spawn")
        for index, names in enumerate(self.partition):
            fmus = {Path(self.structure.simulator(n).fmu) for n in names}
            plan = _Plan(index, names, SystemStructure(self.structure.simulators, self.structure.connections),
                         sorted(fmus), self.algorithm.method, self.algorithm.start, self.algorithm.h,
                         self.log is not None, self.spin, self._pause.delay, self._pause.processes,
                         self._pause.folder)
            mine, theirs = context.Pipe()
            go, done = (_Bell(context.Semaphore(0), context.Semaphore(0)) for _ in range(2))
            rows = _Bell(context.Semaphore(0), None)  # (never rung with a letter)
            process = context.Process(target=_worker_main, args=(plan, theirs, go, done, rows), daemon=True,
                                      name=f"cosim-worker-{index + 1}")
            # a spawned worker inherits os.environ; a thread count the user set stays
            with temporary_environment({k: os.environ.get(k, v) for k, v in SINGLE_THREADED_BLAS.items()}):
                process.start()
            theirs.close()
            self.processes.append(process)
            self.conns.append(mine)
            self._go.append(go)
            self._done.append(done)
            self._rows.append(rows)
        local = [n for n in self.order if self.owner[n] == MASTER]
        self.local = _Partition(self.structure, local, self.descriptions, self.log)
        self.local.pause = self._pause
        self._gather(range(len(self.conns)), "loading the FMUs")

    def close(self) -> None:
        """Stop every worker (quit byte, then terminate, then kill), free every instance; never raises."""
        self._ring_rows()  # a worker of an interrupted step finishes it and reads the quit byte
        self._pause.write()
        for conn, go in zip(self.conns, self._go):
            go.ring(letter=True)
            try:
                conn.send_bytes(QUIT)
            except (OSError, ValueError):
                pass
        deadline = wallclock.monotonic() + SHUTDOWN_TIMEOUT
        for process, conn in zip(self.processes, self.conns):
            _join_reading(process, conn, deadline)
        for process in self.processes:
            if process.is_alive():
                process.terminate()
                process.join(2.0)
            if process.is_alive():
                process.kill()
                process.join(2.0)
        for conn in self.conns:
            conn.close()
        self.processes, self.conns, self.pending, self._rung = [], [], set(), {}
        self._go, self._done, self._rows, self._rows_owed = [], [], [], set()
        if self.local is not None:
            self.local.close()
            self.local = None
        if self.memory is not None:
            self._release_functions()
            for proxy in self.proxies:
                proxy.unbind()
            self.data = None
            _close_shared(self.memory)  # (kept mapped if a view of it is still alive somewhere)
            self.memory.unlink()
            self.memory = None

    @property
    def workers(self) -> list:
        """The worker processes (``multiprocessing.Process``), in partition order."""
        return list(self.processes)

    def initialize(self, check: Callable[["ParallelExecution"], None] | None = None) -> None:
        """As :meth:`Execution.initialize <orchestrator.master.execution.Execution.initialize>`, each
        process for its own simulators, concurrently."""
        with self._initializing():
            t0 = self.start_time
            crossing = sorted({(c.source, tuple(c.source_variables)) for c in self.structure.connections
                               if self.owner[c.source] != self.owner[c.target]})
            wanted = {w: [key for key in crossing if self.owner[key[0]] == w] for w in range(len(self.conns))}
            workers = range(len(self.conns))
            for w in workers:
                self._send(w, ("enter", t0, wanted[w]))
            values = self.local.enter_initialization(t0, [key for key in crossing if self.owner[key[0]] == MASTER])
            for result in self._gather(workers, "entering Initialization Mode"):
                values.update(result)
            for w in workers:
                self._send(w, ("propagate", t0, {k: v for k, v in values.items() if self._reads(w, k)}))
            self.local.propagate(t0, {k: v for k, v in values.items() if self._reads(MASTER, k)})
            self._gather(workers, "propagating the initial values")
            if check is not None:
                check(self)
            self.leave_initialization(None)
        self.initialized = True

    def leave_initialization(self, simulators) -> None:
        """As :meth:`Execution.leave_initialization <orchestrator.master.execution.Execution.leave_initialization>`
        (``None``: every simulator), each process for its own, concurrently."""
        t0, workers = self.start_time, range(len(self.conns))
        for w in workers:
            names = None if simulators is None else [n for n in simulators if self.owner[n] == w]
            self._send(w, ("exit", t0, names))
        self.local.exit_initialization(t0, None if simulators is None else
                                       [n for n in simulators if self.owner[n] == MASTER])
        self._gather(workers, "leaving Initialization Mode")

    # -- values ----------------------------------------------------------------
    def block(self, simulator: str, variables, every: int = 1, binary: str | None = None):
        """The Real block of these variables, read every ``every`` steps (k % every == 0) and at the
        end. A worker's is published then if asked for after :meth:`initialize` and before
        :meth:`run`; asked for during initialization, it is read by a message. ``binary`` (an
        OSMP binary output standing for the variables): the worker that publishes the block reads
        its FMU through it; the master reads shared memory anyway. A block of the master's own
        simulators asked for after :meth:`initialize` and before :meth:`run` is an observer's: the
        master reads it at the end of every step ``k`` with ``(k + 1) % every == 0`` (D63)."""
        names = list(variables)
        if self.owner[simulator] == MASTER:
            block = self.local.block(simulator, names, binary=binary, every=every)
            if self.initialized and self.memory is None:  # an observer's: read ahead, as a worker publishes it
                self._observed.add(every, block)
            return block
        if not self.initialized:
            return _RemoteBlock(self, simulator, names)
        proxy = self._entry(simulator, names, "Real", every)
        proxy.entry.binary = proxy.entry.binary or binary  # the owner reads its FMU through it
        return proxy

    def integer(self, simulator: str, variable: str, every: int = 1):
        """A reader ``read(t) -> int`` of one Integer variable (``every`` as for :meth:`block`)."""
        if self.owner[simulator] == MASTER:
            read = self.local.slaves[simulator].integer_reader(variable)
            if self.initialized and self.memory is None:  # an observer's: read ahead, as its blocks
                self._observed.add(every, IntegerSource(read))
            return read
        return self._entry(simulator, [variable], "Integer", every, SharedInteger)

    def value(self, simulator: str, variable: str):
        """One variable of any type (a plain FMI get; a message to a worker)."""
        if self.owner[simulator] == MASTER:
            return self.local.slaves[simulator].get(variable, self.start_time)
        return self._ask(simulator, "value", simulator, variable, self.start_time)

    def has(self, simulator: str, variable: str) -> bool:
        return variable in self.variables_of[simulator]

    def variables(self, simulator: str) -> dict:
        """The simulator's FMI variables by name."""
        return self.variables_of[simulator]

    # -- running ---------------------------------------------------------------
    def _start_run(self) -> None:
        self._deferred = self._prefetch_failure = self._read_failure = self._flushed_at = None
        self.functions, self._prefetch, self._prefetch_late, self._after_ring = [], [], [], []
        for f, inputs, outputs, gated in self._attach():
            moved = _SharedTransfers.of(inputs, outputs, self.data, self.clock)
            rest = [i for i in inputs if i not in moved.inputs]
            own = [_Prefetched(i) if not isinstance(i.source, SharedBlock) else i for i in rest]
            calculation = f
            if f.name in self._own_rows:
                calculation = _SplitCalculation(f, *self._own_rows[f.name])
                if calculation.after_ring:
                    self._after_ring.append(calculation)
            self.functions.append((calculation, own, [o for o in outputs if o not in moved.outputs], gated, moved))
            prefetched = [i for i in own if isinstance(i, _Prefetched)]
            late = self._late_ports.get(f.name, frozenset())
            self._prefetch.append((f, [i for i in prefetched if i.port not in late]))
            self._prefetch_late.append((f, [i for i in prefetched if i.port in late]))
        # what step 0 and the observation of t_0 read from this process's simulators, read now, as the
        # end of every step reads it for the next: the data path's new blocks make their first, checked
        # reads here, where one process makes them in initialization (a failure is kept, as there)
        t0 = self.algorithm.start
        self._prefetch_inputs(0, t0)
        self._prefetch_inputs(0, t0, self._prefetch_late)
        self._read_ahead(0, t0)

    def _observe(self, k: int, t: float) -> None:
        self._raise_read_failure()  # the observation fails here, between the steps, as in one process
        self._deferred = (k, t)  # run inside the next step, while the workers step (see _step)

    def _settle(self) -> None:
        if self._deferred is not None:
            k, t = self._deferred
            self._deferred = None
            self._complete_observations()  # what the last wait left (this process was the later one): a step late
            super()._observe(k, t)

    def _recheck(self, t: float) -> None:
        self._everyone(("recheck",), "checking the fixed pointers", lambda: self.local.recheck_pointers(t))

    def _everyone(self, message: tuple, what: str, local=None) -> None:
        """``message`` to every worker, ``local()`` meanwhile, then every answer; raise the first failure
        in the global order (the workers' agents come before the master's). A worker that died is one."""
        sent, failures = [], []
        for w in range(len(self.conns)):
            try:
                self._send(w, message)
                sent.append(w)
            except WorkerError as err:
                failures.append(err)
        if local is not None:
            try:
                local()
            except SimulationError as err:
                failures.append(err)
        try:
            self._gather(sent, what)
        except SimulationError as err:
            failures.insert(0, err)
        if failures:
            raise failures[0]

    def _prefetch_inputs(self, k: int, t: float, which=None) -> None:
        """The function inputs of step ``k`` at ``t`` (s) from this process's own simulators (``which``:
        those of :attr:`_prefetch`, or the given ones), read now; a failure is kept for step ``k``, the
        first one (later reads wait for step ``k``, which then fails)."""
        if self._prefetch_failure is not None:
            return
        try:
            for f, inputs in self._prefetch if which is None else which:
                if k % f.period == 0:
                    for i in inputs:
                        i.prefetch(t)
        except SimulationError as err:
            self._prefetch_failure = err

    def _read_ahead(self, k: int, t: float) -> None:
        """The own blocks the observers read at ``k`` steps, ``t`` (s), read now, while the workers step
        (they publish theirs at the end of their step): the observers, deferred into step ``k``, find
        them read (a block is read once per version). A failure is kept: the observation at ``t``
        fails with it once step ``k - 1`` is complete (:meth:`_observe`), where one process fails."""
        self._read_ahead_of(self._observed.due(k), t)

    def _step(self, k: int) -> None:
        """Macro step ``k`` over every process (see the module docstring)."""
        local, method, h = self.local, self.algorithm.method, self.algorithm.h
        t = self.algorithm.start + k * h
        try:
            if self._prefetch_failure is not None:  # raised here, where one process would meet it
                failure, self._prefetch_failure = self._prefetch_failure, None
                raise failure
            calculate_functions(self.functions, k, t)
        except SimulationError:
            self._settle_quietly()  # t_k was complete: observed, as one process would have
            raise
        pause = self._pause
        pause.step(k)
        readers = self._rows_readers
        try:
            for w, go in enumerate(self._go):  # a worker that is gone is found waiting for its answer
                go.ring()
                self.pending.add(w)
                if w in readers:
                    self._rows_owed.add(w)
            pause()
            for calculation in self._after_ring:  # this process's rows of a split exchange at t_k (D70)
                calculation.finish()
        finally:  # whatever happened: the workers waiting for them publish after it (or _drain, close)
            self._ring_rows()
        # the observers at t_k while the workers step: they publish t_{k+1} into the other slot,
        # and this process's own simulators step only after the observers
        self._settle()
        pause()
        local.step(method, k, t, h)  # (two points inside)
        pause()
        local.publish(k + 1, t + h)
        pause()
        self._prefetch_inputs(k + 1, t + h)
        pause()
        self._read_ahead(k + 1, t + h)
        pause()
        self._finish_step(k)
        pause.answered()
        # the inputs a worker's rows of a split function read at t_{k+1}: only now, when it has read t_k's
        self._prefetch_inputs(k + 1, t + h, self._prefetch_late)
        self.clock.k = k + 1

    def _settle_last(self) -> None:
        self._publish_everything()  # first: a block published every N steps is read at a last step off its grid
        self._settle()
        self._complete_observations()  # (inside the stepping loop's time, where one process does it)

    def _end_run(self, consistent: bool) -> None:
        if consistent and self.failure is None:
            self._flush()  # every instance at the last completed step: the observers may read it

    def _flush(self) -> None:
        """:meth:`_publish_everything`, never raising (a failure is kept in :attr:`failure`)."""
        try:
            self._publish_everything()
        except SimulationError as err:
            self.failure = str(err)

    def _publish_everything(self) -> None:
        """Every worker publishes every block at the last completed step (for the observers' last reads),
        once per step count."""
        if self._flushed_at != self.clock.k:
            self._everyone(("flush",), "publishing the last step")
            self._flushed_at = self.clock.k

    completes_later = True  # the observers' complete() in the wait for the workers (_finish_step, D71)

    def _finish_step(self, k: int) -> None:
        """Wait for every worker's answer to step ``k``, completing the observations meanwhile as long
        as one still steps (D71); raise the first failure in the global order."""
        self._complete_observations(self._answered)
        failures = []
        for w, message in self._step_answers(set(self.pending), f"step {k} (t = {self.algorithm.time(k):.6g} s)"):
            if message[0] == "error":
                failures.append(message)
        if failures:
            position = {name: i for i, name in enumerate(self.order)}
            steps = [f for f in failures if f[1] == "step"] or failures
            _, phase, text, instance, t = min(steps, key=lambda f: position.get(f[3], len(position)))
            err = SimulationError(text, instance, t)
            err.after_step = phase == "publish"
            self.failure = text
            raise err

    def _attach(self) -> list:
        """Lay out the shared memory, let every process resolve its data path, publish ``t_0``."""
        if self.memory is None:
            self._layout()
            entries = list(self.entries.values())
            offset = 0
            for e in entries:  # a port entry's values are the function's (_place_functions); an input's flag is here
                if e.port:
                    e.flag_at = offset
                else:
                    e.offset = offset
                offset += e.size
            functions = self.structure.functions
            ports = sum(size for f in functions for size in {**f.inputs, **f.outputs}.values())
            self.memory, self.data = _open_shared(offset + ports)
            self.data[:] = 0.0
            self._place_functions(offset)
            parts = self._split_functions()
            for w in range(len(self.conns)):
                self._send(w, ("attach", self.memory.name, entries, len(self.data), parts.get(w, []),
                               w in self._rows_readers))
            self.local.attach(self.data, entries, MASTER, self.clock)
            self.local.publish(0, self.start_time)
            self._gather(range(len(self.conns)), "publishing the initial values")
        for proxy in self.proxies:
            proxy.bind(self.data)

        def block(simulator, variables):
            if self.owner[simulator] == MASTER:
                return self.local.block(simulator, variables)
            kind = "input" if (simulator, tuple(variables), "input") in self.entries else "Real"
            return SharedBlock(self.entries[(simulator, tuple(variables), kind)], self.clock, self._failed, self.data)

        def source(c):  # a function input from another process: its port entry
            if self.owner[c.source] == MASTER:
                return block(c.source, c.source_variables)
            return SharedBlock(self.entries[self._port_key(c)], self.clock, self._failed, self.data)

        def integer(simulator, variable):
            if self.owner[simulator] == MASTER:
                return self.local.slaves[simulator].integer_reader(variable)
            return SharedInteger(self.entries[(simulator, (variable,), "Integer")], self.clock, self._failed, self.data)

        def binary(simulator, prefix, variables, values=None):
            if self.owner[simulator] != MASTER:
                return None  # a pointer of another process: the shared slot (its owner uses the pointer)
            return binary_block(self.local.slaves[simulator], prefix, list(variables), values)

        return resolve_functions(self.structure, block, integer, binary, source)

    def _failed(self) -> str | None:
        return self.failure

    @staticmethod
    def _port_key(c) -> tuple:
        """The entry of a function input from another process: its own, the slice of the function's port."""
        return c.source, tuple(c.source_variables), ("port", c.function, c.port, c.offset)

    def _place_functions(self, offset: int) -> None:
        """Every function's ports into shared memory from ``offset`` on (:meth:`Function.place`), and the
        port entries pointed at their slices."""
        def allocate(shape):
            nonlocal offset
            view = self.data[offset:offset + math.prod(shape)].reshape(shape)
            offset += view.size
            return view

        for f in self.structure.functions:
            if f.placed_in is not None:
                raise StructureError(f"function {f.name}: its ports are in the shared memory {f.placed_in} of another "
                                     "parallel execution; close that one first (one execution per structure at a time)")
            f.place(allocate)
            f.placed_in = self.memory.name
            self._placed.append(f)

        def at(c):  # the offset of a function connection's slice of its port
            return self._offset_of(self.structure.function(c.function).port(c.port)) + c.offset

        for c in self.structure.function_inputs:
            if self.owner[c.source] != MASTER:
                self.entries[self._port_key(c)].offset = at(c)
        for c in self.structure.function_outputs:
            if self.owner[c.target] != MASTER:
                self.entries[(c.target, tuple(c.target_variables), "input")].offset = at(c)

    def _offset_of(self, view: np.ndarray) -> int:
        """Where a view of the shared memory (a placed function's port or matrix) starts in its values."""
        return (view.ctypes.data - self.data.ctypes.data) // self.data.itemsize

    def _split_functions(self) -> dict[int, list]:
        """The functions each process calculates its own outputs of (:meth:`Function.split`): every output
        port connected, each to the simulators of one process, and some of them a worker's. The master
        keeps its part (:attr:`_own_rows`, run in :class:`_SplitCalculation`); the answer is each worker's
        parts, ``(part, [(offset, shape)] of the matrices it binds, flag indices of its outputs)``, which
        the worker runs at the start of its step when one of those flags is raised (D68)."""
        parts: dict[int, list] = {}
        for f in self.structure.functions:
            owners: dict[str, set] = {port: set() for port in f.outputs}
            flags: dict[int, list] = {}
            for c in self.structure.function_outputs:
                if c.function == f.name:
                    owners[c.port].add(self.owner[c.target])
                    if self.owner[c.target] != MASTER:
                        flags.setdefault(self.owner[c.target], []).append(
                            self.entries[(c.target, tuple(c.target_variables), "input")].flag_index)
            if not flags or any(len(o) != 1 for o in owners.values()):
                continue
            by_owner: dict[int, list] = {}
            for port, (owner,) in owners.items():
                by_owner.setdefault(owner, []).append(port)
            split = {owner: f.split(ports) for owner, ports in by_owner.items()}
            if any(part is None for part in split.values()):
                continue
            writers: dict[str, set] = {}  # input port -> the processes that write (slices of) it
            for c in self.structure.function_inputs:
                if c.function == f.name:
                    writers.setdefault(c.port, set()).add(self.owner[c.source])
            read = [(w, writers.get(port, set())) for w, part in split.items() if w != MASTER for port in part.reads]
            # a worker's rows may read its own inputs and the master's (which the master then writes only
            # after the step's answers), not another worker's, which that worker may publish meanwhile
            if any(not processes <= {w, MASTER} for w, processes in read):
                continue
            self._late_ports[f.name] = frozenset(port for w, part in split.items() if w != MASTER
                                                 for port in part.reads if MASTER in writers.get(port, set()))
            for w, part in split.items():
                if w != MASTER:
                    places = [(self._offset_of(getattr(f, name)), getattr(f, name).shape) for name in part.matrices]
                    parts.setdefault(w, []).append((part, places, flags[w]))
            own = split.get(MASTER)
            # the master's rows after the workers' ring (D70) when its own simulators take them through
            # binary inputs, which read the port at their doStep (a Real input is set with the values)
            after_ring = own is not None and all(c.binary for c in self.structure.function_outputs
                                                 if c.function == f.name and self.owner[c.target] == MASTER)
            self._own_rows[f.name] = (own.bind(*[getattr(f, name) for name in own.matrices]) if own else None,
                                      after_ring)
            if after_ring:
                self._rows_readers |= {w for port in own.reads for w in writers.get(port, ()) if w != MASTER}
        return parts

    def _release_functions(self) -> None:
        """The placed functions' ports back into memory of their own (before the shared memory goes)."""
        for f in self._placed:
            f.place(np.zeros)
            f.placed_in = None
        self._placed, self._own_rows, self._late_ports = [], {}, {}
        self._after_ring, self._rows_readers = [], frozenset()
        self.functions, self._prefetch, self._prefetch_late = [], [], []

    def _layout(self) -> None:
        """The published blocks the structure needs (connections between processes, function ports)."""
        # the data path reads its blocks at every step: an observer that asked for the same block
        # less often (its ``every``) must not thin out what a connection or a function reads
        for c in self.structure.connections:
            if self.owner[c.source] != self.owner[c.target]:
                entry = self._declare(c.source, c.source_variables, "Real")
                entry.slots, entry.ungated, entry.every = 2, True, 1
                entry.binary = entry.binary or c.source_binary  # the owner reads its FMU through it
        # a function's ports from and to other processes are its own buffers, placed in shared memory
        # (Function.place): the owner publishes into an input port when its revision counter moved, the
        # master writes an output port and flags it
        for c in self.structure.function_inputs:
            if self.owner[c.source] != MASTER:
                self.entries[self._port_key(c)] = Entry(self.owner[c.source], c.source, tuple(c.source_variables),
                                                        "Real", gate=c.revision, binary=c.binary, port=True)
                if c.revision:
                    self._declare(c.source, (c.revision,), "Integer").every = 1
        for c in self.structure.function_outputs:
            if self.owner[c.target] != MASTER:
                entry = self._declare(c.target, c.target_variables, "input")
                entry.binary, entry.port = c.binary, True
        for entry in self.entries.values():
            if entry.ungated:
                entry.gate = None

    def _declare(self, simulator: str, names, kind: str) -> Entry:
        key = (simulator, tuple(names), kind)
        if key not in self.entries:
            if self.memory is not None:
                raise StructureError(f"{simulator}: blocks of a worker's simulator must be asked for before run() "
                                     f"({', '.join(list(names)[:2])}...)")
            self.entries[key] = Entry(self.owner[simulator], simulator, tuple(names), kind)
        return self.entries[key]

    def _entry(self, simulator: str, names: list[str], kind: str, every: int, proxy=SharedBlock):
        """An observer's block: published every ``every`` steps; a proxy that reads its slot once run()
        laid them out."""
        new = (simulator, tuple(names), kind) not in self.entries
        entry = self._declare(simulator, names, kind)
        entry.every = every if new and not entry.ungated else math.gcd(entry.every, every)
        entry.ungated, entry.slots = True, 2  # read at t_k while the owner publishes t_{k+1} (see _step)
        self.proxies.append(proxy(entry, self.clock, self._failed))
        return self.proxies[-1]

    def _reads(self, owner: int, key: tuple) -> bool:
        return any(c.source == key[0] and tuple(c.source_variables) == key[1] and self.owner[c.target] == owner
                   for c in self.structure.connections)

    # -- messages --------------------------------------------------------------
    def _send(self, w: int, message: tuple) -> None:
        data = pickle.dumps(message)  # before the ring: a ring with a letter must be followed by it
        self._drain()
        self._go[w].ring(letter=True)  # first: the worker reads the pipe while a large message is written
        try:
            self.conns[w].send_bytes(data)
        except (OSError, ValueError):
            raise self._dead(w, f"'{message[0]}'") from None

    def _ask(self, simulator: str, command: str, *args):
        """One command to the worker owning ``simulator``; its answer (raises its SimulationError)."""
        w = self.owner[simulator]
        self._send(w, (command, *args))
        return self._gather([w], command)[0]

    def _gather(self, workers, what: str) -> list:
        """Every answer of ``workers`` (sent a command); raise the first failure."""
        results, failure = [], None
        for w, message in self._answers(set(workers), what):
            if message[0] == "error":
                failure = failure or SimulationError(message[2], message[3], message[4])
            else:
                results.append(message[1])
        if failure is not None:
            raise failure
        return results

    def _ring_rows(self) -> None:
        """Ring the ``rows`` bell of every worker still owed one for the step it was rung for (D70)."""
        while self._rows_owed:
            self._rows[self._rows_owed.pop()].ring()

    def _answered(self) -> bool:
        """Whether every worker owed an answer to this step rang its ``done`` bell; a ring taken here is
        kept in :attr:`_rung`, where :meth:`_step_answers` finds it."""
        for w in self.pending:
            if w not in self._rung:
                if not self._done[w].rung():
                    return False
                self._rung[w] = self._done[w].letter()
        return True

    def _drain(self) -> None:
        """Read answers still owed (a step interrupted by Ctrl-C) before a new command."""
        self._ring_rows()  # (a step interrupted between the ring and the rows: the worker waits for them)
        if self.pending:
            try:
                list(self._step_answers(set(self.pending), "the interrupted step"))
            except SimulationError:
                pass

    def _step_answers(self, workers: set, what: str):
        """Yield ``(worker, message)`` for the step each of ``workers`` owes, in worker order: once its
        ``done`` bell rang, its letter from the pipe, or ``("ok", None)`` without one (D66). A worker
        that died is passed over, and the first one's WorkerError raised after every other answer
        was read: none is left owed, to be taken later for the answer to a command. A ring taken
        whose letter was not read yet (a Ctrl-C in ``recv_bytes``) stays owed in :attr:`_rung`."""
        dead = None
        for w in sorted(workers):
            if w not in self._rung:
                process = self.processes[w]
                if not self._done[w].wait(self.spin, lambda: process.exitcode is None):
                    self.pending.discard(w)
                    dead = dead or self._dead(w, what)
                    continue
                self._rung[w] = self._done[w].letter()
            message = ("ok", None)
            if self._rung[w]:
                try:
                    message = self._message(self.conns[w].recv_bytes())
                except (EOFError, OSError):
                    message = None
            del self._rung[w]
            self.pending.discard(w)
            if message is None:
                dead = dead or self._dead(w, what)
                continue
            yield w, message
        if dead is not None:
            raise dead

    def _answers(self, workers: set, what: str):
        """Yield ``(worker, message)`` as the answers to a command arrive; a worker that dies raises
        WorkerError."""
        waiting = {self.conns[w]: w for w in workers}
        sentinels = {self.processes[w].sentinel: w for w in workers}
        while waiting:
            for ready in _spin(waiting, self.spin) or wait(list(waiting) + list(sentinels)):
                if ready in waiting:
                    w = waiting.pop(ready)
                    try:
                        data = ready.recv_bytes()
                    except (EOFError, OSError):
                        raise self._dead(w, what) from None
                    sentinels.pop(self.processes[w].sentinel, None)
                    yield w, self._message(data)
                elif ready in sentinels and not self.conns[sentinels[ready]].poll():
                    raise self._dead(sentinels[ready], what)

    def _message(self, data: bytes) -> tuple:
        message = pickle.loads(data)
        if self.log is not None:
            for instance, status, text in message[-1]:
                self.log(instance, status, text)
        return message[:-1]

    def _dead(self, w: int, what: str) -> WorkerError:
        process = self.processes[w]
        process.join(0.5)
        code = process.exitcode
        names = self.partition[w]
        self.failure = f"worker {w + 1} died"
        return WorkerError(f"worker {w + 1} ({names[0]} .. {names[-1]}, pid {process.pid}) died"
                           f"{'' if code is None else f' with exit code {code}'} during {what}", names[0], math.nan)


def _join_reading(process, conn, deadline: float) -> None:
    """Join ``process`` until ``deadline`` (``time.monotonic`` s), reading and dropping what it still
    writes on ``conn`` meanwhile: a worker that is writing a step's letter larger than the pipe holds
    when its execution closes finishes the letter and ends, instead of being terminated."""
    while process.is_alive():
        left = deadline - wallclock.monotonic()
        if left <= 0:
            return
        try:
            if conn in wait([conn, process.sentinel], left):
                conn.recv_bytes()
        except (EOFError, OSError):  # its end of the pipe is closed: it is ending
            process.join(max(0.0, deadline - wallclock.monotonic()))
            return


def assign_owners(structure: SystemStructure, order: list[str], partition) -> dict[str, int]:
    """Simulator -> worker index (or :data:`MASTER`); raises StructureError for a bad partition."""
    known = {s.name for s in structure.simulators}
    owner = {name: MASTER for name in order}
    if not partition:
        raise StructureError("partition: give at least one worker's simulators")
    for w, names in enumerate(partition):
        if not names:
            raise StructureError(f"partition: worker {w + 1} has no simulators")
        for name in names:
            if name not in known:
                raise StructureError(f"partition: worker {w + 1}: no simulator {name!r}")
            if owner[name] != MASTER:
                raise StructureError(f"partition: {name} is in worker {owner[name] + 1} and worker {w + 1}")
            owner[name] = w
    return owner


def check_partition(structure: SystemStructure, order: list[str], owner: dict[str, int]) -> None:
    """Refuse a partition that would change the numbers: a connection between two processes must
    come from a simulator that steps later than its target (see the module docstring)."""
    position = {name: i for i, name in enumerate(order)}

    def where(name):
        return "the master" if owner[name] == MASTER else f"worker {owner[name] + 1}"

    for c in structure.connections:
        if owner[c.source] != owner[c.target] and position[c.source] < position[c.target]:
            raise StructureError(
                f"partition: connection {c.source} -> {c.target} goes from {where(c.source)} to {where(c.target)}, "
                f"but {c.source} steps first, so {c.target} would read it before it stepped in another process; "
                "put both simulators in the same worker"
            )
