"""Functions: computations between simulators, evaluated by the master (OSP-IS's concept).

A function owns one float64 buffer per port. Each macro step the algorithm copies the
connected simulator outputs into its input ports, calls :meth:`Function.calculate` and copies
its output ports to the connected simulator inputs. ``calculate`` is told which inputs are
new (when the connections carry a revision counter) and answers which outputs changed, so
a function over a large vector signal costs only what changed.

The OSP-IS functions are here with libcosim's port names: :class:`LinearTransformation`
(``in``, ``out``), :class:`Sum` (``in[i]``, ``out``), :class:`VectorSum` (``in[i]``,
``out``, each of ``dimension`` values). :class:`AdjacencySum` is the matrix form of one
``VectorSum`` per row of a weighted adjacency: ``out[i] = sum_k a_ik in[k]``.
"""

from __future__ import annotations

import weakref
from collections.abc import Collection

import numpy as np
import scipy.sparse

try:  # the kernel of scipy's CSR-times-dense product, which writes into a given array
    from scipy.sparse._sparsetools import csr_matvecs as _csr_matvecs
except ImportError:  # (private: a scipy without it takes the public product and one copy)
    _csr_matvecs = None


class Function:
    """Base class: named input and output ports of fixed sizes, and a calculation.

    Parameters
    ----------
    name : str
        Unique in its system structure.
    inputs, outputs : dict[str, int]
        Port name -> number of values.
    period : int
        Calculated every ``period`` macro steps (1 = every step).
    """

    def __init__(self, name: str, inputs: dict[str, int], outputs: dict[str, int], period: int = 1):
        if period < 1:
            raise ValueError(f"function {name}: period must be >= 1 step, got {period}")
        self.name, self.inputs, self.outputs, self.period = name, dict(inputs), dict(outputs), period
        self.buffers = {port: np.zeros(size) for port, size in {**self.inputs, **self.outputs}.items()}
        self._matrices: dict[str, list[str]] = {}  # attribute -> the ports that are its rows
        self.placed_in: str | None = None  # the shared memory its ports are in (a parallel execution's)

    def port(self, name: str) -> np.ndarray:
        """The buffer of a port (written in place by the algorithm and by :meth:`calculate`)."""
        return self.buffers[name]

    def _rows(self, attribute: str, ports: list[str]) -> np.ndarray:
        """One matrix ``self.<attribute>`` whose rows are the buffers of ``ports`` (all of one size),
        kept whole by :meth:`place`."""
        matrix = np.zeros((len(ports), self.buffers[ports[0]].size))
        setattr(self, attribute, matrix)
        self._matrices[attribute] = list(ports)
        for row, port in zip(matrix, ports):
            self.buffers[port] = row
        return matrix

    def place(self, allocate) -> None:
        """Move every port buffer into memory that ``allocate(shape)`` gives (a float64 array), keeping
        the values: a parallel execution puts the ports into shared memory, where the processes that
        own the connected simulators read and write them in place, and back with ``np.zeros``.

        A matrix of rows declared with :meth:`_rows` stays whole. A subclass that keeps other
        references to its buffers re-derives them in :meth:`_bind`; one that computes on buffers it
        made itself, outside :attr:`buffers`, would compute on memory nobody writes any more.
        """
        rows = set()
        for attribute, ports in self._matrices.items():
            old = getattr(self, attribute)
            matrix = allocate(old.shape)
            matrix[...] = old
            setattr(self, attribute, matrix)
            for row, port in zip(matrix, ports):
                self.buffers[port] = row
            rows.update(ports)
        for port, old in list(self.buffers.items()):
            if port not in rows:
                self.buffers[port] = allocate(old.shape)
                self.buffers[port][...] = old
        self._bind()

    def _bind(self) -> None:
        """Re-derive any reference to the port buffers after :meth:`place` (none here)."""

    def calculate(self, t: float, changed: Collection[str] | None = None) -> Collection[str] | None:
        """Compute the outputs at time ``t`` (s) from the inputs.

        ``changed`` lists the input ports with new values (``None``: treat all as new).
        Returns the output ports whose values changed (``None``: all of them).
        """
        raise NotImplementedError

    def split(self, outputs: Collection[str]):
        """A calculation of only the output ports ``outputs`` that another process can run over the ports
        placed in shared memory (:class:`RowSums`), or None where this function cannot be split so.
        A function that splits also answers :meth:`calculate_part`, :meth:`reports` and :meth:`part_due`."""
        return None

    def calculate_part(self, part, changed: Collection[str] | None = None) -> Collection[str] | None:
        """:meth:`calculate` computing only ``part()`` (one of :meth:`split`'s; None: nothing), and
        answering as the whole calculation (a function that splits)."""
        raise NotImplementedError

    def reports(self, changed: Collection[str] | None) -> Collection[str] | None:
        """What :meth:`calculate` returns for ``changed`` (a function that :meth:`split` s)."""
        raise NotImplementedError

    def part_due(self, changed: Collection[str] | None) -> bool:
        """Whether :meth:`calculate_part` computes its part for ``changed`` (a function that :meth:`split` s)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


class LinearTransformation(Function):
    """``out = factor * in + offset`` (OSP-IS ``LinearTransformation``)."""

    def __init__(self, name: str, factor: float = 1.0, offset: float = 0.0):
        super().__init__(name, {"in": 1}, {"out": 1})
        self.factor, self.offset = float(factor), float(offset)

    def calculate(self, t, changed=None):
        self.buffers["out"][0] = self.factor * self.buffers["in"][0] + self.offset
        return None


class VectorSum(Function):
    """``out = sum_i in[i]``, element-wise over ``dimension`` values (OSP-IS ``VectorSum``)."""

    def __init__(self, name: str, input_count: int, dimension: int):
        if input_count < 1 or dimension < 1:
            raise ValueError(f"function {name}: inputCount and dimension must be >= 1")
        super().__init__(name, {f"in[{i}]": dimension for i in range(input_count)}, {"out": dimension})
        self._bind()

    def _bind(self):
        self._inputs = [self.buffers[f"in[{i}]"] for i in range(len(self.inputs))]

    def calculate(self, t, changed=None):
        if changed is not None and not changed:
            return ()
        out = self.buffers["out"]
        out[:] = self._inputs[0]
        for values in self._inputs[1:]:
            out += values
        return None


class Sum(VectorSum):
    """``out = sum_i in[i]`` of scalars (OSP-IS ``Sum``)."""

    def __init__(self, name: str, input_count: int):
        super().__init__(name, input_count, 1)


class NeighbourSums:
    """``Y[i] = sum_k a_ik X[k]`` over the neighbours ``k`` of each row ``i`` of a weighted adjacency.

    Each row is summed over its non-zero ``a_ik`` in ascending ``k``, starting from zero and adding
    ``a_ik X[k]`` term by term (scipy's CSR product), so the cost is the edges', ``nnz x values``,
    not ``N^2 x values`` as a dense product's, and a row's rounding depends on that row alone: the
    same whichever rows are computed together, in any process. With unit weights every term is
    exact and each sum is the plain left-to-right sum of the neighbours' rows (docs/deviations.md D65).

    Parameters
    ----------
    adjacency : (M, N) array_like
        ``a_ik != 0`` if row ``i`` sums row ``k`` of ``X``; usually square (N receivers), or a block of
        its rows.
    """

    def __init__(self, adjacency):
        self.matrix = m = scipy.sparse.csr_array(np.asarray(adjacency, dtype=float))
        m.sort_indices()
        self._csr = (m.shape[0], m.indptr, m.indices, m.data)
        self._checked = None  # (X, out, whether the kernel fits them) of the last call
        # each row as a one-row CSR matrix of its own (for Channel's per-receiver sums)
        self._rows = [(1, np.array([0, end - begin], dtype=m.indptr.dtype), m.indices[begin:end], m.data[begin:end])
                      for begin, end in zip(m.indptr[:-1], m.indptr[1:])]

    def __call__(self, X: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The sums of every row over ``X`` (shape ``(N, values)``), into ``out`` (shape ``(M, values)``) if given."""
        if out is None:
            out = np.empty((self.matrix.shape[0], _width(X, self.matrix.shape[1])))
        if self._checked is None or self._checked[0]() is not X or self._checked[1]() is not out:
            # a function calls with the same two arrays every step: they are checked once (held weakly,
            # so that memory they view, e.g. a parallel run's shared memory, can go)
            self._checked = (weakref.ref(X), weakref.ref(out), _kernel_fits(X, out, self.matrix.shape))
        if not self._checked[2]:
            out[...] = self.matrix @ X
            return out
        return _kernel(self._csr, X, out)

    def row(self, i: int, X: np.ndarray) -> np.ndarray:
        """The sum of row ``i`` over ``X`` (shape ``(N, values)``), as :meth:`__call__` computes it."""
        out = np.empty((1, _width(X, self.matrix.shape[1])))
        if not _kernel_fits(X, out, (1, self.matrix.shape[1])):
            return (self.matrix[[i]] @ X)[0]
        return _kernel(self._rows[i], X, out)[0]


def _kernel(csr: tuple, X: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out = A X`` by scipy's kernel for ``csr = (rows, indptr, indices, data)`` of ``A``, where
    :func:`_kernel_fits` said it may."""
    rows, indptr, indices, data = csr
    out.fill(0.0)  # the kernel adds into out
    _csr_matvecs(rows, X.shape[0], X.shape[1], indptr, indices, data, X.reshape(-1), out.reshape(-1))
    return out


def _width(X: np.ndarray, rows: int) -> int:
    """The values per row of ``X``, which must have ``rows`` rows."""
    if X.ndim != 2 or X.shape[0] != rows:
        raise ValueError(f"neighbour sums: X must have shape ({rows}, values), got {X.shape}")
    return X.shape[1]


def _kernel_fits(X: np.ndarray, out: np.ndarray, shape: tuple[int, int]) -> bool:
    """Whether scipy's kernel can write the product of a ``shape`` matrix and ``X`` into ``out``: raise
    for shapes that do not fit (the kernel reads and writes by the sizes it is given); False where the
    kernel is missing, the arrays are not contiguous float64, or ``out`` overlaps ``X`` (scipy's public
    product then, the same arithmetic, and one copy)."""
    values = _width(X, shape[1])
    if out.shape != (shape[0], values):
        raise ValueError(f"neighbour sums: out must have shape {(shape[0], values)}, got {out.shape}")
    return (_csr_matvecs is not None and X.dtype == out.dtype == np.float64 and X.flags.c_contiguous
            and out.flags.c_contiguous and not np.may_share_memory(X, out))


class AdjacencySum(Function):
    """Neighbour sums over a weighted graph: ``out[i] = sum_k a_ik in[k]`` (a consensus sum).

    One sparse product for all receivers (:class:`NeighbourSums`); after it only the receivers of a
    changed input (``a_ik != 0``) are reported as changed. The input ports are the rows of one
    matrix ``X`` and the output ports the rows of ``Y = A X``, so no values are copied between them.

    Parameters
    ----------
    adjacency : (N, N) array_like
        ``a_ik > 0`` if node ``i`` receives from node ``k``.
    dimension : int
        Values per node.
    """

    def __init__(self, name: str, adjacency, dimension: int, period: int = 1):
        A = np.array(adjacency, dtype=float)
        n = len(A)
        super().__init__(name, {f"in[{k}]": dimension for k in range(n)}, {f"out[{i}]": dimension for i in range(n)},
                         period)
        self.adjacency, self.sums = A, NeighbourSums(A)
        self.X = self._rows("X", list(self.inputs))
        self.Y = self._rows("Y", list(self.outputs))
        self._receivers = {f"in[{k}]": tuple(f"out[{i}]" for i in np.flatnonzero(A[:, k])) for k in range(n)}
        # what every input changed reports (each step of an adaptive exchange): built once
        self._every_receiver = frozenset(port for ports in self._receivers.values() for port in ports)

    def calculate(self, t, changed=None):
        return self.calculate_part(self._product, changed)

    def _product(self) -> None:
        self.sums(self.X, out=self.Y)

    def calculate_part(self, part, changed=None):
        if not self.part_due(changed):
            return ()
        if part is not None:
            part()
        return self.reports(changed)

    def part_due(self, changed):
        return changed is None or bool(changed)

    def reports(self, changed):
        if changed is None:
            return None
        names = changed if isinstance(changed, (set, frozenset)) else set(changed)
        if len(names) == len(self._receivers) and names <= self._receivers.keys():
            return self._every_receiver
        return {port for name in names for port in self._receivers[name]}

    def split(self, outputs):
        """The rows of ``outputs`` (``out[i]`` for ``i`` in one contiguous range), or None for another set."""
        rows = sorted(int(port[len("out["):-1]) for port in outputs)
        if not rows or rows != list(range(rows[0], rows[-1] + 1)):
            return None
        block = self.adjacency[rows[0]:rows[-1] + 1]
        return RowSums(block, rows[0], frozenset(f"in[{k}]" for k in np.flatnonzero(block.any(axis=0))))


class RowSums:
    """Rows ``first ..`` of an :class:`AdjacencySum`'s ``Y = A X``, over its ``X`` and ``Y`` wherever
    they are (:meth:`bind`): one process's share of the sums, as the whole product computes them (each
    row's rounding depends on that row alone, :class:`NeighbourSums`). Picklable until bound.

    Parameters
    ----------
    adjacency : (M, N) array_like
        The rows of the adjacency.
    first : int
        The index of its first row in ``Y``.
    reads : frozenset of str
        The input ports its rows read (those with a non-zero ``a_ik`` in them).
    """

    matrices = ("X", "Y")  # the attributes of the AdjacencySum that bind() takes, in order

    def __init__(self, adjacency, first: int, reads: frozenset = frozenset()):
        self.sums, self.first, self.rows, self.reads = NeighbourSums(adjacency), first, len(adjacency), reads
        self.X = self.out = None

    def bind(self, X: np.ndarray, Y: np.ndarray) -> "RowSums":
        self.X, self.out = X, Y[self.first:self.first + self.rows]
        return self

    def __call__(self) -> None:
        self.sums(self.X, out=self.out)
