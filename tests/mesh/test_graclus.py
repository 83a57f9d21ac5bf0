"""Tests for ud2e.mesh.graclus against slow Python references kept here."""

import random

import numpy as np
import pytest
import torch
import trimesh

from ud2e.mesh.graclus import graclus_cluster
from ud2e.mesh.graph import batch_graphs, mesh_edge_index


def _grid_faces(n):
    i = np.arange(n - 1)
    col, row = np.meshgrid(i, i)
    a = (row * n + col).ravel()
    return np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])


def _icosphere_edges(subdivisions=3):
    ico = trimesh.creation.icosphere(subdivisions)
    return mesh_edge_index(torch.from_numpy(ico.faces), len(ico.vertices)), len(ico.vertices)


def _grid_edges(n=20):
    return mesh_edge_index(torch.from_numpy(_grid_faces(n)), n * n), n * n


def _symmetric_random_weights(edge_index, seed):
    """Distinct positive weights, equal for (i, j) and (j, i)."""
    rng = np.random.default_rng(seed)
    src, dst = edge_index.tolist()
    values = {}
    for i, j in zip(src, dst):
        values.setdefault((min(i, j), max(i, j)), 1.0 + rng.random())
    return torch.tensor([values[min(i, j), max(i, j)] for i, j in zip(src, dst)], dtype=torch.float64)


def _neighbours_and_scores(edge_index, num_nodes, weight=None):
    src, dst = edge_index.tolist()
    w = [1.0] * len(src) if weight is None else weight.tolist()
    degree = [0.0] * num_nodes
    for i, wij in zip(src, w):
        degree[i] += wij
    neighbours = [[] for _ in range(num_nodes)]
    for i, j, wij in zip(src, dst, w):
        neighbours[i].append((j, wij * (1 / degree[i] + 1 / degree[j])))
    return neighbours


def sequential_graclus(edge_index, num_nodes, seed):
    """The paper's Graclus: visit vertices in random order, match each free one to its best free neighbour."""
    neighbours = _neighbours_and_scores(edge_index, num_nodes)
    order = list(range(num_nodes))
    random.Random(seed).shuffle(order)
    partner = list(range(num_nodes))
    matched = [False] * num_nodes
    for i in order:
        if matched[i]:
            continue
        free = [(score, j) for j, score in neighbours[i] if not matched[j]]
        matched[i] = True
        if free:
            best = max(score for score, _ in free)
            j = random.Random(seed * 7919 + i).choice([j for score, j in free if score == best])
            matched[j] = True
            partner[i], partner[j] = j, i
    return partner


def global_greedy_graclus(edge_index, num_nodes, weight):
    """Match edges in decreasing score order while both ends are free (unique for distinct scores)."""
    neighbours = _neighbours_and_scores(edge_index, num_nodes, weight)
    edges = sorted(((score, i, j) for i in range(num_nodes) for j, score in neighbours[i] if i < j), reverse=True)
    partner = list(range(num_nodes))
    for _, i, j in edges:
        if partner[i] == i and partner[j] == j:
            partner[i], partner[j] = j, i
    return partner


def _pairs_of(cluster):
    groups = {}
    for v, c in enumerate(cluster.tolist()):
        groups.setdefault(c, []).append(v)
    return sorted(tuple(g) for g in groups.values())


def _partner_pairs(partner):
    return sorted({tuple(sorted({i, p})) for i, p in enumerate(partner)})


def _assert_valid_maximal_matching(cluster, edge_index, num_nodes):
    assert cluster.shape == (num_nodes,) and cluster.dtype == torch.long
    num_clusters = int(cluster.max()) + 1
    assert set(cluster.tolist()) == set(range(num_clusters)), "ids not consecutive"
    sizes = torch.bincount(cluster)
    assert int(sizes.min()) >= 1 and int(sizes.max()) <= 2
    edges = set(map(tuple, edge_index.t().tolist()))
    for group in _pairs_of(cluster):
        if len(group) == 2:
            assert group in edges, f"pair {group} not joined by an edge"
    singleton = (sizes == 1)[cluster]
    src, dst = edge_index
    assert not bool((singleton[src] & singleton[dst]).any()), "an edge joins two singletons"
    return num_clusters


@pytest.mark.parametrize("make_graph", [_icosphere_edges, _grid_edges], ids=["icosphere", "grid"])
def test_valid_maximal_matching_close_to_sequential_reference(make_graph):
    edge_index, num_nodes = make_graph()
    ours, reference = [], []
    for seed in range(4):
        cluster = graclus_cluster(edge_index, num_nodes, generator=torch.Generator().manual_seed(seed))
        ours.append(_assert_valid_maximal_matching(cluster, edge_index, num_nodes))
        reference.append(len(_partner_pairs(sequential_graclus(edge_index, num_nodes, seed))))
    assert 0.5 * num_nodes <= np.mean(ours) <= 0.6 * num_nodes
    assert abs(np.mean(ours) - np.mean(reference)) <= 0.04 * np.mean(reference)


