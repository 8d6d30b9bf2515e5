import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.core.errors import GraphError
from agents.core.graph import make_graph, unreachable_followers


def test_chain_matrices():
    g = make_graph(3, [(1, 2), (2, 3)], [1])
    assert g.adjacency.tolist() == [[0, 1, 0], [1, 0, 1], [0, 1, 0]]
    assert g.pinning.tolist() == [1, 0, 0]
    assert np.allclose(g.laplacian, [[1, -1, 0], [-1, 2, -1], [0, -1, 1]])
    assert np.allclose(g.pinning_matrix, [[2, -1, 0], [-1, 2, -1], [0, -1, 1]])
    assert g.eta.tolist() == [2, 2, 1]
    assert g.neighbours(2) == [1, 3] and g.is_pinned(1) and not g.is_pinned(3)
    assert g.edges() == [(1, 2), (2, 3)]


def test_unreachable_followers_are_named():
    with pytest.raises(GraphError, match=r"followers 3, 4 cannot reach the leader"):
        make_graph(4, [(1, 2), (3, 4)], [1])
    with pytest.raises(GraphError, match="cannot reach the leader"):
        make_graph(2, [(1, 2)], [])


@pytest.mark.parametrize("edges,pinned,message", [
    ([(1, 5)], [1], "ids run 1..3"),
    ([(2, 2)], [1], "self loop"),
    ([], [7], "not in 1..3"),
])
def test_malformed_graphs(edges, pinned, message):
    with pytest.raises(GraphError, match=message):
        make_graph(3, edges, pinned)


@st.composite
def random_graph(draw):
    n = draw(st.integers(1, 8))
    pairs = [(i, j) for i in range(1, n + 1) for j in range(i + 1, n + 1)]
    edges = draw(st.lists(st.sampled_from(pairs), unique=True)) if pairs else []
    pinned = draw(st.lists(st.integers(1, n), unique=True, max_size=n))
    return n, edges, pinned


@settings(max_examples=300, deadline=None)
@given(random_graph())
def test_h_positive_definite_exactly_when_every_follower_reaches_the_leader(graph):
    """Lemma 1 and its converse: H = L + B is positive definite iff no follower is cut off."""
    n, edges, pinned = graph
    g = make_graph(n, edges, pinned, check=False)
    h = g.pinning_matrix
    assert np.allclose(h, h.T)
    positive_definite = np.linalg.eigvalsh(h).min() > 1e-9
    assert positive_definite == (unreachable_followers(g.adjacency, g.pinning) == [])
    connected_and_pinned = len(unreachable_followers(g.adjacency, np.eye(n)[0])) == 0 and len(pinned) > 0
    if connected_and_pinned:  # Assumption 1 itself implies it
        assert positive_definite
