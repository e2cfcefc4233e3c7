"""Communication graph of the formation (paper sec. 2.2, Assumption 1).

``A = [a_ik]`` with ``a_ik > 0`` if AUH ``i`` receives from AUH ``k``; the Laplacian is
``L = diag(A 1) - A``. The paper's graph is undirected and connected.
"""

from __future__ import annotations

import numpy as np


class GraphError(ValueError):
    """The graph violates an assumption; the message names the field."""


def adjacency_from_edges(names: list[str], edges, field: str = "graph.edges") -> np.ndarray:
    """Adjacency of an undirected graph from ``[[a, b], ...]`` or ``[[a, b, weight], ...]``."""
    index = {n: i for i, n in enumerate(names)}
    A = np.zeros((len(names), len(names)))
    for e, edge in enumerate(edges):
        where = f"{field}[{e}]"
        if not isinstance(edge, (list, tuple)) or len(edge) not in (2, 3):
            raise GraphError(f"{where}: an edge is [name, name] or [name, name, weight], got {edge!r}")
        a, b = edge[0], edge[1]
        for name in (a, b):
            if name not in index:
                raise GraphError(f"{where}: {name!r} is not an agent name; agents are {', '.join(names)}")
        weight = 1.0 if len(edge) == 2 else edge[2]
        if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not weight > 0:
            raise GraphError(f"{where}: the weight must be a positive number, got {weight!r}")
        if a == b:
            raise GraphError(f"{where}: self-loop {a!r}-{a!r}; an AUH is not its own neighbour")
        i, k = index[a], index[b]
        if A[i, k]:
            raise GraphError(f"{where}: edge {a!r}-{b!r} is listed twice")
        A[i, k] = A[k, i] = float(weight)
    return A


def check_adjacency(A: np.ndarray, names: list[str], undirected: bool = True, field: str = "graph.adjacency") -> None:
    """Raise :class:`GraphError` unless ``A`` is a valid (undirected, connected) adjacency."""
    n = len(names)
    if A.shape != (n, n):
        raise GraphError(f"{field}: must be {n} x {n} (one row and column per agent), got {A.shape[0]} x {A.shape[1] if A.ndim > 1 else 0}")
    if not np.all(np.isfinite(A)) or np.any(A < 0):
        raise GraphError(f"{field}: entries must be finite and >= 0")
    with np.errstate(over="ignore"):
        degree = A.sum(axis=1)
    if not np.all(np.isfinite(degree)):
        i = int(np.flatnonzero(~np.isfinite(degree))[0])
        raise GraphError(f"{field}: the weights into {names[i]!r} sum to more than a float holds; use weights of order 1")
    diag = np.flatnonzero(np.diag(A))
    if diag.size:
        raise GraphError(f"{field}[{diag[0]}][{diag[0]}]: self-loop at {names[diag[0]]!r}; the diagonal must be 0")
    if undirected and not np.array_equal(A, A.T):
        i, k = np.argwhere(A != A.T)[0]
        raise GraphError(
            f"{field}[{i}][{k}] = {A[i, k]:g} but {field}[{k}][{i}] = {A[k, i]:g}: an undirected graph needs a "
            "symmetric adjacency (or set graph.kind = \"directed\")"
        )
    unreached = unreachable(A)
    if unreached:
        raise GraphError(
            f"{field}: the graph is not connected ({', '.join(names[i] for i in unreached)} cannot be reached "
            f"from {names[0]}); the paper's Assumption 1 needs a connected graph"
        )


def unreachable(A: np.ndarray) -> list[int]:
    """Nodes not reachable from node 0 along edges in either direction."""
    n = A.shape[0]
    seen = {0}
    frontier = [0]
    S = (A > 0) | (A.T > 0)  # (not A + A.T > 0: a sum of two huge weights overflows)
    while frontier:
        i = frontier.pop()
        for k in np.flatnonzero(S[i]):
            if k not in seen:
                seen.add(int(k))
                frontier.append(int(k))
    return [i for i in range(n) if i not in seen]


def laplacian(A: np.ndarray) -> np.ndarray:
    """``L = diag(A 1) - A``."""
    return np.diag(A.sum(axis=1)) - A
