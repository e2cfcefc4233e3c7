"""Recorder observer: the results table, streamed to disk as the run goes.

``results.csv`` has a ``time`` column and then ``instance.variable`` columns, one row
per output interval. Rows are appended to ``results.csv.partial`` and flushed, so a run
that stops keeps what it computed (a row is read at its step and written by
:meth:`Recorder.complete`: at once in one process; in a parallel run while the workers step, in
that step or at the start of the next, D71; always before the next row and at
:meth:`Recorder.close`); :meth:`Recorder.close` adds the last completed step
(if it is not on the output grid and the instances agree on the time) and renames the file
into place atomically.

Every Real is written with the fewest digits that read back to the same float64 (the shortest
round trip, formatted by ``orjson`` in C: 0.02 us a value against 0.6 us for ``repr``; the
digits are ``repr``'s, which ``tests/test_master.py`` checks, and only the notation can differ,
``0.00001`` for ``1e-05``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import orjson

from auh_formation.pointer_ports import pointer_variables

from .execution import Execution


def all_outputs(execution: Execution, exclude=frozenset()) -> list[tuple[str, list[str]]]:
    """Every Real and Integer output of every simulator, in modelDescription order, but
    the variables in ``exclude`` (``{(simulator, variable)}``) and OSMP binary variables'
    Integers (:func:`pointer_variables`: so that a table is the same run after run)."""
    out = []
    for name in (s.name for s in execution.structure.simulators):
        variables = execution.variables(name)
        pointers = pointer_variables(variables)
        names = [v.name for v in variables.values() if v.causality == "output"
                 and v.type in ("Real", "Integer") and (name, v.name) not in exclude and v.name not in pointers]
        if names:
            out.append((name, names))
    return out


def format_reals(values: np.ndarray) -> bytes:
    """``values`` (contiguous float64) as comma-separated shortest round-trip decimals.

    A non-finite value (which orjson writes as ``null``) is written as ``nan``, ``inf`` or ``-inf``,
    as ``repr`` writes it and ``float()`` and numpy read it back.
    """
    values = np.ascontiguousarray(values, dtype=np.float64)  # (no copy for the recorder's row)
    text = orjson.dumps(values, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1]
    if b"null" in text:  # rare: only then the slow, exact path
        text = ",".join(orjson.dumps(v).decode() if math.isfinite(v) else repr(v) for v in values.tolist()).encode()
    return text


class Recorder:
    """Observer writing the chosen outputs every ``every`` steps.

    Parameters
    ----------
    path : Path
        The results table (``.csv``).
    execution : Execution
        An initialized execution.
    columns : list of (simulator, [variable, ...]) or (simulator, [variable, ...], binary)
        What to record; Real and Integer variables. ``binary``: an OSMP binary output of the
        simulator holding exactly its Reals of the list, in order, read instead of them.
    every : int
        Output interval in steps.
    """

    def __init__(self, path: Path, execution: Execution, columns, every: int):
        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.every = every
        self.real_blocks, self.integers = [], []  # real_blocks: (block, its slice of the row)
        integer_columns = []
        real_columns = []
        for simulator, names, *binary in columns:
            variables = execution.variables(simulator)
            reals = [n for n in names if variables[n].type == "Real"]
            for n in names:
                if variables[n].type == "Integer":
                    self.integers.append(execution.integer(simulator, n, every))
                    integer_columns.append(f"{simulator}.{n}")
            if reals:
                start = 1 + len(real_columns)
                block = execution.block(simulator, reals, every, *binary)
                self.real_blocks.append((block, slice(start, start + len(reals))))
                real_columns += [f"{simulator}.{n}" for n in reals]
        self.columns = ["time"] + real_columns + integer_columns
        self.row = np.zeros(1 + len(real_columns))  # time, then the Reals: formatted in one call
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.file = open(self.partial, "wb")
        self.file.write((",".join(self.columns) + "\n").encode())
        self.last_recorded = -1
        self.last_time = None
        self.last_seen = None
        self.pending = None  # a row read and not written yet: (its Reals, its Integers' text)

    def observe(self, k: int, t: float) -> None:
        self.last_seen = (k, t)
        if k % self.every == 0:
            self._read(k, t)

    def complete(self) -> bool:
        """Format and write the row read last, if it is not written yet (``observe`` reads a row, this
        writes it: an execution may do it later, see ``Execution.add_observer``). True if it wrote one."""
        if self.pending is None:
            return False
        row, integers = self.pending
        self.pending = None
        self.file.write(format_reals(row) + integers + b"\n")
        self.file.flush()
        return True

    def _read(self, k: int, t: float) -> None:
        """Read the row of step ``k`` at ``t`` (s), after writing the one before it."""
        self.complete()
        row = self.row
        row[0] = t
        for block, part in self.real_blocks:
            row[part] = block.get(t)
        integers = ("," + ",".join([str(read(t)) for read in self.integers])).encode() if self.integers else b""
        self.pending = (row.copy(), integers)
        self.last_recorded = k
        self.last_time = t  # the table's last row, for the summary (time_recorded)

    def close(self, consistent: bool = True) -> Path:
        """Finish the table and move it into place.

        With ``consistent`` (every instance is still at the last completed step, as after
        a completed run or a stop between steps) the last completed step is added if it
        is not on the output grid; a stop inside a step leaves instances at two different
        times, so the table then ends at its last grid row.
        """
        self.complete()
        if self.last_seen is not None and self.last_seen[0] != self.last_recorded and consistent:
            try:
                self._read(*self.last_seen)
            except Exception:  # an FMU that failed may not answer any more
                pass
            self.complete()
        self.file.close()
        os.replace(self.partial, self.path)
        return self.path


def read_table(path: Path) -> dict[str, np.ndarray]:
    """A results table as ``{column: array}``; ValueError naming the first row that does not fit."""
    with open(path) as f:
        header = f.readline().strip().split(",")
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError:
        with open(path) as f:
            for row, line in enumerate(f):
                if row and line.strip() and len(line.split(",")) != len(header):
                    raise ValueError(f"row {row} has {len(line.split(','))} values, the header {len(header)} "
                                     "columns (a row cut off?)") from None
        raise
    return {name: data[:, i] for i, name in enumerate(header)}
