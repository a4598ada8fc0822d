"""Communication graph of the formation (paper Section 2.1) and Assumption 1."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class GraphError(ValueError):
    """A graph violates Assumption 1 or is malformed. ``rule`` names what failed."""

    def __init__(self, rule: str, detail: str) -> None:
        super().__init__(f"{rule}: {detail}")
        self.rule = rule
        self.detail = detail


@dataclass(frozen=True)
class Graph:
    """Undirected graph with a virtual leader.

    ``adjacency[i, j] = 1`` when drone i receives from drone j; ``leader[i] = 1`` when
    drone i hears the virtual leader. Build with :func:`make_graph`, which validates.
    """

    adjacency: Array  # (N, N)
    leader: Array  # (N,)

    @property
    def size(self) -> int:
        return int(self.adjacency.shape[0])

    @property
    def degree(self) -> Array:
        """``d_i = Σ_j a_ji`` (equal to the row sum for an undirected graph)."""
        return np.asarray(self.adjacency.sum(axis=0), dtype=np.float64)

    @property
    def laplacian(self) -> Array:
        """``L = D − A``."""
        return np.diag(self.degree) - self.adjacency

    @property
    def h_matrix(self) -> Array:
        """``H = L + B``, symmetric positive definite under Assumption 1 (Lemma 1)."""
        return self.laplacian + np.diag(self.leader)

    @property
    def gain(self) -> Array:
        """``d_i + b_i`` for every drone, shape (N,)."""
        return self.degree + self.leader

    def neighbours(self, i: int) -> list[int]:
        """Zero-based indices of the drones that drone ``i`` receives from."""
        return [int(j) for j in np.flatnonzero(self.adjacency[i])]


def make_graph(adjacency: Array | list[list[float]], leader: Array | list[float]) -> Graph:
    """Validate Assumption 1 and return a :class:`Graph`.

    Raises :class:`GraphError` for: a non-square or mismatched matrix, entries other than
    0/1, a self-loop, an asymmetric adjacency, a drone with no path from the leader, and
    (as a numerical cross-check) an ``H`` that is not positive definite.
    """
    a = np.asarray(adjacency, dtype=np.float64)
    b = np.asarray(leader, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise GraphError("square adjacency", f"adjacency has shape {a.shape}")
    n = a.shape[0]
    if n == 0:
        raise GraphError("non-empty", "the graph has no drones")
    if b.shape != (n,):
        raise GraphError("size mismatch", f"leader has {b.size} entries for {n} drones")
    if not np.all(np.isin(a, (0.0, 1.0))) or not np.all(np.isin(b, (0.0, 1.0))):
        raise GraphError("0/1 entries", "adjacency and leader entries must be 0 or 1")
    loops = np.flatnonzero(np.diag(a))
    if loops.size:
        raise GraphError("no self-loops", f"drone {int(loops[0]) + 1} lists itself (a_ii = 1)")
    asym = np.argwhere(a != a.T)
    if asym.size:
        i, j = (int(v) + 1 for v in asym[0])
        raise GraphError(
            "symmetric adjacency", f"a_{i}{j} != a_{j}{i} (the graph must be undirected)"
        )
    unreached = _unreached_from_leader(a, b)
    if unreached:
        raise GraphError(
            "leader spanning tree",
            f"no path from the leader to drone(s) {', '.join(str(i + 1) for i in unreached)}",
        )
    graph = Graph(adjacency=a, leader=b)
    eig_min = float(np.linalg.eigvalsh(graph.h_matrix).min())
    if eig_min <= 1e-9:
        raise GraphError("H positive definite", f"smallest eigenvalue of H is {eig_min:.3g}")
    return graph


def _unreached_from_leader(a: Array, b: Array) -> list[int]:
    """Drones with no path from the virtual leader (breadth-first from every b_i = 1)."""
    n = a.shape[0]
    seen = [bool(b[i]) for i in range(n)]
    queue = deque(i for i in range(n) if seen[i])
    while queue:
        i = queue.popleft()
        for j in np.flatnonzero(a[:, i]):  # j receives from i
            if not seen[j]:
                seen[j] = True
                queue.append(int(j))
    return [i for i in range(n) if not seen[i]]
