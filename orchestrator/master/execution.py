"""Execution: the life cycle of one co-simulation of a system structure.

An :class:`Execution` is a context manager that owns the simulators' FMU instances::

    with Execution(structure, FixedStepAlgorithm(0.01, "gauss-seidel")) as execution:
        execution.initialize()
        execution.add_observer(recorder)
        outcome = execution.run(steps=1000)

``initialize`` instantiates every FMU, sets the initial values, enters Initialization Mode,
propagates the connections once (the FMUs' outputs are valid in Initialization Mode), lets
an optional ``check`` look at the values, and leaves Initialization Mode. ``run`` steps the
algorithm and calls each observer's ``observe(k, t)`` after every step (and at ``k = 0``);
it never raises for an FMU failure, a Ctrl-C or a stop request, and its :class:`Outcome`
says how far the run got. Leaving the ``with`` block frees every instance.
"""

from __future__ import annotations

import gc
import math
import os
import time as wallclock
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from .algorithm import FixedStepAlgorithm, block_of
from .slave import SimulationError, Slave, unpack
from .structure import SystemStructure


@dataclass
class Outcome:
    """How far a run got. ``mid_step``: stopped inside a step (instances disagree on the time)."""

    completed: bool
    steps: int  # completed macro steps
    time: float  # simulated time reached (s)
    wall_time: float  # s: the stepping loop, from the observation of t_0 (initialization and the data paths excluded)
    error: str | None = None
    interrupted: bool = False
    mid_step: bool = False


def read_descriptions(paths) -> dict[Path, object]:
    """fmpy ModelDescription per FMU file; raises SimulationError naming an unreadable FMU."""
    from fmpy import read_model_description

    out = {}
    for path in paths:
        try:
            out[Path(path)] = read_model_description(str(path))
        except Exception as err:
            raise SimulationError(f"{path} is not a readable FMU: {err}", str(path), float("nan")) from None
    return out


def resolve_descriptions(structure: SystemStructure, descriptions=None) -> dict[Path, object]:
    """ModelDescription per FMU of the structure: the given ones, the others read from the files."""
    fmus = {Path(s.fmu) for s in structure.simulators}
    given = {Path(k): v for k, v in (descriptions or {}).items()}
    return {**read_descriptions(fmus - set(given)), **given}


