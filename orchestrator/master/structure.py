"""System structure: simulators (FMU instances), functions and the connections between them.

libcosim's vocabulary. A :class:`SystemStructure` is plain data: it says which FMU each
simulator loads, the initial values it gets, which outputs feed which inputs, and which
functions (:mod:`orchestrator.master.functions`) compute values between them. It knows
nothing of any particular model; the formation package builds one from a scenario, and
:mod:`orchestrator.master.osp` reads one from an OSP-IS file.

Connection endpoints are lists of scalar FMI variables (FMI 2 has no vectors), or one
port of a function (a vector of known size).
"""

from __future__ import annotations

import collections
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from .functions import Function


class StructureError(ValueError):
    """The structure is inconsistent; ``str(err)`` names the element and the fix."""


@dataclass(frozen=True)
class Simulator:
    """One FMU instance: its name, its FMU file and its initial values (FMI variable names)."""

    name: str
    fmu: Path
    initial_values: Mapping[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """Each step, ``source.source_variables`` are copied to ``target.target_variables``.

    ``source_binary`` and ``target_binary`` optionally name OSMP-style binary variables (as
    ``binary`` of :class:`FunctionInput`) standing for exactly these variables, in this order:
    the master then reads the source's buffer instead of calling fmi2GetReal, and hands the
    target the address of a buffer of its own at the first step, writing the values into it
    before each doStep instead of calling fmi2SetReal (in Initialization Mode, and for hosts in
    another process, the Real variables carry them). A target reads a binary input at doStep
    only, so it must not feed an output through directly.
    """

    source: str
    source_variables: tuple[str, ...]
    target: str
    target_variables: tuple[str, ...]
    source_binary: str | None = None
    target_binary: str | None = None


@dataclass(frozen=True)
class FunctionInput:
    """Simulator outputs feeding an input port of a function.

    ``revision`` optionally names an Integer output of the source that counts the changes
    of these variables (e.g. a broadcast counter): the master then transfers them only
    when it has changed, and tells the function which inputs are new.

    ``binary`` optionally names the prefix of an ASAM OSMP-style notional binary variable
    of the source (Integers ``<binary>.base.lo``, ``.base.hi``, ``.size``: a float64 buffer
    holding exactly these variables, in this order, valid within one process). The master
    then reads the values from that buffer (:class:`~orchestrator.master.slave.BinaryBlock`)
    instead of through fmi2GetReal; exports and other hosts keep the Real variables.
    """

    source: str
    source_variables: tuple[str, ...]
    function: str
    port: str
    revision: str | None = None
    offset: int = 0  # first element of the port (OSP-IS connects single signals of a vector port)
    binary: str | None = None


@dataclass(frozen=True)
class FunctionOutput:
    """An output port of a function feeding simulator inputs.

    ``binary`` as in :class:`FunctionInput`, on the target's input side: the master hands
    the target the address of the port's own buffer once, and the target reads it at each
    doStep, so nothing is set per step (the buffer changes only when the function runs).
    """

    function: str
    port: str
    target: str
    target_variables: tuple[str, ...]
    offset: int = 0
    binary: str | None = None


@dataclass
class SystemStructure:
    """Simulators, functions and connections; the order of ``simulators`` is the stepping
    order of the Gauss-Seidel algorithm."""

    simulators: list[Simulator]
    connections: list[Connection] = field(default_factory=list)
    functions: list[Function] = field(default_factory=list)
    function_inputs: list[FunctionInput] = field(default_factory=list)
    function_outputs: list[FunctionOutput] = field(default_factory=list)

    def simulator(self, name: str) -> Simulator:
        for s in self.simulators:
            if s.name == name:
                return s
        raise StructureError(f"no simulator {name!r}; simulators are {', '.join(s.name for s in self.simulators)}")

    def function(self, name: str) -> Function:
        for f in self.functions:
            if f.name == name:
                return f
        raise StructureError(f"no function {name!r}")

    def check(self) -> None:
        """Raise :class:`StructureError` for duplicate names, unknown endpoints, port sizes."""
        names = collections.Counter([s.name for s in self.simulators] + [f.name for f in self.functions])
        duplicates = sorted(n for n, count in names.items() if count > 1)
        if duplicates:
            raise StructureError(f"duplicate simulator or function name {duplicates[0]!r}")
        simulators = {s.name for s in self.simulators}
        for c in self.connections:
            for end in (c.source, c.target):
                if end not in simulators:
                    raise StructureError(f"connection {c.source} -> {c.target}: no simulator {end!r}")
            if len(c.source_variables) != len(c.target_variables):
                raise StructureError(f"connection {c.source} -> {c.target}: {len(c.source_variables)} sources for "
                                     f"{len(c.target_variables)} targets")
        for c in self.function_inputs:
            self._check_port(c.source, c.function, c.port, c.offset, len(c.source_variables), "inputs", simulators)
        for c in self.function_outputs:
            self._check_port(c.target, c.function, c.port, c.offset, len(c.target_variables), "outputs", simulators)
        writers: dict[str, dict[str, tuple]] = {}  # an input has one source: target -> variable -> writer
        for i, c in enumerate(self.connections):
            self._one_writer(writers, c.target, c.target_variables, (i, f"the connection from {c.source}"))
        for i, c in enumerate(self.function_outputs):
            self._one_writer(writers, c.target, c.target_variables, (-1 - i, f"function {c.function}.{c.port}"))

    @staticmethod
    def _one_writer(writers: dict, simulator: str, variables, writer: tuple) -> None:
        # as set operations: a formation of 256 AUHs has some 320,000 written inputs (1,200 W_sum each)
        taken = writers.setdefault(simulator, {})
        clash = taken.keys() & variables
        if clash:
            variable = next(v for v in variables if v in clash)  # the first in the connection's order
            raise StructureError(f"{simulator}.{variable} is written by {taken[variable][1]} and by {writer[1]}; "
                                 "connect each input to one source")
        taken.update(dict.fromkeys(variables, writer))

    def _check_port(self, simulator: str, function: str, port: str, offset: int, size: int, kind: str,
                    simulators: set) -> None:
        if simulator not in simulators:
            raise StructureError(f"function {function}.{port}: no simulator {simulator!r}")
        ports = getattr(self.function(function), kind)
        if port not in ports:
            raise StructureError(f"function {function}: no {kind[:-1]} port {port!r}; its {kind} are "
                                 f"{', '.join(ports)}")
        if not (0 <= offset and offset + size <= ports[port]):
            raise StructureError(f"function {function}.{port} has {ports[port]} values; {size} variables of "
                                 f"{simulator} connected from element {offset} do not fit")