@pytest.mark.parametrize("make_graph", [_icosphere_edges, _grid_edges], ids=["icosphere", "grid"])
def test_equals_global_greedy_without_jitter(make_graph):
    edge_index, num_nodes = make_graph()
    weight = _symmetric_random_weights(edge_index, seed=1)
    cluster = graclus_cluster(edge_index, num_nodes, weight, jitter=0.0)
    _assert_valid_maximal_matching(cluster, edge_index, num_nodes)
    assert _pairs_of(cluster) == _partner_pairs(global_greedy_graclus(edge_index, num_nodes, weight))


def test_deterministic_per_seed_and_varies_across_seeds():
    edge_index, num_nodes = _icosphere_edges(3)
    first = graclus_cluster(edge_index, num_nodes, generator=torch.Generator().manual_seed(3))
    again = graclus_cluster(edge_index, num_nodes, generator=torch.Generator().manual_seed(3))
    other = graclus_cluster(edge_index, num_nodes, generator=torch.Generator().manual_seed(4))
    assert torch.equal(first, again)
    assert _pairs_of(first) != _pairs_of(other)
    # Without jitter the order is fixed: no randomness at all.
    fixed = graclus_cluster(edge_index, num_nodes, jitter=0.0)
    assert torch.equal(fixed, graclus_cluster(edge_index, num_nodes, jitter=0.0))


def test_batch_never_crosses_graphs_and_matches_separate_runs():
    ico_edges, ico_n = _icosphere_edges(2)
    grid_edges, grid_n = _grid_edges(9)
    _, edge_index, batch = batch_graphs(
        [torch.zeros(ico_n, 3), torch.zeros(grid_n, 3)], [ico_edges, grid_edges]
    )
    num_nodes = ico_n + grid_n
    cluster = graclus_cluster(edge_index, num_nodes, generator=torch.Generator().manual_seed(0))
    _assert_valid_maximal_matching(cluster, edge_index, num_nodes)
    cluster_batch = torch.zeros(int(cluster.max()) + 1, dtype=torch.long).scatter_(0, cluster, batch)
    assert torch.equal(cluster_batch[cluster], batch), "a cluster spans two graphs"
    assert bool((cluster_batch[1:] >= cluster_batch[:-1]).all()), "cluster ids not grouped by graph"
    # Deterministic order: the batched matching is exactly the two separate matchings.
    together = _pairs_of(graclus_cluster(edge_index, num_nodes, jitter=0.0))
    alone_ico = _pairs_of(graclus_cluster(ico_edges, ico_n, jitter=0.0))
    alone_grid = [tuple(v + ico_n for v in g) for g in _pairs_of(graclus_cluster(grid_edges, grid_n, jitter=0.0))]
    assert together == sorted(alone_ico + alone_grid)


def test_hand_computed_path_prefers_low_degree_ends():
    # Path 0-1-2-3: scores 1/1+1/2 = 1.5 at both ends, 1/2+1/2 = 1 in the middle.
    edge_index = torch.tensor([[0, 1, 1, 2, 2, 3], [1, 0, 2, 1, 3, 2]])
    cluster = graclus_cluster(edge_index, 4, generator=torch.Generator().manual_seed(0))
    assert cluster.tolist() == [0, 0, 1, 1]
    # A weighted middle edge wins: 5 * (1/6 + 1/6) > 1 * (1/1 + 1/6).
    weight = torch.tensor([1.0, 1.0, 5.0, 5.0, 1.0, 1.0])
    assert graclus_cluster(edge_index, 4, weight, jitter=0.0).tolist() == [0, 1, 1, 2]


def test_graph_without_edges_gives_singletons():
    cluster = graclus_cluster(torch.empty(2, 0, dtype=torch.long), 5)
    assert cluster.tolist() == [0, 1, 2, 3, 4]


def test_rejects_bad_input():
    edge_index = torch.tensor([[0, 1], [1, 0]])
    with pytest.raises(ValueError, match="num_nodes is 1"):
        graclus_cluster(edge_index, 1)
    with pytest.raises(ValueError, match="both directions"):
        graclus_cluster(torch.tensor([[0, 1], [1, 2]]), 3)
    with pytest.raises(ValueError, match="positive"):
        graclus_cluster(edge_index, 2, torch.tensor([1.0, -1.0]))
    with pytest.raises(ValueError, match="jitter"):
        graclus_cluster(edge_index, 2, jitter=1.5)
