"""One FMU instance on fmpy's FMU2Slave, with a preallocated raw data path.

Value references are resolved once into :class:`RealBlock` objects that own a ctypes
value-reference array and a numpy-backed value buffer; ``get``/``set`` call
``fmi2GetReal``/``fmi2SetReal`` directly on them (no per-call list building) and check
the status, so a failure names the instance, the FMI function, the variables and the time.
"""

from __future__ import annotations

import collections
import math
import re
from ctypes import POINTER, c_double

import numpy as np
from fmpy import calloc, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Integer,
    fmi2ValueReference,
)

from auh_formation.pointer_ports import float64_view, join_address, pointer_kind, pointer_triple, split_address

STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
_UNPACKED: dict[str, str] = {}


def status_name(status: int) -> str:
    return STATUS[status] if 0 <= status < len(STATUS) else str(status)


def exit_skipping_library_teardown(code: int) -> None:
    """End this process with ``code`` after Python's exit handlers, without the C libraries' destructors.

    A process that loaded pythonfmu 0.7 binaries can abort at exit ("corrupted double-linked
    list" in glibc, inside numpy's libgfortran ``close_units``): a core dump shows a free heap
    chunk whose back pointer was decremented by one, as when a ``std::shared_ptr`` is released
    after its control block was freed, here by a destructor that runs at ``exit()`` before
    libgfortran's (docs/deviations.md D51). Python's ``atexit`` handlers (temporary folders,
    child processes) run first; then the streams are flushed and ``os._exit`` ends the process.
    """
    import atexit
    import os
    import sys

    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:
            pass
    os._exit(code)


def run_then_exit(main) -> None:
    """Call ``main()`` (a command's entry point returning its exit code, or raising SystemExit) and end
    the process with that code through :func:`exit_skipping_library_teardown`."""
    import sys

    try:
        code = main()
    except SystemExit as done:  # argparse's --help (0) and usage errors (2); SystemExit("message")
        code = done.code
    if isinstance(code, str):
        print(code, file=sys.stderr)
        code = 1
    exit_skipping_library_teardown(0 if code is None else int(code))


def unpack(fmu_path) -> str:
    """Extract an FMU once per process (by content hash) and return the folder."""
    import atexit
    import hashlib
    import shutil
    import tempfile
    from pathlib import Path

    from fmpy import extract

    digest = hashlib.sha256(Path(fmu_path).read_bytes()).hexdigest()
    if digest not in _UNPACKED:
        folder = tempfile.mkdtemp(prefix=f"auh_fmu_{digest[:8]}_")
        atexit.register(shutil.rmtree, folder, True)
        _UNPACKED[digest] = extract(str(fmu_path), unzipdir=folder)
    return _UNPACKED[digest]


_PYTHONFMU_FATAL = re.compile(r"Fatal py exception encountered:\s*(?:\[(\w+)\])?\s*(?:PyObject_\w+)?\s*(.*)", re.S)


def pythonfmu_tail(text: str, reported: bool) -> str | None:
    """A log message without pythonfmu's "Fatal py exception encountered ... unknown error".

    pythonfmu adds that message whenever a Python exception leaves the slave; our slaves
    log the reason first (``fmi_ports.fail``). Returns ``None`` (drop it) when the instance
    has already ``reported`` an error, else the call and the exception's text, if any.
    """
    match = _PYTHONFMU_FATAL.search(text)
    if match is None:
        return text
    if reported:
        return None
    call, detail = match.group(1) or "an FMI call", match.group(2).strip().strip('"')
    return f"{call}: {detail}" if detail and detail != "unknown error" else f"a Python exception ended {call}"


class SimulationError(RuntimeError):
    """An FMU failed; ``str(err)`` names the instance, the variable or call, and the time."""

    def __init__(self, message: str, instance: str, time: float):
        super().__init__(message)
        self.instance, self.time = instance, time


_ONES: dict[int, np.ndarray] = {}  # vectors of ones by length, for check_finite


