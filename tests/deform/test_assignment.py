"""Tests for ud2e.deform.assignment: neighbour table, trace-and-propagation and kNN anchors, skinning weights."""

import math

import pytest
import torch
import trimesh

from ud2e.deform import assignment as asg
from ud2e.deform.assignment import (
    Anchors,
    anchors_from_nearest,
    full_resolution_anchors,
    graph_sigma,
    knn_anchors,
    neighbour_table,
    skinning_weights,
    trace_propagation_anchors,
)

# A hand-made "house" graph: square 0-1-2-3, diagonal 0-2, roof node 4 joined to 2 and 3.
HOUSE_NODES = torch.tensor(
    [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.5, 1.6, 0.0]], dtype=torch.float64
)
HOUSE_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2), (2, 4), (3, 4)]
HOUSE_NEIGHBOURS = {0: {1, 2, 3}, 1: {0, 2}, 2: {0, 1, 3, 4}, 3: {0, 2, 4}, 4: {2, 3}}


def _undirected(pairs, generator=None) -> torch.Tensor:
    e = torch.tensor(pairs, dtype=torch.long).T
    both = torch.cat([e, e.flip(0)], dim=1)
    if generator is not None:  # edge order must not matter
        both = both[:, torch.randperm(both.shape[1], generator=generator)]
    return both


def _icosphere_graph(subdivisions: int, scale: float = 1.0):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    nodes = torch.tensor(mesh.vertices, dtype=torch.float64) * scale
    return nodes, _undirected(mesh.edges_unique.tolist(), torch.Generator().manual_seed(0))


def _naive_neighbours(edge_index: torch.Tensor, num_nodes: int) -> list[list[int]]:
    out = [[] for _ in range(num_nodes)]
    for s, d in edge_index.T.tolist():
        out[s].append(d)
    return [sorted(n) for n in out]


def _naive_weights(verts, nodes, index, valid, sigma):
    weights = []
    for v in range(verts.shape[0]):
        row = []
        for slot in range(index.shape[1]):
            d2 = float(((verts[v] - nodes[index[v, slot]]) ** 2).sum())
            row.append(math.exp(-d2 / (2 * sigma**2)) if valid[v, slot] else 0.0)
        total = sum(row)
        weights.append([w / total for w in row])
    return torch.tensor(weights, dtype=torch.float64)


def test_neighbour_table_on_hand_graph():
    table = neighbour_table(_undirected(HOUSE_EDGES, torch.Generator().manual_seed(1)), 5)
    assert table.index.shape == (5, 4) and table.mask.shape == (5, 4)
    for n, expected in HOUSE_NEIGHBOURS.items():
        assert table.index[n][table.mask[n]].tolist() == sorted(expected)
        assert (table.index[n][~table.mask[n]] == n).all()  # padding repeats the node itself


def test_neighbour_table_matches_naive_loop_on_icosphere():
    nodes, edge_index = _icosphere_graph(2)
    table = neighbour_table(edge_index, nodes.shape[0])
    naive = _naive_neighbours(edge_index, nodes.shape[0])
    assert table.index.shape[1] == max(len(n) for n in naive)
    assert [table.index[n][table.mask[n]].tolist() for n in range(nodes.shape[0])] == naive


def test_neighbour_table_rejects_bad_graphs():
    with pytest.raises(ValueError, match="self loops"):
        neighbour_table(torch.tensor([[0, 1, 1], [1, 0, 1]]), 2)
    with pytest.raises(ValueError, match="duplicate"):
        neighbour_table(torch.tensor([[0, 1, 0], [1, 0, 1]]), 2)
    with pytest.raises(ValueError, match=r"must lie in \[0, 2\), got \[0, 5\]"):
        neighbour_table(torch.tensor([[0, 5], [5, 0]]), 2)


def test_graph_sigma_is_half_the_mean_edge_length_per_mesh():
    edges = _undirected(HOUSE_EDGES)
    lengths = [float((HOUSE_NODES[a] - HOUSE_NODES[b]).norm()) for a, b in HOUSE_EDGES]
    expected = 0.5 * sum(lengths) / len(lengths)
    assert torch.allclose(graph_sigma(HOUSE_NODES, edges), torch.full((5,), expected, dtype=torch.float64))
    # Two meshes packed: the second is the house scaled by 3, so its sigma is 3x.
    nodes = torch.cat([HOUSE_NODES, 3 * HOUSE_NODES])
    packed = torch.cat([edges, edges + 5], dim=1)
    sigma = graph_sigma(nodes, packed, torch.tensor([0] * 5 + [1] * 5))
    assert torch.allclose(sigma, torch.tensor([expected] * 5 + [3 * expected] * 5, dtype=torch.float64))


