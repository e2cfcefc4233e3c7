"""Binary (pointer) ports for pythonfmu slaves, after ASAM OSMP's notional binary variable.

FMI 2.0 has no binary type. ASAM OSMP (Open Simulation Interface Sensor Model Packaging)
exchanges a buffer as three ``Integer`` variables ``<name>.base.lo``, ``<name>.base.hi``
and ``<name>.size``: the lower and upper 32 bits of the buffer's address (each as a
signed ``fmi2Integer``, two's complement) and its length in bytes. The address is valid
only inside the process that owns the buffer, so only a master in the same process can
use it; every other host sees three ordinary Integer variables and keeps using the Real
ports next to them.

Here a buffer is a contiguous block of float64 in the order of the Real ports it
mirrors (row-major ``name[j,k]``):

* :class:`PointerOutput`: the slave publishes the address of one of its own arrays
  (valid until the next ``fmi2DoStep`` or ``fmi2FreeInstance``). A *fixed* one declares its
  three Integers as FMI calculated parameters of variability ``fixed``: the address is that of
  an array the slave updates in place, the same from instantiation to ``fmi2FreeInstance``, so
  a master in the process reads it once after Initialization Mode and then only the buffer
  (no FMI call per step; docs/deviations.md D62);
* :class:`GatheredOutput`: a pointer output of a buffer whose slices are several of the slave's
  ports (e.g. every output a results table records), refreshed when its address is read, so a
  master reads them all with one ``fmi2GetInteger`` instead of per-value calls;
* :class:`PointerInput`: the master writes the address of *its* buffer; the slave reads
  from it at ``fmi2DoStep``. Size 0 or a null address (the default) means "not used".
"""

from __future__ import annotations

import ctypes

import numpy as np
from pythonfmu.enums import Fmi2Causality, Fmi2Variability
from pythonfmu.variables import Integer

_MASK = 0xFFFFFFFF

#: The three Integer variables of a binary variable ``<prefix>``, in this order.
SUFFIXES = ("base.lo", "base.hi", "size")


def pointer_triple(prefix: str) -> list[str]:
    """``[<prefix>.base.lo, <prefix>.base.hi, <prefix>.size]``."""
    return [f"{prefix}.{suffix}" for suffix in SUFFIXES]


def has_pointer(names, prefix: str) -> bool:
    """Whether the variable names ``names`` (a set or a dict) hold the binary variable ``prefix``."""
    return all(name in names for name in pointer_triple(prefix))


def pointer_variables(names) -> set[str]:
    """The names among ``names`` that make up binary variables (all three present): an address in
    the FMU's process, which says nothing about the model and changes from run to run."""
    names = set(names)
    prefixes = [name[:-len(".base.lo")] for name in names if name.endswith(".base.lo")]
    return {name for prefix in prefixes if has_pointer(names, prefix) for name in pointer_triple(prefix)}


def _signed32(value: int) -> int:
    return value - (1 << 32) if value & 0x80000000 else value


def split_address(address: int) -> tuple[int, int]:
    """``(lo, hi)``: the lower and upper 32 bits of a 64-bit address as signed fmi2Integer values."""
    return _signed32(address & _MASK), _signed32((address >> 32) & _MASK)


def join_address(lo: int, hi: int) -> int:
    """The address of :func:`split_address`'s ``(lo, hi)`` (either sign convention)."""
    return ((hi & _MASK) << 32) | (lo & _MASK)


