"""Recorder observer: the results table, streamed to disk as the run goes.

``results.csv`` has a ``time`` column and then ``instance.variable`` columns, one row
per output interval. Rows are appended to ``results.csv.partial`` and flushed, so a run
that stops keeps what it computed; :meth:`Recorder.close` adds the last completed step
(if it is not on the output grid and the instances agree on the time) and renames the file
into place atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .execution import Execution


def all_outputs(execution: Execution, exclude=frozenset()) -> list[tuple[str, list[str]]]:
    """Every Real and Integer output of every simulator, in modelDescription order, but
    the variables in ``exclude`` (``{(simulator, variable)}``)."""
    out = []
    for name in (s.name for s in execution.structure.simulators):
        names = [v.name for v in execution.variables(name).values() if v.causality == "output"
                 and v.type in ("Real", "Integer") and (name, v.name) not in exclude]
        if names:
            out.append((name, names))
    return out


class Recorder:
    """Observer writing the chosen outputs every ``every`` steps.

    Parameters
    ----------
    path : Path
        The results table (``.csv``).
    execution : Execution
        An initialized execution.
    columns : list of (simulator, [variable, ...])
        What to record; Real and Integer variables.
    every : int
        Output interval in steps.
    """

    def __init__(self, path: Path, execution: Execution, columns, every: int):
        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.every = every
        self.real_blocks, self.integers = [], []
        integer_columns = []
        real_columns = []
        for simulator, names in columns:
            variables = execution.variables(simulator)
            reals = [n for n in names if variables[n].type == "Real"]
            for n in names:
                if variables[n].type == "Integer":
                    self.integers.append(execution.integer(simulator, n, every))
                    integer_columns.append(f"{simulator}.{n}")
            if reals:
                self.real_blocks.append(execution.block(simulator, reals, every))
                real_columns += [f"{simulator}.{n}" for n in reals]
        self.columns = ["time"] + real_columns + integer_columns
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.file = open(self.partial, "w", newline="")
        self.file.write(",".join(self.columns) + "\n")
        self.last_recorded = -1
        self.last_time = None
        self.last_seen = None

    def observe(self, k: int, t: float) -> None:
        self.last_seen = (k, t)
        if k % self.every == 0:
            self._write(k, t)

    def _write(self, k: int, t: float) -> None:
        values = [repr(float(t))]
        for block in self.real_blocks:
            values.extend(map(repr, block.get(t).tolist()))  # repr: the shortest string that reads back exactly
        values.extend([str(read(t)) for read in self.integers])
        self.file.write(",".join(values) + "\n")
        self.file.flush()
        self.last_recorded = k
        self.last_time = t  # the table's last row, for the summary (time_recorded)

    def close(self, consistent: bool = True) -> Path:
        """Finish the table and move it into place.

        With ``consistent`` (every instance is still at the last completed step, as after
        a completed run or a stop between steps) the last completed step is added if it
        is not on the output grid; a stop inside a step leaves instances at two different
        times, so the table then ends at its last grid row.
        """
        if self.last_seen is not None and self.last_seen[0] != self.last_recorded and consistent:
            try:
                self._write(*self.last_seen)
            except Exception:  # an FMU that failed may not answer any more
                pass
        self.file.close()
        os.replace(self.partial, self.path)
        return self.path


def read_table(path: Path) -> dict[str, np.ndarray]:
    """A results table as ``{column: array}``."""
    with open(path) as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(header)}
