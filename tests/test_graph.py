"""The communication graph: adjacency, its checks, the Laplacian (paper sec. 2.2)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from orchestrator.formation.graph import GraphError, adjacency_from_edges, check_adjacency, laplacian

NAMES = ["auh1", "auh2", "auh3", "auh4"]
PAPER_EDGES = [["auh1", "auh2"], ["auh1", "auh3"], ["auh2", "auh4"], ["auh3", "auh4"]]


def test_paper_graph_is_the_4_cycle():
    A = adjacency_from_edges(NAMES, PAPER_EDGES)
    assert_allclose(A, [[0, 1, 1, 0], [1, 0, 0, 1], [1, 0, 0, 1], [0, 1, 1, 0]])
    check_adjacency(A, NAMES)
    L = laplacian(A)
    assert_allclose(L @ np.ones(4), 0.0)
    eig = np.linalg.eigvalsh(L)
    assert_allclose(eig, [0.0, 2.0, 2.0, 4.0], atol=1e-12)  # the 4-cycle's spectrum; lambda_2 > 0: connected


def test_a_disconnected_graph_has_a_second_zero_eigenvalue_and_is_refused():
    A = adjacency_from_edges(NAMES, [["auh1", "auh2"], ["auh3", "auh4"]])
    assert np.sum(np.abs(np.linalg.eigvalsh(laplacian(A))) < 1e-12) == 2
    with pytest.raises(GraphError, match="not connected"):
        check_adjacency(A, NAMES)


@pytest.mark.parametrize("edges, message", [
    ([["auh1", "auh2"], ["auh2", "auh1"]], "listed twice"),
    ([["auh1", "auh2", -1.0]], "positive number"),
    ([["auh1"]], "an edge is"),
])
def test_bad_edges_are_refused(edges, message):
    with pytest.raises(GraphError, match=message):
        adjacency_from_edges(NAMES, edges)


def test_weighted_directed_graph():
    A = np.array([[0, 0.5, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0]])
    check_adjacency(A, NAMES, undirected=False)
    with pytest.raises(GraphError, match="symmetric"):
        check_adjacency(A, NAMES)


def test_huge_weights_overflow_neither_the_check_nor_silently():
    """Weights near the float maximum: a pair is still a connected graph (no overflow warning from
    the reachability test), and weights whose sum into an agent overflows are refused, named."""
    import warnings

    pair = np.array([[0.0, 1e308], [1e308, 0.0]])
    star = np.array([[0.0, 1e308, 1e308], [1e308, 0.0, 0.0], [1e308, 0.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_adjacency(pair, ["a", "b"])
        with pytest.raises(GraphError, match="the weights into 'a' sum to more than a float holds"):
            check_adjacency(star, ["a", "b", "c"])