def check_finite(instance: str, names, values: np.ndarray, t: float) -> None:
    """Raise :class:`SimulationError` naming the first non-finite of ``values`` (1-D; ``names``: one name each)."""
    # one cheap test; find the culprit only if it fails. A Python sum of a short list costs a third of
    # numpy's .sum() (whose per-call cost dominates below some 50 values); on longer blocks the same
    # sum as a dot product with ones costs half of .sum() (no Python wrapper). This runs for every block read.
    if values.size <= 64:
        finite = math.isfinite(sum(values.tolist()))
    else:
        ones = _ONES.get(values.size)
        if ones is None:
            ones = _ONES[values.size] = np.ones(values.size)
        finite = math.isfinite(values.dot(ones))
    if not finite:
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:  # (a sum of finite values can overflow too)
            raise SimulationError(f"{instance}.{names[bad[0]]} is not finite ({values[bad[0]]}) at t = {t:.6g} s", instance, t)


class RealBlock:
    """A fixed list of Real variables of one instance with its own value buffer.

    ``get`` reads through ``fmi2GetReal`` only if the instance has stepped or had an
    input set since the last read (outputs of a co-simulation FMU change only then), so
    several connections and observers of one output cost one FMI call per step.
    """

    def __init__(self, slave: "Slave", names: list[str]):
        self.slave, self.names = slave, names
        refs = [slave.reference(n, "Real") for n in names]
        self.n = len(refs)
        self.vr = (fmi2ValueReference * self.n)(*refs)
        self.values = np.zeros(self.n)
        self.ptr = self.values.ctypes.data_as(POINTER(c_double))
        self.version = -1

    def get(self, t: float) -> np.ndarray:
        slave = self.slave
        if self.version == slave.version:
            return self.values
        status = slave.get_real(slave.component, self.vr, self.n, self.ptr)
        if status > 1:
            slave.fail(f"fmi2GetReal({self.names[0]}..{self.names[-1]})", status, t)
        check_finite(slave.name, self.names, self.values, t)
        self.version = slave.version
        return self.values

    def set(self, t: float, values: np.ndarray | None = None) -> None:
        if values is not None:
            self.values[:] = values
        slave = self.slave
        status = slave.set_real(slave.component, self.vr, self.n, self.ptr)
        slave.version += 1
        if status > 1:
            slave.fail(f"fmi2SetReal({self.names[0]}..{self.names[-1]})", status, t)


class FMU2SlaveSharedPrototypes(FMU2Slave):
    """fmpy's ``FMU2Slave`` whose FMI functions are prototyped once per shared library and process.

    fmpy gives every instance its own ``CDLL`` of the library and prototypes its 40-odd FMI functions
    anew through ``inspect.signature``: 3.5 ms an instance, 1.8 s for a formation of 256 AUHs. The
    library is the same loaded image for every instance of an FMU (and stays loaded, :meth:`Slave.close`),
    so the later instances take the first one's ``CDLL`` and its prototyped functions. Should fmpy
    rename the method, every instance prototypes its own again, as before. (The class name must start
    with ``FMU2``: fmpy picks the functions to load by it.)
    """

    _prototyped: dict[str, tuple] = {}  # library path -> (CDLL, the prototyped functions)

    def _loadFunctions(self) -> None:
        path = self.dll._name
        first = FMU2SlaveSharedPrototypes._prototyped.get(path)
        if first is not None and first[0]._handle == self.dll._handle:  # the same loaded image
            self.dll, functions = first
            self._functions = dict(functions)
        else:  # the first instance, or a library loaded anew at that path (the old one unloaded)
            super()._loadFunctions()
            FMU2SlaveSharedPrototypes._prototyped[path] = (self.dll, self._functions)


