"""The fixed-step master algorithm: Jacobi or Gauss-Seidel over a system structure.

Time is ``t_k = start + k h`` (no accumulated drift). Each macro step ``k``:

1. **Functions** due at this step (``k % period == 0``) read their inputs (the outputs at
   ``t_k``; a connection with a revision counter only when the counter moved), calculate,
   and write the outputs that changed. Every function sees the outputs of the same instant.
   A connection declared ``binary`` (OSMP-style pointer variables) moves the values through
   the FMU's buffer or the port's own (attached once) instead of fmi2GetReal / fmi2SetReal;
   so do connections between simulators that declare ``source_binary`` / ``target_binary``
   (a target's buffer is attached at its first step; Initialization Mode uses the Real variables).
2. **Stepping**:

   * ``jacobi``: every simulator reads its inputs (the outputs at ``t_k``), then all step;
     a loop through two simulators has a one-step delay.
   * ``gauss-seidel``: simulators step in the given order, each reading its inputs just
     before it steps, so it sees the outputs at ``t_{k+1}`` of those before it.

The algorithm knows connections and functions, never what the variables mean.
"""

from __future__ import annotations

import numpy as np

from auh_formation.pointer_ports import has_pointer

from .slave import BinaryBlock, RealBlock, Slave
from .structure import StructureError, SystemStructure

METHODS = ("jacobi", "gauss-seidel")


class _Inputs:
    """Every connection into one simulator, written with one ``fmi2SetReal``.

    ``sources`` are ``(block, slice of the target's values)`` in the structure's order of
    connections; the target block holds all their target variables in that order. All of a
    simulator's inputs are set at the same moment (just before it steps, or before every
    simulator steps), so one call per target is the same as one per connection.
    """

    def __init__(self, sources: list[tuple], target: RealBlock):
        self.sources, self.target = sources, target

    def __call__(self, t: float) -> None:
        values = self.target.values
        for source, part in self.sources:
            values[part] = source.get(t)
        self.target.set(t)

    propagate = __call__


class _BinaryInput:
    """One connection into an OSMP binary input of its target (a :class:`BinaryBlock` with its own
    buffer): while stepping, the values are copied into that buffer, whose address the target got
    at the first step and reads at each doStep, so nothing is set through FMI. :meth:`propagate`
    (Initialization Mode, where the FMU reads its Real inputs) sets the Real variables ``real``.
    """

    def __init__(self, source, target: BinaryBlock, real: RealBlock):
        self.source, self.target, self.real = source, target, real
        self.attached = False

    def __call__(self, t: float) -> None:
        if not self.attached:
            self.target.attach(t)
            self.attached = True
        self.target.values[:] = self.source.get(t)

    def propagate(self, t: float) -> None:
        self.real.set(t, self.source.get(t))


class _FunctionInput:
    """Simulator outputs -> a slice of a function port, optionally gated by a revision counter."""

    def __init__(self, source: RealBlock, buffer: np.ndarray, port: str, revision):
        self.source, self.buffer, self.port, self.revision = source, buffer, port, revision
        self.seen = None
        # a source that writes the port itself (a parallel worker's, into shared memory): nothing to copy
        self.in_place = getattr(source, "in_place", False) and _same_memory(source.values, buffer)

    def __call__(self, t: float) -> bool:
        """Copy if there is something new; True if the port changed."""
        if self.revision is not None:
            count = self.revision(t)
            if count == self.seen:
                return False
            self.seen = count
        values = self.source.get(t)
        if not self.in_place:
            self.buffer[:] = values
        return True


def _same_memory(a: np.ndarray, b: np.ndarray) -> bool:
    """``a`` and ``b`` are views of the same values (start, length and strides)."""
    return a.__array_interface__ == b.__array_interface__


class _FunctionOutput:
    """A slice of a function port -> simulator inputs: Real variables, or an attached binary input.

    With ``binary`` (a :class:`BinaryBlock` whose buffer *is* the port slice) the target gets
    the slice's address the first time the port is written and reads it at every doStep
    from then on, so a write costs nothing. It then sees every change of the buffer, also
    of an output the function did not report: a function reports every output it changes.
    """

    def __init__(self, port: str, values: np.ndarray, target: RealBlock | None, binary: BinaryBlock | None):
        self.port, self.values, self.target, self.binary = port, values, target, binary
        self.attached = False
        # a target that reads the port itself (a parallel worker's, in shared memory): only flag it
        self.in_place = getattr(target, "in_place", False) and _same_memory(target.values, values)

    def __call__(self, t: float) -> None:
        if self.binary is None:
            self.target.set(t, None if self.in_place else self.values)
        elif not self.attached:  # before, the target keeps its Real inputs' values
            self.binary.attach(t)
            self.attached = True