def test_trace_propagation_on_hand_graph_matches_naive_reference():
    gen = torch.Generator().manual_seed(2)
    edges = _undirected(HOUSE_EDGES, gen)
    home = torch.tensor([0, 1, 2, 3, 4, 2, 4, 0])
    verts = HOUSE_NODES[home] + 0.2 * torch.randn(8, 3, generator=gen, dtype=torch.float64)
    anchors = trace_propagation_anchors(verts, home, HOUSE_NODES, edges)
    assert isinstance(anchors, Anchors)
    assert anchors.index.shape == (8, 5) and anchors.index.dtype == torch.long
    assert torch.equal(anchors.index[:, 0], home)
    for v in range(8):
        h = int(home[v])
        real = anchors.weight[v] > 0
        assert set(anchors.index[v][real].tolist()) == {h} | HOUSE_NEIGHBOURS[h]
        assert int(real.sum()) == 1 + len(HOUSE_NEIGHBOURS[h])
        assert (anchors.index[v][~real] == h).all()  # padded slots: weight 0, valid index
    assert torch.allclose(anchors.weight.sum(1), torch.ones(8, dtype=torch.float64))
    # Naive reference: [home] + sorted neighbours, padded with home (invalid).
    naive_index, naive_valid = [], []
    for h in home.tolist():
        nbrs = sorted(HOUSE_NEIGHBOURS[h])
        naive_index.append([h, *nbrs] + [h] * (4 - len(nbrs)))
        naive_valid.append([True] * (1 + len(nbrs)) + [False] * (4 - len(nbrs)))
    assert anchors.index.tolist() == naive_index
    valid = torch.tensor(naive_valid)
    sigma = float(graph_sigma(HOUSE_NODES, edges)[0])
    assert torch.allclose(anchors.weight, _naive_weights(verts, HOUSE_NODES, anchors.index, valid, sigma))


def test_graph_without_edges_gives_the_home_node_alone():
    nodes = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
    verts = torch.tensor([[0.1, 0.0, 0.0], [0.7, 0.2, 0.0], [3.0, 0.0, 0.0]], dtype=torch.float64)
    anchors = trace_propagation_anchors(verts, torch.tensor([0, 1, 1]), nodes, torch.zeros(2, 0, dtype=torch.long))
    assert anchors.index.tolist() == [[0], [1], [1]]
    assert torch.equal(anchors.weight, torch.ones(3, 1, dtype=torch.float64))
    assert torch.equal(graph_sigma(nodes, torch.zeros(2, 0, dtype=torch.long)), torch.ones(2, dtype=torch.float64))


def test_weights_decrease_with_distance():
    nodes, edge_index = _icosphere_graph(1)
    gen = torch.Generator().manual_seed(3)
    home = torch.randint(0, nodes.shape[0], (200,), generator=gen)
    verts = nodes[home] + 0.1 * torch.randn(200, 3, generator=gen, dtype=torch.float64)
    anchors = trace_propagation_anchors(verts, home, nodes, edge_index)
    d2 = ((verts[:, None] - nodes[anchors.index]) ** 2).sum(-1)
    for v in range(200):
        real = anchors.weight[v] > 0
        order = torch.argsort(d2[v][real])
        assert (anchors.weight[v][real][order].diff() <= 1e-15).all()


def test_far_vertex_keeps_finite_normalized_weights():
    edges = _undirected(HOUSE_EDGES)
    verts = torch.tensor([[1e3, -2e3, 5e2]], dtype=torch.float64)
    anchors = trace_propagation_anchors(verts, torch.tensor([2]), HOUSE_NODES, edges, sigma=0.01)
    assert torch.isfinite(anchors.weight).all()
    assert torch.allclose(anchors.weight.sum(1), torch.ones(1, dtype=torch.float64))


