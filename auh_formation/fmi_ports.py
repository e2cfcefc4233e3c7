"""Vector ports for pythonfmu slaves, and the slave base class that uses them.

FMI 2 has only scalar variables, so a 6-DOF vector ``eta`` is exposed as ``eta[1]`` ..
``eta[6]``. :class:`PortMap` registers such a family over one numpy array that the
slave updates in place, and answers ``fmi2GetReal``/``fmi2SetReal`` for a whole family
with one slice copy instead of one Python call per value (pythonfmu's default costs about
1 us a value; the network-weight ports carry 1,200 values each way every step).

The slave classes use it through :class:`PortSlave`::

    class MySlave(PortSlave):
        state_attributes = ("x",)          # FMU state besides the ports and the time

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.eta = self.ports.vector("eta", np.zeros(6), OUTPUT, POSE_UNITS, "pose")

        def do_step(self, current_time, step_size): ...
"""

from __future__ import annotations

import copy
import enum
import functools
import io
import json
import math
import types
import zipfile
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

PARAMETER = Fmi2Causality.parameter
INPUT = Fmi2Causality.input
OUTPUT = Fmi2Causality.output

POSE_UNITS = ("m", "m", "m", "rad", "rad", "rad")
VELOCITY_UNITS = ("m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s")
ACCELERATION_UNITS = ("m/s2", "m/s2", "m/s2", "rad/s2", "rad/s2", "rad/s2")
LOAD_UNITS = ("N", "N", "N", "N.m", "N.m", "N.m")
DOF_NAMES = ("x", "y", "z", "phi", "theta", "psi")
BODY_DOF_NAMES = ("surge", "sway", "heave", "roll", "pitch", "yaw")