#: environment for processes an execution starts: their BLAS single-threaded, as the master's
SINGLE_THREADED_BLAS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextmanager
def temporary_environment(values: dict[str, str]):
    """``os.environ`` with ``values`` set, for a process started meanwhile; restored afterwards.
    To keep a variable the user has set, pass its current value (``os.environ.get(key, default)``)."""
    saved = {key: os.environ.get(key) for key in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


#: cgroup v2's CPU limit of this process's group (``quota period`` in us, or ``max period``), as a container
#: runtime sets it (``docker --cpus``)
CPU_MAX = Path("/sys/fs/cgroup/cpu.max")


def available_cores() -> int:
    """The cores this process may run on: its affinity mask where the platform has one (``taskset``, a
    container's cpuset), else the machine's, and no more than a cgroup v2 CPU limit allows
    (:data:`CPU_MAX`, rounded up). Pinned to one core of two, two processes that poll for each other
    took 2.7-3.0 times one process's stepping, against 1.3 times blocking at once (docs/deviations.md D53)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # (macOS, Windows)
        cores = os.cpu_count() or 1
    try:
        quota, period = CPU_MAX.read_text().split()[:2]
        if quota != "max":
            cores = min(cores, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError, ZeroDivisionError):  # no cgroup v2 limit readable here: the cores as counted
        pass
    return cores


@contextmanager
def collection_paused():
    """Python's garbage collector off inside the block, as it was after it (nested blocks too).

    Initialization creates many objects that live as long as the run: an instance registers its
    variables as Python objects (a 200-node controller 2,633), and the collector's passes over
    everything alive grow with each instance. At N = 256 they took 1.3 s of a 7.4-s start, at N = 64
    six full passes 0.56 s (docs/benchmarks-log.md, tenth pass). See also :meth:`ExecutionBase._initializing`.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def instantiate(slaves, t0: float) -> None:
    """Instantiate every slave and set up its experiment at ``t0`` (s), the collector paused."""
    with collection_paused():
        for slave in slaves:
            slave.instantiate()
            slave.setup(t0)


def exit_initialization(slaves, t0: float) -> None:
    """Take ``slaves`` (those still in Initialization Mode) out of it, in this order, each even when
    one before it refused: the failure raised names every instance that refused, in this order.

    An FMU that refuses its own parameters publishes no valid outputs, so an instance that exits
    before it may refuse the outputs it reads from it (a controller judging a plant's pose): the
    plant's own reason must be in the message too.
    """
    failures = []
    for slave in slaves:
        if not slave.initialized:
            try:
                slave.exit_initialization(t0)
            except SimulationError as err:
                failures.append(err)
    if len(failures) == 1:
        raise failures[0]
    if failures:
        raise SimulationError("; and ".join(map(str, failures)), failures[0].instance, t0)


class IntegerSource:
    """An Integer reader ``read(t) -> int`` with a block's ``get(t)``: for the reads ahead of the
    observers (:meth:`ExecutionBase._read_ahead_of`) and a parallel worker's publishers. The slave's
    reader goes through its fixed binary form where the FMU has one (D62), else one ``fmi2GetInteger``
    a version shared with the revision gate."""

    def __init__(self, read):
        self.read = read

    def get(self, t: float) -> int:
        return self.read(t)


class ExecutionBase:
    """The life cycle both executions share: ``open()`` on entering the ``with`` block (closing
    again if it fails), ``close()`` on leaving it, and the observers.

    Inside the block this process's BLAS runs on one thread (``threadpoolctl``): the master's
    products are small (the controllers' own, the consensus error's norms), and OpenBLAS's
    own threads would otherwise spin on the cores the FMUs, or the parallel workers, step on
    (measured: N = 64 on 2 workers 1.13x of one process with them, 0.62x without).
    """

    def __enter__(self):
        from threadpoolctl import threadpool_limits

        self._blas_limits = threadpool_limits(limits=1, user_api="blas")
        try:
            self.open()
        except BaseException:
            self._close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._close()

    def _close(self) -> None:
        try:
            self.close()
        finally:
            try:
                self._blas_limits.restore_original_limits()
            finally:
                if self._frozen:
                    self._frozen = False
                    gc.unfreeze()

    _frozen = False  # this execution froze what was alive after its initialization (_initializing)

    @contextmanager
    def _initializing(self):
        """The block of an initialization: the garbage collector paused (:func:`collection_paused`), and
        what is alive at its successful end left out of the collector's passes until the execution
        closes (``gc.freeze``, undone at close). Paused only, the collector would go through all of it
        once right after, 1.1 s at N = 256. Objects still go when their last reference does; cycles
        among them wait for the close.

        A full collection comes first: ``gc.freeze`` takes every tracked object, the unreachable cycles
        of earlier runs in this process too (a run's slaves and blocks form cycles), which a process
        running case after case (a campaign's worker) would then keep. A process that had frozen
        objects itself (or another execution alive in it) freezes nothing here; what the process
        freezes while this execution is alive is unfrozen at its close."""
        freeze = not self._frozen and gc.get_freeze_count() == 0
        if freeze:
            gc.collect()
        with collection_paused():
            yield
            if freeze:  # (before the collector is back: it would go through everything young first)
                gc.freeze()
                self._frozen = True

    @property
    def start_time(self) -> float:
        return self.algorithm.start

    def add_observer(self, observer) -> None:
        """``observer.observe(k, t)`` is called after every completed step (and at k = 0).

        An observer may also have ``complete() -> bool``: the work on what its observations read
        (formatting, writing, reductions), which can wait, since what it needs is no longer in the
        FMUs. One process calls it right after the observation; a parallel master while it waits
        for its workers anyway (docs/deviations.md D71). It answers whether there was work; the
        observer's own results complete it first when they are read, so none is ever lost."""
        self.observers.append(observer)

    def run(self, steps: int, progress=None, stop: Callable[[], bool] | None = None) -> Outcome:
        """Run ``steps`` macro steps; never raises for FMU failures, Ctrl-C or ``stop()``.

        ``stop`` is asked between steps (e.g. a SIGINT flag); when it answers True the run
        ends at the last completed step, marked interrupted. A SimulationError with a true
        ``after_step`` attribute failed after its step had completed.
        """
        algorithm = self.algorithm
        wall0 = wallclock.perf_counter()
        done, stepping = 0, False
        # the observers' complete() methods, looked up once a run rather than at every step (D71)
        self._completions = [c for c in (getattr(obs, "complete", None) for obs in self.observers) if callable(c)]
        try:
            self._start_run()
            wall0 = wallclock.perf_counter()  # the data paths are complete: the stepping loop's clock
            self._observe(0, algorithm.start)
            if progress is not None:
                progress(0, algorithm.start)  # (a progress line's clock starts with the stepping's)
            for k in range(steps):
                if stop is not None and stop():
                    raise KeyboardInterrupt
                stepping = True
                self._step(k)
                stepping = False
                done = k + 1
                t_next = algorithm.time(done)
                self._observe(done, t_next)
                if progress is not None:
                    progress(done, t_next)
            self._settle_last()
            wall = wallclock.perf_counter() - wall0
            self._recheck(algorithm.time(steps))
            self._end_run(True)
            return Outcome(True, steps, algorithm.time(steps), wall)
        except (SimulationError, KeyboardInterrupt) as err:
            if getattr(err, "after_step", False):
                done, stepping = done + 1, False
            if not stepping:
                self._settle_quietly()
            self._end_run(not stepping)
            t_done = algorithm.time(done)
            interrupted = isinstance(err, KeyboardInterrupt)
            message = f"interrupted (Ctrl-C) at t = {t_done:.6g} s" if interrupted else str(err)
            return Outcome(False, done, t_done, wallclock.perf_counter() - wall0, message, interrupted, stepping)

    def _start_run(self) -> None:
        """Complete the data paths before the first observation (outside :attr:`Outcome.wall_time`,
        as initialization is)."""

    def _observe(self, k: int, t: float) -> None:
        """The observers at ``k`` completed steps, time ``t`` (s): here at once; an execution may
        defer them into its next step (:meth:`_settle` runs what is deferred)."""
        self._raise_read_failure()
        for obs in self.observers:
            obs.observe(k, t)
        if not self.completes_later:
            self._complete_observations()

    #: whether the observers' ``complete()`` waits for a moment the execution would wait anyway (D71)
    completes_later = False
    _completions: tuple = ()  # the observers' complete() methods in order, set by run()

    def _complete_observations(self, answered: Callable[[], bool] | None = None) -> None:
        """Each observer's ``complete()`` (see :meth:`add_observer`), in order; with ``answered``, only
        as long as it answers False (the parallel master: until its workers finished their step)."""
        for complete in self._completions:
            if answered is not None and answered():
                return
            complete()

    #: a read of the observers' blocks ahead of their observation that failed: the observation fails with it
    _read_failure: SimulationError | None = None

    def _read_ahead_of(self, blocks, t: float) -> None:
        """Read ``blocks`` at ``t`` (s) ahead of the observers, who then find them read (a block is read
        once per version); a failure is kept in :attr:`_read_failure` for their observation."""
        try:
            for block in blocks:
                block.get(t)
        except SimulationError as err:
            self._read_failure = err

    def _raise_read_failure(self) -> None:
        if self._read_failure is not None:
            failure, self._read_failure = self._read_failure, None
            raise failure

    def _settle(self) -> None:
        """Run any deferred observation (before the run ends at a completed step)."""

    def _settle_last(self) -> None:
        """The deferred observation of a completed run's last step."""
        self._settle()

    def _recheck(self, t: float) -> None:
        """After the last step of a completed run: every fixed binary output checked once more (D62)."""

    def _settle_quietly(self) -> None:
        """:meth:`_settle` before a failure is reported (an observer's own failure is not the one)."""
        try:
            self._settle()
        except SimulationError:
            pass

    def _step(self, k: int) -> None:
        raise NotImplementedError

    def _end_run(self, consistent: bool) -> None:
        """After the last step; ``consistent``: every instance is at the last completed step."""


class Execution(ExecutionBase):
    """Runs a :class:`SystemStructure` with an algorithm (see the module docstring).

    Parameters
    ----------
    structure : SystemStructure
    algorithm : FixedStepAlgorithm
    descriptions : dict, optional
        ModelDescription per FMU path (read from the FMUs if not given).
    log : callable, optional
        ``log(instance, status, message)`` for every FMU log message.
    """

    def __init__(self, structure: SystemStructure, algorithm: FixedStepAlgorithm, descriptions=None, log=None):
        structure.check()
        self.structure, self.algorithm, self.log = structure, algorithm, log
        self.descriptions = resolve_descriptions(structure, descriptions)
        self.slaves: dict[str, Slave] = {}
        self.observers: list = []
        self.initialized = False
        self._observed: dict[int, object] = {}  # the blocks asked for after initialize, the observers' (_start_run)

    # -- life cycle ------------------------------------------------------------
    def open(self) -> None:
        """Load every FMU (``with`` calls it)."""
        folders = {path: unpack(path) for path in self.descriptions}
        for s in self.structure.simulators:
            path = Path(s.fmu)
            self.slaves[s.name] = Slave(s.name, self.descriptions[path], folders[path], self.log)

    def close(self) -> None:
        """Free every instance (never raises)."""
        for slave in self.slaves.values():
            slave.close()

    def initialize(self, check: Callable[["Execution"], None] | None = None) -> None:
        """Instantiate, set initial values, initialize (see the module docstring).

        ``check(execution)`` runs in Initialization Mode after the connections have been
        propagated, before any instance leaves it; it may raise to refuse the system.
        """
        t0 = self.start_time
        with self._initializing():
            instantiate(self.slaves.values(), t0)
            for s in self.structure.simulators:
                if s.initial_values:
                    self.slaves[s.name].set_parameters(dict(s.initial_values), t0)
            for slave in self.slaves.values():
                slave.enter_initialization(t0)
            self.algorithm.setup(self.structure, self.slaves)
            self.algorithm.initialize(t0)
            if check is not None:
                check(self)
            self.leave_initialization(self.algorithm.order)
        self.initialized = True

    def leave_initialization(self, simulators) -> None:
        """Take these simulators out of Initialization Mode now (those still in it), in this order.

        A ``check`` may do so for the sources it reads, so that an FMU refusing its parameters
        says so itself before the check judges its outputs.
        """
        exit_initialization([self.slaves[name] for name in simulators], self.start_time)

    # -- values ----------------------------------------------------------------
    def block(self, simulator: str, variables, every: int = 1, binary: str | None = None) -> "RealBlock":  # noqa: F821
        """The raw Real block of these variables (shared, cached reads). ``every``: how often the
        caller reads it, in steps (a hint for :mod:`orchestrator.master.parallel`, and for a binary
        output, see :func:`~orchestrator.master.algorithm.block_of`). ``binary``: the OSMP binary
        output standing for these variables, read through it instead (a view of the FMU's buffer:
        copy what you keep). A block asked for after :meth:`initialize` is an observer's: it is read
        at ``t_0`` before the stepping loop's clock starts (:meth:`_start_run`)."""
        block = block_of(self.slaves[simulator], variables, binary, every=every)
        if self.initialized:
            self._observed[id(block)] = block  # (a block is shared: once)
        return block

    def _start_run(self) -> None:
        """The observers' blocks read at ``t_0`` now, as the parallel master reads its own (D63): their
        first reads are the checked ones (D61), which belong to the start of a run, not to its stepping.
        A failure is kept: the observation of ``t_0`` fails with it, where its own read would have failed."""
        self._read_failure = None
        self._read_ahead_of(self._observed.values(), self.start_time)

    def _recheck(self, t: float) -> None:
        for slave in self.slaves.values():
            slave.recheck_pointers(t)

    def value(self, simulator: str, variable: str):
        """One variable of any type (a plain FMI get, for occasional reads)."""
        return self.slaves[simulator].get(variable, self.start_time)

    def has(self, simulator: str, variable: str) -> bool:
        return variable in self.slaves[simulator].variables

    def variables(self, simulator: str) -> dict:
        """The simulator's FMI variables by name (fmpy ScalarVariable: ``type``, ``causality``)."""
        return self.slaves[simulator].variables

    def integer(self, simulator: str, variable: str, every: int = 1):
        """A reader ``read(t) -> int`` of one Integer variable (``every`` as for :meth:`block`); asked
        for after :meth:`initialize`, an observer's, first read at ``t_0`` before the clock as a block is."""
        read = self.slaves[simulator].integer_reader(variable)
        if self.initialized:
            self._observed[id(read)] = IntegerSource(read)  # (a reader is shared: once)
        return read

    # -- running ---------------------------------------------------------------
    def _step(self, k: int) -> None:
        self.algorithm.step(k)
