"""The communication graph of section II-B: adjacency A, pinning B, Laplacian L and H = L + B.

Followers are numbered 1..N in scenario files and on the wire; arrays here are indexed 0..N-1
(row i-1 is follower i). The leader is node 0 and appears only through the pinning vector b.

Assumption 1 asks for a connected follower graph with at least one pinned follower. What the
proofs use is its consequence, Lemma 1: H is symmetric positive definite. H is positive definite
exactly when every follower can reach the leader through the graph (each connected component of
the follower graph holds a pinned follower), so that is the condition checked here; a graph that
fails it is refused with the list of followers that cannot reach the leader.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agents.core.errors import GraphError


@dataclass(frozen=True)
class Graph:
    """An undirected follower graph with leader pinning.

    Attributes:
        adjacency: (N, N) symmetric 0/1 matrix, zero diagonal; a_ij = 1 when followers i and j
            exchange estimates.
        pinning: (N,) 0/1 vector; b_i = 1 when follower i receives the leader's state.
    """

    adjacency: npt.NDArray[np.float64]
    pinning: npt.NDArray[np.float64]

    @property
    def n_followers(self) -> int:
        return int(self.pinning.shape[0])

    @property
    def laplacian(self) -> npt.NDArray[np.float64]:
        """L = D - A, with D the degree matrix (section II-B)."""
        return np.diag(self.adjacency.sum(axis=1)) - self.adjacency

    @property
    def pinning_matrix(self) -> npt.NDArray[np.float64]:
        """H = L + B (section II-B)."""
        return self.laplacian + np.diag(self.pinning)

    @property
    def eta(self) -> npt.NDArray[np.float64]:
        """eta_i = a_i0 + sum_m a_im (the normaliser of eq. (4)), shape (N,)."""
        return self.adjacency.sum(axis=1) + self.pinning

    def neighbours(self, follower_id: int) -> list[int]:
        """Graph neighbours of a follower, as 1-based ids."""
        row = self.adjacency[self._index(follower_id)]
        return [int(j) + 1 for j in np.flatnonzero(row)]

    def is_pinned(self, follower_id: int) -> bool:
        return bool(self.pinning[self._index(follower_id)] > 0)

    def _index(self, follower_id: int) -> int:
        """The row of follower ``follower_id`` (1..N); another id is a ValueError (0 or -1 read
        the last followers' rows)."""
        n = len(self.pinning)
        if not (isinstance(follower_id, (int, np.integer)) and 1 <= follower_id <= n):
            raise ValueError(f"no follower {follower_id} in a graph of {n}")
        return int(follower_id) - 1

    def edges(self) -> list[tuple[int, int]]:
        """Undirected follower edges (i < j), 1-based."""
        ii, jj = np.nonzero(np.triu(self.adjacency, k=1))
        return [(int(i) + 1, int(j) + 1) for i, j in zip(ii, jj)]


def unreachable_followers(
    adjacency: npt.ArrayLike, pinning: npt.ArrayLike
) -> list[int]:
    """Followers (1-based) with no path to the leader, in ascending order."""
    a = np.asarray(adjacency) > 0
    reached = np.asarray(pinning) > 0
    frontier = reached.copy()
    while frontier.any():
        new = a[frontier].any(axis=0) & ~reached
        reached |= new
        frontier = new
    return [int(i) + 1 for i in np.flatnonzero(~reached)]


def make_graph(
    n_followers: int,
    edges: Iterable[Sequence[int]],
    pinned: Iterable[int],
    *,
    check: bool = True,
) -> Graph:
    """Build a graph from 1-based follower edges and pinned follower ids.

    Args:
        n_followers: N, the number of followers (ids 1..N).
        edges: undirected pairs (i, j) of follower ids; order and duplicates do not matter.
        pinned: ids of the followers that receive the leader's state directly.
        check: refuse a graph in which some follower cannot reach the leader.

    Raises:
        GraphError: an id outside 1..N, a self loop, or (with check) unreachable followers.
    """
    if n_followers < 1:
        raise GraphError(f"a fleet needs at least one follower, got {n_followers}")
    a = np.zeros((n_followers, n_followers))
    b = np.zeros(n_followers)
    for edge in edges:
        if len(edge) != 2:
            raise GraphError(f"an edge joins two followers, got {list(edge)}")
        i, j = int(edge[0]), int(edge[1])
        for k in (i, j):
            if not 1 <= k <= n_followers:
                raise GraphError(f"edge {[i, j]} names follower {k}, but ids run 1..{n_followers}")
        if i == j:
            raise GraphError(f"edge {[i, j]} is a self loop")
        a[i - 1, j - 1] = a[j - 1, i - 1] = 1.0
    for k in pinned:
        k = int(k)
        if not 1 <= k <= n_followers:
            raise GraphError(f"pinned follower {k} is not in 1..{n_followers}")
        b[k - 1] = 1.0
    if check:
        missing = unreachable_followers(a, b)
        if missing:
            names = ", ".join(str(k) for k in missing)
            who = f"followers {names}" if len(missing) > 1 else f"follower {names}"
            raise GraphError(
                f"{who} cannot reach the leader (Assumption 1: the graph must connect "
                "every follower to a pinned follower)"
            )
    a.setflags(write=False)
    b.setflags(write=False)
    return Graph(adjacency=a, pinning=b)