#: SI base-unit exponents of every unit the FMUs use (FMI 2.0 UnitDefinitions).
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
    "1/s3": {"s": -3},
    "m": {"m": 1},
    "rad": {"rad": 1},
    "m/s": {"m": 1, "s": -1},
    "rad/s": {"rad": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "rad/s2": {"rad": 1, "s": -2},
    "kg": {"kg": 1},
    "kg.m": {"kg": 1, "m": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "N.s2/m2": {"kg": 1, "m": -1},
    "N.m.s2/rad2": {"kg": 1, "m": 2, "rad": -2},
}


_KEEP_ALIVE: list = []
_LIVE: "weakref.WeakSet" = weakref.WeakSet()  # every PortSlave instance (for _fmu_state_from_bytes)


def fail(slave, message: str, error: type[Exception] = RuntimeError):
    """Log ``message`` as an FMI error and raise, so the FMI call returns fmi2Fatal.

    pythonfmu (0.7) releases the slave, its class and its log queue once when a Python
    exception crosses into C++ and once more in fmi2FreeInstance (``cleanPyObject``
    does ``Py_XDECREF`` without clearing the pointers). One extra reference to each,
    kept here, balances the second release; without it the class object is freed while
    in use and the interpreter crashes at a later garbage collection.
    """
    slave.log(message, Fmi2Status.error)
    _KEEP_ALIVE.append((slave, type(slave), slave.log_queue))
    err = error(message)
    err.reported = True  # (a guarded accessor passes it on as it is)
    raise err


def _reported(slave, call: str, err: Exception):
    """Raise ``err`` as it is if :func:`fail` raised it, else through :func:`fail` (naming ``call``):
    every exception that leaves a slave's accessor must keep pythonfmu's extra references."""
    if getattr(err, "reported", False):
        raise err
    fail(slave, f"{slave.instance_name}: {call}: {type(err).__name__}: {err}", type(err))


class UnitReal(Real):
    """A pythonfmu ``Real`` that also writes the ``unit`` attribute and an exact start value."""

    def __init__(self, name: str, unit: str | None = None, **kwargs):
        super().__init__(name, **kwargs)
        self.unit = unit

    def to_xml(self):
        element = super().to_xml()
        real = element.find("Real")
        if self.unit:
            real.set("unit", self.unit)
        if self.start is not None:
            real.set("start", repr(float(self.start)))  # pythonfmu's %.16g does not round-trip
        return element


class _Family:
    """What the elements of one vector port share (see :class:`_Element`)."""

    __slots__ = ("name", "shape", "first", "units", "causality", "variability", "description", "labels", "array",
                 "refresh")

    def __init__(self, name, shape, first, units, causality, description, labels, array, refresh):
        self.name, self.shape, self.first, self.units = name, shape, first, units
        self.causality, self.variability = causality, _variability(causality)
        self.description, self.labels, self.array, self.refresh = description, labels, array, refresh


class _Element(UnitReal):
    """One element of a vector port: the variable ``UnitReal(...)`` and ``Fmi2Slave.register_variable``
    make, as one small object whose attributes are computed from its family and index when asked.

    A controller has 2,633 variables. Built through pythonfmu's constructors each was some five
    objects the garbage collector tracks (the variable, its attribute dicts, getter and setter), and
    an instance took 37-47 ms while other instances were alive, four fifths of it in collections.
    pythonfmu's ``Real`` keeps its attributes in name-mangled dicts its methods read (``to_xml``), so
    those are properties here; tests/test_fmus_foundation.py compares every attribute with the
    variable pythonfmu builds, so a pythonfmu that stores them otherwise fails there.
    """

    _start = None  # set by Fmi2Slave.to_xml for the variables that need a start value

    def __init__(self, family: _Family, index: int):
        self._family, self._index = family, index

    @property
    def _ScalarVariable__attrs(self) -> dict:
        f, i = self._family, self._index
        return {"name": self.name, "valueReference": f.first + i,
                "description": f"{f.description} ({f.labels[i]})" if f.labels else f.description,
                "causality": f.causality, "variability": f.variability, "initial": None}

    @property
    def _Real__attrs(self) -> dict:
        return {"start": self.start}

    @property
    def start(self):
        return self._start

    @start.setter
    def start(self, value):
        self._start = value

    @property
    def name(self) -> str:
        f, i = self._family, self._index
        if len(f.shape) <= 1:
            return f"{f.name}[{i + 1}]"
        return f"{f.name}[{','.join(str(j + 1) for j in np.unravel_index(i, f.shape))}]"

    @property
    def local_name(self) -> str:
        return self.name.rpartition(".")[2]

    @property
    def value_reference(self) -> int:  # the family's position: read-only (pythonfmu sets it once, at registration)
        return self._family.first + self._index

    @property
    def unit(self):
        units = self._family.units
        return units if units is None or isinstance(units, str) else units[self._index]

    @property
    def getter(self):
        array, i, refresh = self._family.array, self._index, self._family.refresh
        if refresh is None:
            return lambda: float(array[i])
        return lambda: (refresh(), float(array[i]))[1]

    @property
    def setter(self):
        if self._family.causality == OUTPUT:
            return None
        array, i = self._family.array, self._index
        return lambda v: array.__setitem__(i, v)


def _a(word: str) -> str:
    """``word`` with its indefinite article (``an Integer``, ``a Real``)."""
    return f"{'an' if word[:1].lower() in 'aeiou' else 'a'} {word}"


def describe(var, vr: int) -> str:
    """A variable for a message: ``the Integer output 'mode' (valueReference 37)``, or that none has ``vr``."""
    if var is None:
        return f"valueReference {vr} (no variable has it)"
    kind = next((k.__name__ for k in (Real, Integer, Boolean, String) if isinstance(var, k)), type(var).__name__)
    return f"the {kind} {var.causality.name} {var.name!r} (valueReference {vr})"


def refuse_setting(slave, var) -> None:
    """:func:`fail` unless FMI 2.0 lets a host set ``var`` now: an input any time, a (fixed) parameter
    before fmi2ExitInitializationMode, nothing else (sec. 2.2.7, Table 2.2)."""
    causality = var.causality
    if causality == INPUT or (causality == PARAMETER and not slave.initialized):
        return
    if causality == PARAMETER:
        fail(slave, f"{slave.instance_name}: {var.name} is a fixed parameter: set it before "
                    "fmi2ExitInitializationMode, it cannot change during a run", TypeError)
    fail(slave, f"{slave.instance_name}: {var.name} is {_a(causality.name)}: only inputs and parameters can be set",
         TypeError)


def non_finite_input(named) -> str | None:
    """``input name[i] = value is not finite`` for the first such value of the ``(name, values)`` pairs
    (a matrix element as ``name[j,k]``, a scalar without an index), or None."""
    for name, values in named:
        scalar, values = np.ndim(values) == 0, np.atleast_1d(values)
        bad = np.argwhere(~np.isfinite(values))
        if bad.size:
            index = "" if scalar else "[" + ",".join(str(i + 1) for i in bad[0]) + "]"
            return f"input {name}{index} = {values[tuple(bad[0])]} is not finite"
    return None


def _variability(causality: Fmi2Causality) -> Fmi2Variability:
    return Fmi2Variability.fixed if causality == PARAMETER else Fmi2Variability.continuous


class PortMap:
    """Scalar FMI variables over numpy arrays, with bulk get and set.

    Parameters
    ----------
    slave : pythonfmu.Fmi2Slave
        The slave whose variables are registered. Value references are the
        registration order, so each family occupies a contiguous range.
    """

    def __init__(self, slave):
        self.slave = slave
        self._blocks: dict[int, tuple[list[int], np.ndarray, object, Fmi2Causality]] = {}  # refs, array, refresh, causality
        self._plans: dict[tuple[int, ...], list | None] = {}  # value-reference list -> whole blocks, or None
        self._arrays: dict[str, np.ndarray] = {}
        self._parameters: list[str] = []
        self._scalars: list[str] = []  # slave attributes behind scalar variables

    def vector(
        self,
        name: str,
        values: Sequence[float] | np.ndarray,
        causality: Fmi2Causality,
        units: str | Sequence[str] | None,
        description: str,
        labels: Sequence[str] | None = None,
        refresh=None,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Register ``name[1] .. name[n]`` over a new array initialised to ``values``.

        A 2-D ``values`` gives matrix names ``name[i,j]`` (row-major value references).
        ``units`` is one unit for all elements or one per element; ``labels`` are
        appended to each element's description (e.g. the DOF names). ``refresh``, if
        given, is called before the values are read, so an output that is expensive to
        compute can be computed only when somebody asks for it. ``out``: the array to hold
        the values instead of a new one (contiguous float64 of the same size, e.g. a slice of
        a buffer several ports share). Returns the flat array, which the slave must update in
        place (``a[:] = ...``).
        """
        values = np.asarray(values, dtype=float)
        if out is None:
            array = values.ravel().copy()
        elif out.dtype == np.float64 and out.flags.c_contiguous and out.size == values.size:
            array = out
            array[:] = values.ravel()
        else:
            raise ValueError(f"{name}: out must be {values.size} contiguous float64, got {out.size} "
                             f"{'contiguous' if out.flags.c_contiguous else 'strided'} {out.dtype}")
        n = array.size
        if not (units is None or isinstance(units, str)) and len(units) != n:
            raise ValueError(f"{name}: {len(units)} units for {n} values")
        variables = self.slave.vars
        first = len(variables)
        family = _Family(name, values.shape, first, units if units is None or isinstance(units, str) else tuple(units),
                         causality, description, tuple(labels) if labels else None, array, refresh)
        # what Fmi2Slave.register_variable does for a variable that brings its getter and setter (its
        # search for a setter among the slave's attributes finds none for an element name)
        variables.update((first + i, _Element(family, i)) for i in range(n))
        self._blocks[first] = (list(range(first, first + n)), array, refresh, causality)
        self._arrays[name] = array
        if causality == PARAMETER:
            self._parameters.append(name)
        return array

    def scalar(self, name: str, value, causality: Fmi2Causality, unit: str | None, description: str):
        """Register one variable stored as the slave attribute ``name``; its type follows ``value``.

        ``causality=None`` registers a structural constant (causality local, variability
        constant), e.g. the network size fixed when the FMU is built.
        """
        setattr(self.slave, name, value)
        kwargs = dict(causality=causality, description=description)
        if causality in (PARAMETER, None):
            self._parameters.append(name)
        if causality is not None:
            self._scalars.append(name)
        if causality is None:
            var = Integer(name, causality=Fmi2Causality.local, variability=Fmi2Variability.constant,
                          initial=Fmi2Initial.exact, description=description, start=value)
            self.slave.register_variable(var, nested=False)
            return
        discrete = Fmi2Variability.fixed if causality == PARAMETER else Fmi2Variability.discrete
        if isinstance(value, bool):
            var = Boolean(name, variability=discrete, **kwargs)
        elif isinstance(value, int):
            var = Integer(name, variability=discrete, **kwargs)
        elif isinstance(value, str):
            var = String(name, variability=Fmi2Variability.fixed, **kwargs)
        else:
            setattr(self.slave, name, float(value))
            var = UnitReal(name, unit=unit, variability=_variability(causality), **kwargs)
        self.slave.register_variable(var, nested=False)

    def parameters(self) -> dict:
        """Every parameter by name: vectors as array copies, scalars as values."""
        return {n: self._arrays[n].copy() if n in self._arrays else getattr(self.slave, n) for n in self._parameters}

    # -- bulk access --------------------------------------------------------------
    def _plan(self, vrs: list[int]) -> list | None:
        """The vector blocks whose value references, in order, are exactly ``vrs``, or None.

        A master reads or writes several vectors in one call (e.g. ``eta_d`` and
        ``eta_d_dot``); per-value access checks each variable's type and costs several
        times more. Cached per list: a master repeats the same calls every step.
        """
        key = tuple(vrs)
        if key not in self._plans:
            plan, pos = [], 0
            while pos < len(vrs):
                block = self._blocks.get(vrs[pos])
                if block is None or vrs[pos:pos + len(block[0])] != block[0]:
                    plan = None
                    break
                plan.append(block)
                pos += len(block[0])
            self._plans[key] = plan or None
        return self._plans[key]

    def get_real(self, vrs: list[int]) -> list[float]:
        plan = self._plan(vrs)
        if plan is not None:
            out = []
            for _, array, refresh, _ in plan:
                if refresh is not None:
                    refresh()
                out += array.tolist()
            return out
        variables = self.slave.vars
        out = []
        for vr in vrs:
            var = variables.get(vr)
            if not isinstance(var, Real):
                fail(self.slave, f"{self.slave.instance_name}: {describe(var, vr)} is not a Real", TypeError)
            out.append(float(var.getter()))
        return out

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        plan = self._plan(vrs)
        settable = (INPUT,) if self.slave.initialized else (INPUT, PARAMETER)
        if plan is not None and all(block[3] in settable for block in plan):  # else: per value, naming a refusal
            pos = 0
            for refs, array, _, _ in plan:
                array[:] = values[pos:pos + len(refs)]
                pos += len(refs)
            return
        variables = self.slave.vars
        for vr, value in zip(vrs, values):
            var = variables.get(vr)
            if not isinstance(var, Real):
                fail(self.slave, f"{self.slave.instance_name}: {describe(var, vr)} is not a Real", TypeError)
            refuse_setting(self.slave, var)
            var.setter(value)

    # -- FMU state ----------------------------------------------------------------
    def get_state(self, attributes: Sequence[str]) -> dict:
        """A deep copy of every port (arrays and scalars) and of the slave's named ``attributes``."""
        state = {name: a.copy() for name, a in self._arrays.items()}
        for name in [*self._scalars, *attributes]:
            state["." + name] = copy.deepcopy(getattr(self.slave, name))
        return state

    def set_state(self, state: dict) -> None:
        """Restore a state taken by :meth:`get_state` (copies, so the state stays reusable)."""
        for key, value in state.items():
            if key.startswith("."):
                setattr(self.slave, key[1:], copy.deepcopy(value))
            else:
                self._arrays[key][:] = value


#: First bytes of a serialised FMU state (format version 1): the magic, then an
#: uncompressed .npz archive (``tree``: the JSON structure, ``a0``, ``a1``, ...: the arrays).
STATE_MAGIC = b"AUH-FMU-STATE v1\n"


class StateError(ValueError):
    """Bytes that are not a serialised state of this FMU (malformed, or another structure)."""


def serialize(state: dict) -> bytes:
    """Serialise a state of :meth:`PortMap.get_state` as data only: JSON and .npy arrays.

    Objects (the slaves' models) are written as the tree of their attributes; arrays
    bit for bit through ``np.save``; functions and classes are not written (they are
    configuration, restored from the receiving instance). Nothing in the bytes can
    name code to run: :func:`deserialize` reads them back only into a template.
    """
    arrays: list[np.ndarray] = []
    tree = _encode(state, arrays, {}, "state")
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as z:
        z.writestr("tree.json", json.dumps(tree, separators=(",", ":")))
        for i, a in enumerate(arrays):
            member = io.BytesIO()
            np.save(member, a, allow_pickle=False)
            z.writestr(f"a{i}.npy", member.getvalue())
    return STATE_MAGIC + buffer.getvalue()


@dataclass(frozen=True)
class SerializedState:
    """A state read back by :func:`deserialize`: plain data (a JSON tree and numpy arrays)."""

    tree: object
    arrays: tuple

    def into(self, template: dict) -> dict:
        """This state read into a deep copy of ``template``, a state of the receiving
        instance (:meth:`PortMap.get_state`): every value must have the template's type,
        shape and structure, so nothing outside the copy changes. Raises :class:`StateError`."""
        return _restore(copy.deepcopy(template), self.tree, list(self.arrays), "state")


def deserialize(data: bytes) -> SerializedState:
    """Read bytes written by :func:`serialize`, as data only (never unpickled).

    Raises :class:`StateError` for anything else: wrong magic, a broken or compressed
    archive, JSON or .npy that does not parse, object arrays (which would need pickle).
    """
    data = bytes(data)
    if not data.startswith(STATE_MAGIC):
        raise StateError("not a serialised auh-formation FMU state (wrong magic bytes)")
    try:
        with zipfile.ZipFile(io.BytesIO(data[len(STATE_MAGIC):])) as z:
            members = z.infolist()
            if any(m.compress_type != zipfile.ZIP_STORED or m.file_size > len(data) for m in members):
                raise StateError("the state archive has compressed or oversized members")
            names = [m.filename for m in members]
            if not names or names[0] != "tree.json" or names[1:] != [f"a{i}.npy" for i in range(len(names) - 1)]:
                raise StateError("the state archive does not hold tree.json, a0.npy, a1.npy, ...")
            tree = json.loads(z.read("tree.json").decode("utf-8"))
            arrays = tuple(np.lib.format.read_array(io.BytesIO(z.read(n)), allow_pickle=False) for n in names[1:])
    except StateError:
        raise
    except Exception as err:  # zip, JSON, .npy or pickle refusal: all malformed input
        raise StateError(f"malformed state bytes ({type(err).__name__}: {err})") from None
    return SerializedState(tree, arrays)


_OPAQUE = (types.FunctionType, types.BuiltinFunctionType, types.MethodType, type, types.ModuleType, enum.Enum)


def _encode(value, arrays: list, seen: dict, path: str):
    """The JSON node of ``value``; arrays are appended to ``arrays`` (see :func:`serialize`)."""
    if value is None or type(value) in (bool, int, float, str):  # exact: np.float64 is a float too
        return {"t": "v", "v": value}
    if isinstance(value, _OPAQUE) or callable(value) and not hasattr(value, "__dict__"):
        return {"t": "f"}
    if id(value) in seen:  # the same object again: a reference to its first occurrence
        return {"t": "r", "n": seen[id(value)][0]}
    n = len(seen)
    seen[id(value)] = (n, value)  # (the value kept alive: its id stays unique)
    node = _encode_new(value, arrays, seen, path)
    node["n"] = n
    return node


def _encode_new(value, arrays: list, seen: dict, path: str) -> dict:
    """:func:`_encode` of the first occurrence of an array, a container or an object."""
    if isinstance(value, (np.ndarray, np.generic)):
        array = np.asarray(value)
        if array.dtype.hasobject:
            raise StateError(f"{path}: an object array cannot be serialised")
        arrays.append(array)
        return {"t": "a" if isinstance(value, np.ndarray) else "g", "i": len(arrays) - 1}
    if isinstance(value, (list, tuple)):
        return {"t": "l" if isinstance(value, list) else "u",
                "v": [_encode(v, arrays, seen, f"{path}[{i}]") for i, v in enumerate(value)]}
    if isinstance(value, dict):
        return {"t": "d", "k": [_encode(k, arrays, seen, f"{path} key") for k in value],
                "v": [_encode(v, arrays, seen, f"{path}[{k!r}]") for k, v in value.items()]}
    if hasattr(value, "__dict__"):
        return {"t": "o", "v": {k: _encode(v, arrays, seen, f"{path}.{k}") for k, v in vars(value).items()}}
    raise StateError(f"{path}: cannot serialise a {type(value).__name__}")


def _restore(template, node, arrays: list, path: str, memo: dict | None = None):
    """``template`` with the values of ``node`` (its type, shape and structure checked).

    ``memo`` maps the number ``n`` of each array, container or object restored so far to the
    restored object, so that a reference (``"r"``) restores the sender's sharing: the object
    of its first occurrence, not the receiver's object at that place.
    """
    if not isinstance(node, dict) or "t" not in node:
        raise StateError(f"{path}: malformed node")
    memo = {} if memo is None else memo
    kind = node["t"]
    if kind == "f":
        return template
    if kind == "r":
        n = node.get("n")
        shared = memo.get(n, template) if type(n) is int else template  # (no "n": a state of an earlier version)
        if type(shared) is not type(template):
            raise StateError(f"{path}: expected a {type(template).__name__}, got a shared {type(shared).__name__}")
        return shared
    if isinstance(template, np.ndarray) or hasattr(template, "__dict__"):
        if any(template is v for v in memo.values()):  # restored in place, and already restored once:
            template = copy.copy(template)  # the receiver shares it where the sender did not
    restored = _restore_new(template, node, arrays, path, memo)
    if type(node.get("n")) is int:
        memo[node["n"]] = restored
    return restored


def _restore_new(template, node, arrays: list, path: str, memo: dict):
    """:func:`_restore` of a node that is not a reference."""
    kind = node["t"]
    if kind == "v":
        value = node.get("v")
        if type(value) is not type(template):
            raise StateError(f"{path}: expected a {type(template).__name__}, got {type(value).__name__}")
        return value
    if kind in ("a", "g"):
        i = node.get("i")
        if not isinstance(i, int) or not 0 <= i < len(arrays):
            raise StateError(f"{path}: no array {i!r}")
        array = arrays[i]
        if not isinstance(template, np.ndarray if kind == "a" else np.generic) or \
                array.shape != np.shape(template) or array.dtype != template.dtype:
            raise StateError(f"{path}: expected {type(template).__name__} {np.shape(template)} {np.asarray(template).dtype}, "
                             f"got {array.shape} {array.dtype}")
        if kind == "g":
            return template.dtype.type(array[()])
        template[...] = array
        return template
    items = node.get("v")
    if kind in ("l", "u"):
        if not isinstance(template, list if kind == "l" else tuple) or not isinstance(items, list) \
                or len(items) != len(template):
            raise StateError(f"{path}: expected a {type(template).__name__} of {_len(template)} items")
        restored = [_restore(t, n, arrays, f"{path}[{i}]", memo) for i, (t, n) in enumerate(zip(template, items))]
        return restored if kind == "l" else tuple(restored)
    if kind == "d":
        keys = node.get("k")
        if not isinstance(template, dict) or not isinstance(keys, list) or not isinstance(items, list) \
                or len(keys) != len(template) or len(items) != len(template):
            raise StateError(f"{path}: expected a dict of {_len(template)} items")
        out = {}
        for (key, value), key_node, value_node in zip(template.items(), keys, items):
            if _restore(key, key_node, arrays, f"{path} key", memo) != key:
                raise StateError(f"{path}: unexpected key")
            out[key] = _restore(value, value_node, arrays, f"{path}[{key!r}]", memo)
        return out
    if kind == "o":
        attributes = vars(template) if hasattr(template, "__dict__") else None
        if attributes is None or not isinstance(items, dict) or set(items) != set(attributes):
            raise StateError(f"{path}: expected a {type(template).__name__} with the same attributes")
        if type(node.get("n")) is int:
            memo[node["n"]] = template  # before its attributes: one of them may refer back to it
        for name in list(attributes):
            attributes[name] = _restore(attributes[name], items[name], arrays, f"{path}.{name}", memo)
        return template
    raise StateError(f"{path}: unknown node type {kind!r}")


def _len(value) -> str:
    return str(len(value)) if hasattr(value, "__len__") else "?"


#: how far fmi2DoStep's currentCommunicationPoint may be from the time the slave reached, in step sizes
#: (a master that adds up its steps drifts by rounding: 1e-13 s in 20,000 steps of 0.01 s), besides a
#: rounding error of that time itself (so that a host's short last step is no jump)
TIME_TOLERANCE = 1e-6


def _on_time(current_time: float, reached: float, step_size: float) -> bool:
    return abs(current_time - reached) <= TIME_TOLERANCE * step_size + 1e-12 * (1.0 + abs(reached))


def _step_problem(slave, current_time: float, step_size: float) -> str | None:
    """Why fmi2DoStep(current_time, step_size) cannot be taken, or None (FMI 2.0, sec. 4.2.2)."""
    if not slave.initialized:
        return "fmi2DoStep before fmi2ExitInitializationMode (or after restoring a state taken before it)"
    if not 0.0 < step_size < math.inf:
        return f"communicationStepSize = {step_size!r} s must be a positive finite number"
    if not _on_time(current_time, slave.time, step_size):
        return (f"currentCommunicationPoint = {current_time!r} s, but the last step ended at t = {slave.time!r} s "
                "(restore an FMU state to step from another time)")
    return None


def _checked_step(do_step):
    """``do_step`` behind :func:`_step_problem`, returning False (fmi2Discard) with the reason logged for
    any exception instead of letting one reach pythonfmu's C++ layer (see :func:`fail`). A ``do_step``
    that raises must not have moved its state (its outputs keep their values)."""
    @functools.wraps(do_step)
    def step(self, current_time, step_size):
        problem = _step_problem(self, current_time, step_size)
        if problem is not None:
            return self.refuse_step(problem)
        try:
            return do_step(self, current_time, step_size)
        except Exception as err:  # PitchSingularityError, FloatingPointError, a wrong pointer buffer ...
            if not getattr(err, "reported", False):  # (fail() logged it already)
                self.log(f"{self.instance_name}: step from t = {current_time:.6g} s failed: {err}. "
                         f"The outputs keep their values at t = {self.time:.6g} s.", Fmi2Status.error)
            return False
    return step


def _guarded(method, call: str):
    """``method`` letting an exception out only through :func:`fail` (naming ``call``)."""
    @functools.wraps(method)
    def guarded(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except Exception as err:
            _reported(self, call, err)
    return guarded


def _initializing(exit_initialization_mode):
    """``exit_initialization_mode`` that marks the slave initialized once it succeeded."""
    @functools.wraps(exit_initialization_mode)
    def exit(self):
        exit_initialization_mode(self)
        self.initialized = True
    return exit


#: the slave methods pythonfmu calls, with their FMI names: wrapped in every PortSlave subclass
_ENTRY_POINTS = {"setup_experiment": "fmi2SetupExperiment", "enter_initialization_mode": "fmi2EnterInitializationMode",
                 "exit_initialization_mode": "fmi2ExitInitializationMode", "terminate": "fmi2Terminate",
                 "_get_fmu_state": "fmi2GetFMUstate", "_set_fmu_state": "fmi2SetFMUstate"}


class PortSlave(Fmi2Slave):
    """A pythonfmu slave whose variables live in a :class:`PortMap`.

    Provides the bulk ``get_real``/``set_real``, the experiment's start time, and an FMU
    state made of every port plus the attributes named in ``state_attributes``
    (deep-copied; serialised as data only, :func:`serialize`), so ``canGetAndSetFMUstate`` holds.
    """

    state_attributes: tuple[str, ...] = ()

    def __init_subclass__(cls, **kwargs):
        # each FMI entry point a subclass defines is guarded: no exception reaches pythonfmu's C++ layer
        # but through fail(), and fmi2DoStep checks its arguments first (the FMUs' own do_step stays short)
        super().__init_subclass__(**kwargs)
        own = cls.__dict__
        if "do_step" in own:
            cls.do_step = _checked_step(own["do_step"])
        if "exit_initialization_mode" in own:
            cls.exit_initialization_mode = _initializing(own["exit_initialization_mode"])
        for name, call in _ENTRY_POINTS.items():
            if name in own:
                setattr(cls, name, _guarded(getattr(cls, name), call))

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.ports = PortMap(self)
        self.time = 0.0
        self.initialized = False  # fmi2ExitInitializationMode succeeded (part of the FMU state)
        self._getters: dict[tuple, list] = {}  # (variable class, value references) -> getters
        _LIVE.add(self)

    # Every accessor lets an exception out only through fail() (_reported): pythonfmu's C++ layer
    # releases references once too often after one, and fail() keeps them.
    def get_real(self, vrs):
        try:
            return self.ports.get_real(vrs)
        except Exception as err:  # e.g. a diagnostic output's refresh
            _reported(self, "fmi2GetReal", err)

    def set_real(self, vrs, values):
        try:
            self.ports.set_real(vrs, values)
        except Exception as err:
            _reported(self, "fmi2SetReal", err)

    def get_integer(self, vrs):
        return self._get(vrs, Integer, int, "fmi2GetInteger")

    def get_boolean(self, vrs):
        return self._get(vrs, Boolean, bool, "fmi2GetBoolean")

    def get_string(self, vrs):
        return self._get(vrs, String, str, "fmi2GetString")

    def _get(self, vrs, kind: type, convert, call: str) -> list:
        # a master reads the same Integers (counters, pointers) every step: pythonfmu's loop checks
        # each variable's type at every call, so the getters are looked up once per list
        try:
            getters = self._getters.get((kind, tuple(vrs)))
            if getters is None:
                getters = self._getters[(kind, tuple(vrs))] = [self._variable(vr, kind).getter for vr in vrs]
            return [convert(get()) for get in getters]
        except Exception as err:
            _reported(self, call, err)

    def _variable(self, vr: int, kind: type):
        """The variable ``vr`` if it is a ``kind`` (pythonfmu's variable class), else :func:`fail`."""
        var = self.vars.get(vr)
        if not isinstance(var, kind):
            fail(self, f"{self.instance_name}: {describe(var, vr)} is not {_a(kind.__name__)}", TypeError)
        return var

    def set_integer(self, vrs, values):
        self._set(vrs, values, Integer, "fmi2SetInteger")

    def set_boolean(self, vrs, values):
        self._set(vrs, values, Boolean, "fmi2SetBoolean")

    def set_string(self, vrs, values):
        self._set(vrs, values, String, "fmi2SetString")

    def _set(self, vrs, values, kind: type, call: str) -> None:
        try:
            for vr, value in zip(vrs, values):
                self._settable(vr, kind).setter(value)
        except Exception as err:
            _reported(self, call, err)

    def _settable(self, vr: int, kind: type):
        var = self._variable(vr, kind)
        refuse_setting(self, var)
        if var.setter is None:
            fail(self, f"{self.instance_name}: the {kind.__name__} variable {var.name} cannot be set", TypeError)
        return var

    def refuse_step(self, reason: str) -> bool:
        """Log why the step is not taken (an FMI error) and return False: fmi2DoStep answers fmi2Discard."""
        self.log(f"{self.instance_name}: {reason}; the step was not taken", Fmi2Status.error)
        return False

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.time = start_time

    def exit_initialization_mode(self):
        self.initialized = True

    def _get_fmu_state(self):
        return self.ports.get_state(("time", "initialized") + self.state_attributes)

    def _set_fmu_state(self, state):
        if isinstance(state, SerializedState):  # from bytes: checked against this instance first
            try:
                state = state.into(self._get_fmu_state())
            except StateError as err:
                fail(self, f"{self.instance_name}: fmi2SetFMUstate: the deserialised state does not fit: {err}", StateError)
        self.ports.set_state(state)

    setup_experiment = _guarded(setup_experiment, "fmi2SetupExperiment")
    _get_fmu_state = _guarded(_get_fmu_state, "fmi2GetFMUstate")
    _set_fmu_state = _guarded(_set_fmu_state, "fmi2SetFMUstate")

    _fmu_state_to_bytes = staticmethod(serialize)

    @classmethod
    def _fmu_state_from_bytes(cls, data: bytes) -> SerializedState:
        """fmi2DeSerializeFMUstate (pythonfmu calls it on the class): data only, never
        unpickled; malformed bytes give an error status (pythonfmu: fmi2Fatal, with the
        reason in its log message) and change nothing. The structure is checked against
        the instance at fmi2SetFMUstate."""
        try:
            return deserialize(data)
        except StateError:
            # pythonfmu releases the instance, its class and log queue once too often after
            # an exception (see fail); the instance is not known here, so every live one of
            # this class is kept (a leak only after refused bytes)
            _KEEP_ALIVE.extend((s, cls, s.log_queue) for s in list(_LIVE) if isinstance(s, cls))
            raise