class Slave:
    """An instantiated FMU; keeps its last log messages for error reports."""

    def __init__(self, name: str, model_description, unzip_dir: str, log=None):
        self.name = name
        self.variables = {v.name: v for v in model_description.modelVariables}
        self.messages = collections.deque(maxlen=20)
        self._log = log
        try:
            self.fmu = FMU2SlaveSharedPrototypes(
                guid=model_description.guid,
                unzipDirectory=unzip_dir,
                modelIdentifier=model_description.coSimulation.modelIdentifier,
                instanceName=name,
            )
        except Exception as err:  # fmpy raises bare exceptions, e.g. no binary for this platform
            raise SimulationError(f"{name}: cannot load {model_description.modelName}: {err}", name, math.nan) from None
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._on_log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.instantiated = False
        self.initialized = False
        self.component = None
        self.version = 0  # bumped whenever the outputs may have changed
        self._blocks: dict[tuple[str, ...], RealBlock] = {}
        self._binaries: dict[tuple, BinaryBlock] = {}  # shared output blocks (binary)
        self._integers: dict[str, object] = {}  # integer_reader's readers
        self._int_index: dict[str, int] = {}  # the watched Integers, read together (watch_integers)
        self._int_vr = self._int_values = None
        self._int_seen = -1  # the version at the last read
        self.fixed_blocks: list[BinaryBlock] = []  # its fixed binary outputs (D62)
        dll = self.fmu.dll
        self.get_real, self.set_real, self.do_step_raw = dll.fmi2GetReal, dll.fmi2SetReal, dll.fmi2DoStep

    # -- life cycle ------------------------------------------------------------
    def instantiate(self) -> None:
        try:
            self.fmu.instantiate(callbacks=self.callbacks, loggingOn=True)
        except Exception:
            raise SimulationError(f"{self.name}: fmi2Instantiate failed{self._recent()}", self.name, math.nan) from None
        self.component = self.fmu.component
        self.instantiated = True
        for block in self.fixed_blocks:  # a new instance: new addresses
            block.forget()

    def recheck_pointers(self, t: float) -> None:
        """Read every fixed binary output's pointer again and compare its values with the FMI getters
        (:meth:`BinaryBlock.recheck`): at the end of a run, so that no run ends on unchecked memory."""
        for block in self.fixed_blocks:
            block.recheck(t)

    def setup(self, start_time: float) -> None:
        self._call("fmi2SetupExperiment", lambda: self.fmu.setupExperiment(startTime=start_time), start_time)

    def enter_initialization(self, t: float) -> None:
        self._call("fmi2EnterInitializationMode", self.fmu.enterInitializationMode, t)

    def exit_initialization(self, t: float) -> None:
        self.version += 1
        self._call("fmi2ExitInitializationMode", self.fmu.exitInitializationMode, t)
        self.initialized = True

    def do_step(self, t: float, h: float) -> None:
        self.version += 1
        status = self.do_step_raw(self.component, t, h, 1)
        if status > 1:
            self.fail(f"fmi2DoStep(t = {t:.6g} s, h = {h:g} s)", status, t)

    def close(self) -> None:
        """Terminate (if initialized) and free the instance; never raises.

        The shared library stays loaded (fmi2FreeInstance, not fmpy's freeInstance,
        which also unloads it): unloading a pythonfmu binary while the Python objects it
        created are alive crashes the interpreter. :func:`unpack` keeps one extracted
        copy per FMU file, so the library is loaded once per process however many runs.
        """
        if self.instantiated:
            try:
                if self.initialized:
                    self.fmu.terminate()
            except Exception:
                pass
            try:
                self.fmu.fmi2FreeInstance(self.component)
            except Exception:
                pass
            self.instantiated = self.initialized = False

    # -- variables -------------------------------------------------------------
    def reference(self, name: str, kind: str | None = None) -> int:
        var = self.variables.get(name)
        if var is None:
            raise SimulationError(f"{self.name}: no variable {name!r}", self.name, math.nan)
        if kind is not None and var.type != kind:
            raise SimulationError(f"{self.name}.{name} is a {var.type}, expected {kind}", self.name, math.nan)
        return var.valueReference

    def block(self, names: list[str]) -> RealBlock:
        """The (shared) block of these variables, in this order."""
        key = tuple(names)
        if key not in self._blocks:
            self._blocks[key] = RealBlock(self, list(names))
        return self._blocks[key]

    def binary(self, prefix: str, names: list[str], watch: bool = True) -> "BinaryBlock":
        """The :class:`BinaryBlock` of the binary variable ``prefix`` standing for the variables ``names``:
        an output's is shared by every reader that asks alike (one check and one view a version, as
        :meth:`block`), an input's is new (its buffer is the master's, one per connection)."""
        kind = self._pointer_kind(prefix)
        if kind in (None, "input"):  # (None: BinaryBlock names what is missing)
            return BinaryBlock(self, prefix, len(names), None, names, watch)
        key = (prefix, tuple(names), watch and kind != "fixed")  # a fixed output is never watched
        if key not in self._binaries:
            self._binaries[key] = BinaryBlock(self, prefix, len(names), None, names, watch)
        return self._binaries[key]

    def _pointer_kind(self, prefix: str) -> str | None:
        """:func:`~auh_formation.pointer_ports.pointer_kind` of this instance; a partly fixed triple is an error."""
        try:
            return pointer_kind(self.variables, prefix)
        except ValueError as err:
            raise SimulationError(f"{self.name}.{prefix}: {err}", self.name, math.nan) from None

    def set_parameters(self, values: dict, t: float) -> None:
        """Set start values of any type (before or in initialization mode)."""
        self.version += 1
        by_type = collections.defaultdict(list)
        for name, value in values.items():
            var = self.variables[name]
            by_type[var.type].append((var.valueReference, value, name))
        for kind, items in by_type.items():
            setter = getattr(self.fmu, f"set{kind}")  # setReal, setInteger, setBoolean, setString
            names = ", ".join(i[2] for i in items[:3]) + (", ..." if len(items) > 3 else "")
            self._call(f"fmi2Set{kind}({names})", lambda: setter([i[0] for i in items], [i[1] for i in items]), t)

    def integer_reader(self, name: str):
        """A function ``read(t) -> int`` of the Integer ``name``, through :meth:`integers`.

        Like :meth:`RealBlock.get` it reads only if the instance stepped or had an input set
        since the last read; the readers of every watched Integer share that one read. An Integer
        with a fixed binary form of its own (``<name>.base.lo/.base.hi/.size``, one float64 holding
        its value, D62) is read through that: no FMI call a step."""
        if name not in self._integers:
            self.reference(name, "Integer")  # a clear error for a missing or non-Integer variable
            if self._pointer_kind(name) == "fixed":
                mirror = BinaryBlock(self, name, 1, names=[name], kind="Integer")
                self._integers[name] = lambda t: int(mirror.get(t)[0])
            else:
                (i,) = self.watch_integers([name])
                self._integers[name] = lambda t: self.integers(t)[i]
        return self._integers[name]

    def watch_integers(self, names) -> list[int]:
        """Add Integer variables to the instance's shared Integer read; their indices in :meth:`integers`.

        A master may read an FMU's revision counter and its (not fixed) pointer variables every
        step: one ``fmi2GetInteger`` of all of them costs what one of each would (pythonfmu's cost
        is per call), so every Integer a reader or a :class:`BinaryBlock` watches is read together.
        """
        new = [n for n in dict.fromkeys(names) if n not in self._int_index]
        for n in new:
            self.reference(n, "Integer")  # a clear error for a missing or non-Integer variable
            self._int_index[n] = len(self._int_index)
        if new:
            refs = [self.reference(n) for n in self._int_index]
            self._int_vr = (fmi2ValueReference * len(refs))(*refs)
            self._int_values = (fmi2Integer * len(refs))()
            self._int_seen = -1
        return [self._int_index[n] for n in names]

    def integers(self, t: float):
        """The watched Integers (:meth:`watch_integers`), read with one ``fmi2GetInteger`` per version."""
        if self._int_seen != self.version:
            status = self.fmu.dll.fmi2GetInteger(self.component, self._int_vr, len(self._int_vr), self._int_values)
            if status > 1:
                names = list(self._int_index)
                self.fail(f"fmi2GetInteger({', '.join(names[:3])}{', ...' if len(names) > 3 else ''})", status, t)
            self._int_seen = self.version
        return self._int_values

    def get(self, name: str, t: float):
        var = self.variables[name]
        getter = getattr(self.fmu, f"get{var.type}")
        value = self._call(f"fmi2Get{var.type}({name})", lambda: getter([var.valueReference]), t)[0]
        return value.decode() if isinstance(value, bytes) else value

    # -- errors ----------------------------------------------------------------
    def fail(self, what: str, status: int, t: float):
        raise SimulationError(f"{self.name}: {what} returned {status_name(status)} "
                              f"at t = {t:.6g} s{self._recent()}", self.name, t)

    def _call(self, what: str, call, t: float):
        try:
            return call()
        except SimulationError:
            raise
        except Exception as err:
            status = getattr(err, "status", None)
            detail = f"returned {status_name(status)}" if isinstance(status, int) else f"failed: {err}"
            raise SimulationError(f"{self.name}: {what} {detail} at t = {t:.6g} s{self._recent()}", self.name, t) from None

    def _recent(self) -> str:
        problems = [m for s, m in self.messages if s >= 1]
        return ("; the FMU said: " + " | ".join(problems[-3:])) if problems else ""

    def _on_log(self, env, instance, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        # [reliability hook] pythonfmu's generic tail after the FMU's own error message
        text = pythonfmu_tail(text, any(s >= 3 for s, _ in self.messages))
        if text is None:
            return
        self.messages.append((status, text))
        if self._log is not None:
            self._log(self.name, status_name(status), text)


class BinaryBlock:
    """A float64 buffer exchanged through an FMU's pointer variables (ASAM OSMP's binary variable).

    The FMU declares three Integer variables ``<name>.base.lo``, ``<name>.base.hi`` (the
    address, lower and upper 32 bits) and ``<name>.size`` (bytes), see
    :mod:`auh_formation.pointer_ports`; they are valid only within one process.

    * For **outputs** (OSMP's, not fixed), :meth:`get` returns a numpy view of the FMU's buffer (no
      copy, no per-value call), re-reading the three Integers whenever the instance may have
      changed (the address is valid until the next doStep or free). With ``watch`` (a block
      read at every step) they are read with the instance's other watched Integers; without, by
      the block itself when it is read, so that an FMU that fills the buffer when its address is
      read (e.g. outputs computed on demand) does so only then. With ``names``, the first two
      reads (at t_0 many outputs can still be alike, e.g. zero) and the first at any new address
      are compared with ``fmi2GetReal`` of those Real variables: an FMU whose buffer holds other
      values, or another order, is an error.
    * A **fixed** output (the three Integers are calculated parameters of variability ``fixed``,
      :func:`~auh_formation.pointer_ports.is_fixed`: FMI 2.0 forbids them to change after
      Initialization Mode) is read like an unwatched one until the instance has left
      Initialization Mode, then once more, and from then on only its buffer: no FMI call at all.
      At the first read after every :attr:`RECHECK` versions of the instance, and by
      :meth:`Slave.recheck_pointers` (at the end of a run), the three are read again and the values
      compared with ``fmi2GetReal``: an FMU that moved its buffer all the same is an error within
      that many steps, not a run of wrong numbers.
    * For **inputs**, :attr:`values` is the master's buffer of ``count`` float64 (its own,
      or ``values``, e.g. a row of the master's neighbour-sum matrix, which must stay alive
      while attached); :meth:`attach` hands its address to the FMU once (one
      fmi2SetInteger), after which the master only updates :attr:`values` in place before
      each doStep. :meth:`detach` switches the FMU back to its Real ports.

    ``names`` (optional) are the variables the buffer stands for, named in errors: Reals, or with
    ``kind="Integer"`` Integers (each held as a float64, exact up to 2**53), checked with
    ``fmi2GetInteger``.
    """

    CHECKED_READS = 2  #: reads at new versions compared with fmi2GetReal (see the class docstring)
    RECHECK = 1000  #: a fixed output's pointer and values are checked again after this many instance versions

    def __init__(self, slave: Slave, name: str, count: int, values: np.ndarray | None = None, names=None,
                 watch: bool = True, kind: str = "Real"):
        self.slave, self.name, self.count, self.kind = slave, name, count, kind
        self.stands_for = list(names) if names is not None else None  # the variables (of `kind`) it holds
        self.names = self.stands_for or [f"{name}[{i}]" for i in range(count)]  # for errors
        pointer = pointer_triple(name)
        refs = [slave.reference(n, "Integer") for n in pointer]
        declared = slave._pointer_kind(name)
        self.fixed, self.output = declared == "fixed", declared != "input"
        self.values = None
        self.watched = watch and self.output and not self.fixed
        if self.watched:  # read with the instance's other watched Integers
            self._indices = slave.watch_integers(pointer)
        else:  # an output read by this block when it is read, or the master's buffer of an input
            self._indices = (0, 1, 2)
            self.vr, self.ints = (fmi2ValueReference * 3)(*refs), (fmi2Integer * 3)()
        self._checked_at = 0  # the instance's version at the last read of a fixed pointer
        if self.fixed:
            slave.fixed_blocks.append(self)  # forgotten at a new instantiation, rechecked at the end of a run
        if not self.output:  # the master's buffer: its own, or one it passes (e.g. a row of A @ W)
            self.values = np.zeros(count) if values is None else values
            if not (self.values.dtype == np.float64 and self.values.flags.c_contiguous and self.values.size == count):
                raise ValueError(f"{slave.name}.{name}: the buffer must be {count} contiguous float64")
        self.forget()  # nothing read yet

    def get(self, t: float) -> np.ndarray:
        """The FMU's buffer as a read-only float64 view of ``count`` values (outputs)."""
        slave = self.slave
        if self.version != slave.version:
            settled = self.fixed and self._settled
            if settled and slave.version - self._checked_at < self.RECHECK:
                key = self._key  # a fixed pointer, read after Initialization Mode: the buffer only
            else:
                key = self._pointer(t)
                if settled:  # a recheck: the same address, and the values (below)
                    self._same_address(key, t)
                    if self.stands_for is not None:
                        self._checks_left = max(self._checks_left, 1)
                self._settled, self._checked_at = slave.initialized, slave.version
            if key != self._key:
                address, size = join_address(key[0], key[1]), key[2]
                if address == 0 or size != 8 * self.count:
                    raise SimulationError(f"{slave.name}.{self.name}: the FMU published address {address:#x} and "
                                          f"{size} bytes, expected {8 * self.count} bytes", slave.name, t)
                self.values = float64_view(address, size)
                self.values.flags.writeable = False  # the FMU's memory: read only
                if self.stands_for is not None:  # a new address is checked once more
                    self._checks_left = max(self._checks_left, 1)
            if self._checks_left:
                self._check(t)  # before the key is kept: a read that failed the check is checked again
                self._checks_left -= 1
            self._key = key
            check_finite(slave.name, self.names, self.values, t)  # as RealBlock.get
            self.version = slave.version
        return self.values

    def recheck(self, t: float) -> None:
        """A fixed output read after Initialization Mode: its pointer read again, and its values compared
        with ``fmi2GetReal`` (``fmi2GetInteger``), now."""
        if self.fixed and self._settled:
            self._same_address(self._pointer(t), t)
            if self.stands_for is not None:
                self._check(t)

    def forget(self) -> None:
        """Nothing read yet (or the instance was instantiated anew): read the pointer as the first time."""
        self.version, self._key = -1, None
        self._settled = False  # the pointer was read after Initialization Mode (what a fixed output needs)
        self._checks_left = self.CHECKED_READS if self.stands_for is not None else 0

    def _same_address(self, key: tuple[int, int, int], t: float) -> None:
        if key != self._key:
            slave = self.slave
            raise SimulationError(
                f"{slave.name}.{self.name}: the FMU moved its buffer from {join_address(self._key[0], self._key[1]):#x} "
                f"({self._key[2]} bytes) to {join_address(key[0], key[1]):#x} ({key[2]} bytes) although "
                f"{self.name}.base.lo/.base.hi/.size are fixed calculated parameters: the FMU must update that array "
                "in place, or declare the three as discrete outputs", slave.name, t)

    def _pointer(self, t: float) -> tuple[int, int, int]:
        """``(base.lo, base.hi, size)`` as the FMU gives them now."""
        ints = self.slave.integers(t) if self.watched else self._read_pointer(t)
        i, j, k = self._indices
        return ints[i], ints[j], ints[k]

    def _read_pointer(self, t: float):
        slave = self.slave
        status = slave.fmu.dll.fmi2GetInteger(slave.component, self.vr, 3, self.ints)
        if status > 1:
            slave.fail(f"fmi2GetInteger({self.name}.base.lo..size)", status, t)
        return self.ints

    def _check(self, t: float) -> None:
        """The view against fmi2GetReal (or fmi2GetInteger) of the variables the buffer stands for."""
        if self.kind == "Integer":
            real = np.array([self.slave.get(n, t) for n in self.stands_for], dtype=float)
        else:
            real = self.slave.block(self.stands_for).get(t)  # raises for a non-finite value
        differ = np.flatnonzero(real != self.values)
        if differ.size:
            i = int(differ[0])
            raise SimulationError(
                f"{self.slave.name}.{self.name}: the FMU's buffer does not hold the values of {self.stands_for[0]}.."
                f"{self.stands_for[-1]}: {self.stands_for[i]} is {real[i]!r} by fmi2Get{self.kind} and {self.values[i]!r} in the "
                f"buffer (its binary variable must hold exactly these {self.kind} variables, in this order)",
                self.slave.name, t)

    def attach(self, t: float) -> None:
        """Give the FMU the address of :attr:`values` (inputs); it reads them at each doStep."""
        self._set((*split_address(self.values.ctypes.data), self.values.nbytes), t)

    def detach(self, t: float) -> None:
        """Back to the FMU's Real ports (size 0, null address)."""
        self._set((0, 0, 0), t)

    def _set(self, ints, t: float) -> None:
        slave = self.slave
        self.ints[:] = ints
        status = slave.fmu.dll.fmi2SetInteger(slave.component, self.vr, 3, self.ints)
        slave.version += 1
        if status > 1:
            slave.fail(f"fmi2SetInteger({self.name}.base.lo..size)", status, t)