def test_weights_are_constants_without_gradient():
    nodes, edge_index = _icosphere_graph(1)
    verts = nodes[:10].clone().requires_grad_(True)
    anchors = trace_propagation_anchors(verts, torch.arange(10), nodes, edge_index)
    assert not anchors.weight.requires_grad


def test_per_mesh_sigma_and_explicit_sigma():
    edges = _undirected(HOUSE_EDGES)
    nodes = torch.cat([HOUSE_NODES, 3 * HOUSE_NODES])
    packed = torch.cat([edges, edges + 5], dim=1)
    node_batch = torch.tensor([0] * 5 + [1] * 5)
    home = torch.tensor([2, 7])
    verts = nodes[home] + torch.tensor([[0.1, 0.2, 0.0], [0.3, 0.6, 0.0]], dtype=torch.float64)
    packed_anchors = trace_propagation_anchors(verts, home, nodes, packed, node_batch=node_batch)
    # The scaled copy (vertex offset scaled too) must get the same weights: sigma scales with the mesh.
    assert torch.allclose(packed_anchors.weight[0], packed_anchors.weight[1])
    assert torch.equal(packed_anchors.index[1], packed_anchors.index[0] + 5)
    explicit = trace_propagation_anchors(verts, home, nodes, packed, sigma=graph_sigma(nodes, packed, node_batch))
    assert torch.allclose(explicit.weight, packed_anchors.weight)


def test_skinning_weights_rejects_bad_input():
    nodes, verts = HOUSE_NODES, HOUSE_NODES[:2]
    index = torch.tensor([[0, 1], [1, 2]])
    with pytest.raises(ValueError, match="at least one valid"):
        skinning_weights(verts, nodes, index, torch.tensor([[True, True], [False, False]]), 1.0)
    with pytest.raises(ValueError, match="positive"):
        skinning_weights(verts, nodes, index, torch.ones(2, 2, dtype=torch.bool), -1.0)
    with pytest.raises(ValueError, match=r"home values must lie in \[0, 5\), got \[0, 9\]"):
        trace_propagation_anchors(verts, torch.tensor([0, 9]), nodes, _undirected(HOUSE_EDGES))


def _brute_force_knn(verts, nodes, k, vert_batch, node_batch):
    d = torch.cdist(verts, nodes)
    d[vert_batch[:, None] != node_batch[None, :]] = float("inf")
    return torch.argsort(d, dim=1)[:, :k]


@pytest.mark.parametrize("search", [asg._nearest_kdtree, asg._nearest_torch])
def test_knn_search_matches_brute_force_and_isolates_batches(search):
    gen = torch.Generator().manual_seed(4)
    nodes = torch.randn(60, 3, generator=gen, dtype=torch.float64)  # two meshes overlapping in space
    verts = torch.randn(300, 3, generator=gen, dtype=torch.float64)
    node_batch = torch.tensor([0] * 25 + [1] * 35)
    vert_batch = torch.tensor([0] * 120 + [1] * 180)
    index, valid = search(verts, nodes, 7, vert_batch, node_batch)
    assert valid.all()
    assert torch.equal(index, _brute_force_knn(verts, nodes, 7, vert_batch, node_batch))
    assert torch.equal(node_batch[index], vert_batch[:, None].expand(-1, 7))


@pytest.mark.parametrize("search", [asg._nearest_kdtree, asg._nearest_torch])
def test_knn_search_pads_meshes_with_fewer_nodes_than_k(search):
    nodes = torch.tensor([[0.0, 0, 0], [1, 0, 0], [5, 0, 0], [6, 0, 0], [7, 0, 0], [8, 0, 0]], dtype=torch.float64)
    verts = torch.tensor([[0.2, 0, 0], [6.1, 0, 0]], dtype=torch.float64)
    index, valid = search(verts, nodes, 3, torch.tensor([0, 1]), torch.tensor([0, 0, 1, 1, 1, 1]))
    assert index.tolist() == [[0, 1, 0], [3, 4, 2]]
    assert valid.tolist() == [[True, True, False], [True, True, True]]