def binary_block(slave: Slave, prefix: str, variables, values: np.ndarray | None = None,
                 watch: bool = True) -> BinaryBlock:
    """The OSMP binary variable ``prefix`` of ``slave`` standing for these Real variables (``values``,
    ``watch`` as for :class:`BinaryBlock`)."""
    if not has_pointer(slave.variables, prefix):
        raise StructureError(f"{slave.name}: no binary variable {prefix}.base.lo/.base.hi/.size for "
                             f"{variables[0]}..{variables[-1]}")
    if values is None:  # an output's block is shared by its readers, as a RealBlock is (an input's is its own)
        return slave.binary(prefix, list(variables), watch)
    return BinaryBlock(slave, prefix, len(variables), values, variables, watch)


def block_of(slave: Slave, variables, binary: str | None = None, values: np.ndarray | None = None,
             every: int = 1):
    """The slave's (shared) :class:`RealBlock` of these Real variables, or, with ``binary``, the
    OSMP binary variable standing for them (``values``: an input's buffer, see :class:`BinaryBlock`).
    ``every``: how often it is read, in steps; a binary output read less often than every step
    reads its pointer itself, when it is read."""
    if binary is None:
        return slave.block(list(variables))
    return binary_block(slave, binary, list(variables), values, watch=every == 1)


class FixedStepAlgorithm:
    """Jacobi or Gauss-Seidel stepping with a fixed macro step (see the module docstring).

    Parameters
    ----------
    step_size : float
        Macro step ``h`` (s).
    method : str
        ``"jacobi"`` or ``"gauss-seidel"``.
    start_time : float
        ``t_0`` (s).
    order : list of str, optional
        Gauss-Seidel stepping order (simulator names); default: the structure's order.
    """

    def __init__(self, step_size: float, method: str = "jacobi", start_time: float = 0.0, order=None):
        if method not in METHODS:
            raise ValueError(f"algorithm: {method!r} is not one of {', '.join(METHODS)}")
        if not step_size > 0:
            raise ValueError(f"step size must be positive, got {step_size}")
        self.h, self.method, self.start = float(step_size), method, float(start_time)
        self.order = list(order) if order is not None else None

    def time(self, k: int) -> float:
        return self.start + k * self.h

    def setup(self, structure: SystemStructure, slaves: dict[str, Slave]) -> None:
        """Resolve every connection to preallocated raw blocks."""
        order = self.order or [s.name for s in structure.simulators]
        if sorted(order) != sorted(slaves):
            raise StructureError(f"algorithm order {order} must name every simulator once: {sorted(slaves)}")
        self.order = order
        self.slaves = slaves

        def block(name, variables):
            return slaves[name].block(list(variables))

        def binary(name, prefix, variables, values=None):
            return binary_block(slaves[name], prefix, list(variables), values)

        self.incoming = resolve_connections(structure, block, slaves, binary)
        self.functions = resolve_functions(structure, block, lambda name, variable: slaves[name].integer_reader(variable),
                                           binary)

    def initialize(self, t0: float) -> None:
        """Propagate the connections once, in stepping order (all simulators in Initialization Mode)."""
        propagate(self.order, self.incoming, t0)

    def step(self, k: int) -> None:
        """Macro step ``k``: from ``t_k = start + k h`` to ``t_{k+1}``."""
        t = self.start + k * self.h
        calculate_functions(self.functions, k, t)
        step_simulators(self.method, self.order, self.incoming, self.slaves, t, self.h)


