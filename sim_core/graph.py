"""Information-architecture graph (CONTROL_SPEC §9.4, corrects S-53..S-55).

``a_ij = 1`` iff UAV i **receives** information from UAV j (edge j -> i); in-degree
``deg_i = sum_j a_ij``; Laplacian ``L = D - A`` (``L 1 = 0``). UAV indices are slot indices
0..n-1; ids are kept alongside. The graph's edges are exactly the agents' subscriptions.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["InformationGraph", "chain_graph", "graph_from_edges", "ring_graph"]


@dataclass(frozen=True)
class InformationGraph:
    """A directed information graph over UAV ids (slot order)."""

    ids: tuple[str, ...]
    adjacency: NDArray[np.int8]
    """(n, n), a[i, j] = 1 iff i receives from j."""
    kind: str = "custom"

    def __post_init__(self) -> None:
        a = self.adjacency
        n = len(self.ids)
        if a.shape != (n, n):
            raise ValueError(f"adjacency must be ({n}, {n}), got {a.shape}")
        if len(set(self.ids)) != n:
            raise ValueError("graph ids must be unique")
        if np.any(np.diag(a) != 0):
            raise ValueError("self-loops are not allowed (a_ii = 0)")
        if not np.isin(a, (0, 1)).all():
            raise ValueError("adjacency entries must be 0 or 1")

    @property
    def n(self) -> int:
        return len(self.ids)

    @property
    def in_degree(self) -> NDArray[np.int64]:
        """deg_i = sum_j a_ij: how many UAVs i listens to."""
        deg: NDArray[np.int64] = self.adjacency.sum(axis=1).astype(np.int64)
        return deg

    @property
    def laplacian(self) -> NDArray[np.float64]:
        """L = D - A: l_ii = sum_{j != i} a_ij, l_ij = -a_ij (rows sum to 0)."""
        a = self.adjacency.astype(np.float64)
        return np.diag(a.sum(axis=1)) - a

    def eigenvalues(self) -> NDArray[np.complex128]:
        """Eigenvalues of L, sorted by real part then imaginary part."""
        ev = np.linalg.eigvals(self.laplacian).astype(np.complex128)
        return ev[np.lexsort((ev.imag, ev.real))]

    def neighbours(self, i: int) -> list[int]:
        """Slots UAV i receives from (its subscriptions), ascending."""
        return [int(j) for j in np.flatnonzero(self.adjacency[i])]

    def neighbour_ids(self, uav_id: str) -> list[str]:
        """Ids UAV ``uav_id`` receives from."""
        return [self.ids[j] for j in self.neighbours(self.ids.index(uav_id))]

    def edges(self) -> list[tuple[str, str]]:
        """(sender, receiver) pairs, i.e. j -> i for every a_ij = 1."""
        i, j = np.nonzero(self.adjacency)
        return [(self.ids[b], self.ids[a]) for a, b in zip(i.tolist(), j.tolist(), strict=True)]

    def _reach(self, start: int, forward: bool) -> set[int]:
        """Slots reached from ``start`` along information flow (forward) or against it."""
        a = self.adjacency if not forward else self.adjacency.T  # forward: row j lists receivers of j
        seen, stack = {start}, [start]
        while stack:
            for k in np.flatnonzero(a[stack.pop()]).tolist():
                if k not in seen:
                    seen.add(k)
                    stack.append(k)
        return seen

    def spanning_tree_roots(self) -> list[int]:
        """Slots from which every UAV is reachable along information flow (j -> i).

        O(n + m) after the adjacency scan: the last-finished node of a depth-first search is
        in a source component; the roots, if any, are exactly that component.
        """
        n = self.n
        if n == 0:
            return []
        order: list[int] = []
        visited = np.zeros(n, dtype=bool)
        send = self.adjacency.T
        for s0 in range(n):
            if visited[s0]:
                continue
            visited[s0] = True
            stack: list[tuple[int, list[int]]] = [(s0, np.flatnonzero(send[s0]).tolist())]
            while stack:
                node, todo = stack[-1]
                while todo and visited[todo[-1]]:
                    todo.pop()
                if todo:
                    k = todo.pop()
                    visited[k] = True
                    stack.append((k, np.flatnonzero(send[k]).tolist()))
                else:
                    order.append(node)
                    stack.pop()
        cand = order[-1]
        if len(self._reach(cand, forward=True)) < n:
            return []
        return sorted(self._reach(cand, forward=False))

    def has_spanning_tree(self) -> bool:
        """True iff the graph contains a directed spanning tree (some root reaches all)."""
        return bool(self.spanning_tree_roots())

    def as_dict(self) -> dict[str, object]:
        """JSON-ready summary (DESIGN §5 ``/missions/{id}/graph``)."""
        ev = self.eigenvalues()
        return {
            "kind": self.kind,
            "ids": list(self.ids),
            "adjacency": self.adjacency.tolist(),
            "in_degree": self.in_degree.tolist(),
            "laplacian": self.laplacian.tolist(),
            "eigenvalues": [[float(e.real), float(e.imag)] for e in ev],
            "has_spanning_tree": self.has_spanning_tree(),
            "edges": [list(e) for e in self.edges()],
        }


def chain_graph(ids: Sequence[str]) -> InformationGraph:
    """Minimally persistent leader–follower chain (§9.1): slot i receives from slot i+1 (0-based)."""
    n = len(ids)
    a = np.zeros((n, n), dtype=np.int8)
    idx = np.arange(n - 1)
    a[idx, idx + 1] = 1
    return InformationGraph(tuple(ids), a, "chain")


def ring_graph(ids: Sequence[str]) -> InformationGraph:
    """Non-minimal ring (§9.2): slot i receives from slots i-1 and i+1 (mod n)."""
    n = len(ids)
    a = np.zeros((n, n), dtype=np.int8)
    if n > 1:
        idx = np.arange(n)
        a[idx, (idx + 1) % n] = 1
        a[idx, (idx - 1) % n] = 1
    return InformationGraph(tuple(ids), a, "ring")


def graph_from_edges(ids: Sequence[str], edges: Iterable[tuple[str, str]]) -> InformationGraph:
    """Graph from (sender, receiver) pairs; unknown ids and self-loops raise ValueError."""
    pos = {u: k for k, u in enumerate(ids)}
    if len(pos) != len(ids):
        raise ValueError("graph ids must be unique")
    a = np.zeros((len(ids), len(ids)), dtype=np.int8)
    for src, dst in edges:
        if src not in pos or dst not in pos:
            raise ValueError(f"edge ({src!r} -> {dst!r}) names an unknown UAV")
        if src == dst:
            raise ValueError(f"self-loop on {src!r} is not allowed")
        a[pos[dst], pos[src]] = 1
    return InformationGraph(tuple(ids), a, "custom")