def test_knn_anchors_weights_and_sigma():
    nodes, edge_index = _icosphere_graph(1)
    gen = torch.Generator().manual_seed(5)
    verts = 1.1 * torch.randn(100, 3, generator=gen, dtype=torch.float64)
    anchors = knn_anchors(verts, nodes, 5, edge_index=edge_index)
    assert torch.equal(anchors.index, _brute_force_knn(verts, nodes, 5, torch.zeros(100), torch.zeros(42)))
    sigma = float(graph_sigma(nodes, edge_index)[0])
    expected = _naive_weights(verts, nodes, anchors.index, torch.ones(100, 5, dtype=torch.bool), sigma)
    assert torch.allclose(anchors.weight, expected)
    assert (anchors.weight.diff(dim=1) <= 1e-15).all()  # nearest first -> weights non-increasing
    with pytest.raises(ValueError, match="sigma is None and no edge_index"):
        knn_anchors(verts, nodes, 5)
    with pytest.raises(ValueError, match="k must be >= 1, got 0"):
        knn_anchors(verts, nodes, 0, sigma=0.1)


def test_knn_anchors_padding_has_zero_weight():
    nodes = HOUSE_NODES
    verts = torch.tensor([[0.1, 0.1, 0.0], [0.9, 0.9, 0.0]], dtype=torch.float64)
    anchors = knn_anchors(verts, nodes, 7, sigma=0.5)
    assert anchors.index.shape == (2, 7)
    assert (anchors.weight[:, 5:] == 0).all() and (anchors.weight[:, :5] > 0).all()
    assert torch.allclose(anchors.weight.sum(1), torch.ones(2, dtype=torch.float64))


def test_anchors_from_nearest_on_vertices_equals_direct():
    nodes, edge_index = _icosphere_graph(1)
    gen = torch.Generator().manual_seed(6)
    home = torch.randint(0, nodes.shape[0], (150,), generator=gen)
    ref_verts = nodes[home] + 0.05 * torch.randn(150, 3, generator=gen, dtype=torch.float64)
    direct = trace_propagation_anchors(ref_verts, home, nodes, edge_index)
    borrowed = anchors_from_nearest(ref_verts.clone().requires_grad_(True), ref_verts, home, nodes, edge_index)
    assert torch.equal(borrowed.index, direct.index)
    assert torch.allclose(borrowed.weight, direct.weight)
    assert not borrowed.weight.requires_grad


def test_anchors_from_nearest_uses_the_nearest_reference_vertex_of_the_same_mesh():
    edges = _undirected(HOUSE_EDGES)
    nodes = torch.cat([HOUSE_NODES, HOUSE_NODES])
    packed = torch.cat([edges, edges + 5], dim=1)
    ref_verts = torch.cat([HOUSE_NODES, HOUSE_NODES])
    ref_home = torch.arange(10)
    points = torch.tensor([[0.95, 0.05, 0.0], [0.45, 1.5, 0.0]], dtype=torch.float64)
    anchors = anchors_from_nearest(
        points, ref_verts, ref_home, nodes, packed,
        point_batch=torch.tensor([1, 0]), ref_batch=torch.tensor([0] * 5 + [1] * 5),
    )
    assert anchors.index[:, 0].tolist() == [6, 4]  # node 1 of mesh 1, node 4 of mesh 0


def test_full_resolution_anchors_through_vertex_map():
    nodes, edge_index = _icosphere_graph(1)
    gen = torch.Generator().manual_seed(7)
    dec_home = torch.randint(0, nodes.shape[0], (80,), generator=gen)
    dec_verts = nodes[dec_home] + 0.05 * torch.randn(80, 3, generator=gen, dtype=torch.float64)
    vertex_map = torch.randint(0, 80, (400,), generator=gen)
    full_verts = dec_verts[vertex_map] + 0.01 * torch.randn(400, 3, generator=gen, dtype=torch.float64)
    full = full_resolution_anchors(full_verts, vertex_map, dec_home, nodes, edge_index)
    assert torch.equal(full.index[:, 0], dec_home[vertex_map])
    expected = trace_propagation_anchors(full_verts, dec_home[vertex_map], nodes, edge_index)
    assert torch.equal(full.index, expected.index) and torch.allclose(full.weight, expected.weight)
    with pytest.raises(ValueError, match=r"vertex_map values must lie in \[0, 80\)"):
        full_resolution_anchors(full_verts, vertex_map + 80, dec_home, nodes, edge_index)