def float64_view(address: int, size_bytes: int) -> np.ndarray:
    """A writable numpy view of ``size_bytes / 8`` float64 at ``address`` (no copy).

    The caller guarantees that the memory is a live float64 buffer of this process.
    """
    return np.ctypeslib.as_array((ctypes.c_double * (size_bytes // 8)).from_address(address))


def _integer(slave, name: str, causality, description: str, getter, setter=None,
             variability=Fmi2Variability.discrete) -> None:
    var = Integer(name, causality=causality, variability=variability, description=description,
                  getter=getter, setter=setter)
    slave.register_variable(var, nested=False)


def is_fixed(variable) -> bool:
    """Whether a pointer Integer (an fmpy ScalarVariable) is fixed: a calculated parameter of
    variability ``fixed``, whose value FMI 2.0 forbids to change after Initialization Mode."""
    return variable.causality == "calculatedParameter" and variable.variability == "fixed"


def pointer_kind(variables: dict, prefix: str) -> str | None:
    """How the binary variable ``prefix`` is declared among ``variables`` (fmpy ScalarVariables by
    name): ``"fixed"`` (:func:`is_fixed`), ``"output"`` or ``"input"``; None if one of its three
    Integers is missing. Raises :class:`ValueError` naming the Integers of a triple only partly fixed."""
    triple = pointer_triple(prefix)
    if not has_pointer(variables, prefix):
        return None
    fixed = [is_fixed(variables[name]) for name in triple]
    if any(fixed) and not all(fixed):
        raise ValueError(f"{', '.join(n for n, f in zip(triple, fixed) if f)} fixed but "
                         f"{', '.join(n for n, f in zip(triple, fixed) if not f)} not: the three must all be "
                         "calculated parameters of variability fixed, or none")
    return "fixed" if fixed[0] else "output" if variables[triple[0]].causality == "output" else "input"


class PointerOutput:
    """Publish the address of ``array`` (contiguous float64) as ``<name>.base.lo/.base.hi/.size``.

    ``refresh``, if given, is called before ``<name>.base.lo`` is read (as for the Real ports): a
    reader needs it to form the address, and reads it again after every doStep. With ``fixed``
    the three are calculated parameters (variability ``fixed``): the slave promises to update
    ``array`` in place at every doStep, and a master reads the address once (then ``refresh`` is
    not called at every step: a fixed output holds its values without being asked).
    """

    def __init__(self, slave, name: str, array: np.ndarray, description: str, refresh=None, fixed: bool = False):
        if not (array.dtype == np.float64 and array.flags.c_contiguous):
            raise ValueError(f"{name}: a pointer output needs a contiguous float64 array")
        self.array = array
        lo, hi = split_address(array.ctypes.data)

        def read_lo():
            if refresh is not None:
                refresh()
            return lo

        causality, variability = (Fmi2Causality.calculatedParameter, Fmi2Variability.fixed) if fixed else \
            (Fmi2Causality.output, Fmi2Variability.discrete)
        lifetime = "fixed from instantiation to fmi2FreeInstance" if fixed else "valid until the next fmi2DoStep"
        lo_text = f"lower 32 bits of the address (OSMP-style binary variable, {lifetime})"
        for suffix, text, getter in (("base.lo", lo_text, read_lo),
                                     ("base.hi", "upper 32 bits of the address", lambda: hi),
                                     ("size", "size in bytes (8 per value)", lambda: array.nbytes)):
            _integer(slave, f"{name}.{suffix}", causality, f"{description}: {text}", getter, variability=variability)


class GatheredOutput(PointerOutput):
    """A :class:`PointerOutput` of ``buffer``, whose consecutive slices are ``arrays`` (the slave's ports,
    made with ``PortMap.vector(..., out=...)``), in order.

    ``refresh`` (the ports' own, for outputs computed on demand) runs whenever ``<name>.base.lo`` is
    read: the ports are the one place the slave writes, so a read copies nothing. (So it is never
    fixed: a fixed output is read without asking.)
    """

    def __init__(self, slave, name: str, arrays, description: str, refresh=None, *, buffer: np.ndarray):
        at = buffer.ctypes.data
        for part in (a.ravel() for a in arrays):  # views (ravel of a contiguous port): the ports themselves
            if part.ctypes.data != at or part.base is None:
                raise ValueError(f"{name}: the ports must be the buffer's consecutive slices, in order")
            at += part.nbytes
        if at != buffer.ctypes.data + buffer.nbytes:
            held = (at - buffer.ctypes.data) // 8
            raise ValueError(f"{name}: the ports hold {held} values, the buffer {buffer.size}")
        super().__init__(slave, name, buffer, description, refresh=refresh)


class PointerInput:
    """Three Integer inputs ``<name>.base.lo/.base.hi/.size`` through which a master hands over a buffer.

    ``values`` holds ``[lo, hi, size]`` (a list, so it can be part of the FMU state). The view
    of the buffer is worked out again only after one of the three was set: a slave asks for it
    at every doStep. ``ports`` (optional): the Real ports the buffer stands for, in order
    (``count`` values in all), which :meth:`read` fills from it.
    """

    def __init__(self, slave, name: str, count: int, description: str, ports=()):
        self.name, self.count, self.values = name, count, [0, 0, 0]
        self.ports = tuple(ports)
        if self.ports and sum(a.size for a in self.ports) != count:
            raise ValueError(f"{name}: the ports hold {sum(a.size for a in self.ports)} values, the buffer {count}")
        self._view, self._stale = None, True
        self._parts = ()  # the view cut into the ports' slices (when the view changes)
        inp = Fmi2Causality.input
        for i, (suffix, text) in enumerate((("base.lo", "lower 32 bits of the address (OSMP binary variable; 0 = "
                                                         "use the Real ports)"),
                                            ("base.hi", "upper 32 bits of the address"),
                                            ("size", f"size in bytes, 0 or {8 * count} (0 = use the Real ports)"))):
            _integer(slave, f"{name}.{suffix}", inp, f"{description}: {text}", lambda i=i: self.values[i],
                     lambda v, i=i: self._set(i, v))

    def _set(self, i: int, value) -> None:
        self.values[i] = int(value)
        self._stale = True

    def view(self) -> np.ndarray | None:
        """The master's buffer as a float64 array of ``count`` values, or ``None`` if not in use.

        Raises :class:`ValueError` (one line, naming the variable and the fix) for a size
        that is neither 0 nor ``8 count`` bytes (at every call, until the size is fixed).
        """
        if self._stale:
            lo, hi, size = self.values
            address = join_address(lo, hi)
            if size != 0 and address != 0 and size != 8 * self.count:
                raise ValueError(f"{self.name}.size: {size} bytes, expected {8 * self.count} ({self.count} float64) "
                                 "or 0 to use the Real ports")
            self._view = None if size == 0 or address == 0 else float64_view(address, size)
            bounds = np.cumsum([0] + [a.size for a in self.ports])
            self._parts = () if self._view is None else tuple(self._view[a:b] for a, b in zip(bounds[:-1], bounds[1:]))
            self._stale = False
        return self._view

    def read(self) -> None:
        """Copy the master's buffer, when one is in use, into the ports, so that the ports, and the
        FMU state, hold the values the step uses."""
        if self.view() is not None:
            for port, part in zip(self.ports, self._parts):
                port[:] = part
