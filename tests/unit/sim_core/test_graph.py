"""CONTROL_SPEC §9.4: adjacency (a_ij = 1 iff i receives from j), degree, Laplacian, spanning tree."""

import numpy as np
import pytest

from sim_core.graph import chain_graph, graph_from_edges, ring_graph

IDS = ["uav-1", "uav-3", "uav-2", "uav-4"]


@pytest.mark.parametrize("builder", [chain_graph, ring_graph])
@pytest.mark.parametrize("n", [1, 2, 4, 9])
def test_laplacian_rows_sum_to_zero(builder, n: int) -> None:  # type: ignore[no-untyped-def]
    g = builder([f"u{i}" for i in range(n)])
    L = g.laplacian
    assert np.allclose(L.sum(axis=1), 0)
    assert np.all(L - np.diag(np.diag(L)) <= 0)
    assert np.array_equal(np.diag(L), g.in_degree)


def test_chain_neighbours_leader_last() -> None:
    g = chain_graph(IDS)
    assert [g.neighbour_ids(u) for u in IDS] == [["uav-3"], ["uav-2"], ["uav-4"], []]
    assert g.in_degree.tolist() == [1, 1, 1, 0]
    assert g.spanning_tree_roots() == [3]  # the leader reaches everyone
    ev = g.eigenvalues()
    assert np.allclose(ev, [0, 1, 1, 1])


def test_ring_neighbours_and_spectrum() -> None:
    g = ring_graph(IDS)
    assert [sorted(g.neighbour_ids(u)) for u in IDS] == [
        ["uav-3", "uav-4"],
        ["uav-1", "uav-2"],
        ["uav-3", "uav-4"],
        ["uav-1", "uav-2"],
    ]
    # undirected cycle C4: eigenvalues 2 - 2 cos(2 pi m / 4) = 0, 2, 2, 4
    assert np.allclose(g.eigenvalues().real, [0, 2, 2, 4], atol=1e-12)
    assert g.has_spanning_tree() and g.spanning_tree_roots() == [0, 1, 2, 3]


def test_edges_and_spanning_tree_from_edge_list() -> None:
    ids = ["a", "b", "c"]
    assert not graph_from_edges(ids, [("a", "b")]).has_spanning_tree()
    assert not graph_from_edges(ids, [("a", "b"), ("c", "b")]).has_spanning_tree()  # two roots
    g = graph_from_edges(ids, [("a", "b"), ("b", "c")])
    assert g.spanning_tree_roots() == [0]
    assert g.edges() == [("a", "b"), ("b", "c")]
    assert g.adjacency[1, 0] == 1  # b receives from a
    with pytest.raises(ValueError, match="unknown UAV"):
        graph_from_edges(ids, [("a", "z")])
    with pytest.raises(ValueError, match="self-loop"):
        graph_from_edges(ids, [("a", "a")])


def test_as_dict_is_json_ready() -> None:
    import json

    d = ring_graph(IDS).as_dict()
    assert json.loads(json.dumps(d))["has_spanning_tree"] is True
    assert d["in_degree"] == [2, 2, 2, 2]


def test_large_chain_spanning_tree_is_fast_enough() -> None:
    g = chain_graph([f"u{i}" for i in range(2000)])
    assert g.spanning_tree_roots() == [1999]