def resolve_connections(structure: SystemStructure, block, targets, binary=None) -> dict[str, list]:
    """The transfers into each simulator of ``targets``, from the structure's connections in their
    order: one :class:`_Inputs` of all the Real ones (one fmi2SetReal) and a :class:`_BinaryInput`
    per connection into a binary input. ``block`` as in :func:`resolve_functions`; ``binary(simulator,
    prefix, variables)`` as there, None (or an answer None) keeping a connection's Real variables."""
    def pointer(simulator, prefix, variables):
        return binary(simulator, prefix, variables) if prefix and binary is not None else None

    incoming = {}
    for name in targets:
        sources, variables, binaries = [], [], []
        for c in structure.connections:
            if c.target != name:
                continue
            source = pointer(c.source, c.source_binary, c.source_variables)
            if source is None:
                source = block(c.source, c.source_variables)
            target = pointer(name, c.target_binary, c.target_variables)
            if target is not None:
                binaries.append(_BinaryInput(source, target, block(name, c.target_variables)))
                continue
            sources.append((source, slice(len(variables), len(variables) + len(c.target_variables))))
            variables += c.target_variables
        incoming[name] = ([_Inputs(sources, block(name, variables))] if sources else []) + binaries
    return incoming


def propagate(order: list[str], incoming: dict, t: float) -> None:
    """Every transfer once, in stepping order (Initialization Mode)."""
    for name in order:
        for transfer in incoming[name]:
            transfer.propagate(t)


def resolve_functions(structure: SystemStructure, block, integer, binary=None, source_of=None) -> list[tuple]:
    """``(function, inputs, outputs, gated)`` per function of the structure.

    ``block(simulator, variables)`` gives the object a connection reads or writes
    (``get(t)``/``set(t, values)``), ``integer(simulator, variable)`` a revision reader
    ``read(t)``; in one process they are the slaves' own, in
    :mod:`orchestrator.master.parallel` shared-memory views of other processes' slaves.
    ``binary(simulator, prefix, variables, values=None)`` gives the OSMP binary variable of a
    connection that declares one, or None for a simulator of another process (a pointer is valid
    only in its own process); without it, or where it answers None, such connections use
    ``block``. ``source_of(connection)``, if given, gives what a function input reads instead of
    ``block``; an object with a true ``in_place`` whose values are the port's slice is not copied.
    """
    functions = []
    for f in structure.functions:
        inputs = []
        for c in structure.function_inputs:
            if c.function != f.name:
                continue
            source = binary(c.source, c.binary, c.source_variables) if c.binary and binary else None
            if source is None:
                source = source_of(c) if source_of is not None else block(c.source, c.source_variables)
            inputs.append(_FunctionInput(source, f.port(c.port)[c.offset:c.offset + len(c.source_variables)], c.port,
                                         integer(c.source, c.revision) if c.revision else None))
        outputs = []
        for c in structure.function_outputs:
            if c.function != f.name:
                continue
            values = f.port(c.port)[c.offset:c.offset + len(c.target_variables)]
            pointer = binary(c.target, c.binary, c.target_variables, values) if c.binary and binary else None
            outputs.append(_FunctionOutput(c.port, values, None if pointer else block(c.target, c.target_variables),
                                           pointer))
        gated = all(i.revision is not None for i in inputs)
        functions.append((f, inputs, outputs, gated))
    return functions


def calculate_functions(functions: list[tuple], k: int, t: float) -> None:
    """Step 1 of macro step ``k`` at ``t = t_k`` (see the module docstring). An entry of ``functions``
    is ``(function, inputs, outputs, gated)``, and may add transfer groups that move several inputs and
    outputs at once (``read(t)`` -> changed ports, ``write(t, written)``; the parallel master's)."""
    for f, inputs, outputs, gated, *groups in functions:
        if k % f.period:
            continue
        changed = set()
        for group in groups:  # first: the parallel master's groups are the workers' agents, which come first
            changed.update(group.read(t))
        changed.update(i.port for i in inputs if i(t))
        written = f.calculate(t, changed if gated else None)
        for output in outputs:
            if written is None or output.port in written:
                output(t)
        for group in groups:
            group.write(t, written)


def step_simulators(method: str, order: list[str], incoming: dict, slaves: dict, t: float, h: float) -> None:
    """Step 2 of a macro step from ``t`` (s) by ``h`` (s): the simulators of ``order``, each after its
    ``incoming`` transfers (Gauss-Seidel), or all transfers first (Jacobi)."""
    if method == "gauss-seidel":
        for name in order:
            for transfer in incoming[name]:
                transfer(t)
            slaves[name].do_step(t, h)
    else:
        for name in order:
            for transfer in incoming[name]:
                transfer(t)
        for name in order:
            slaves[name].do_step(t, h)
