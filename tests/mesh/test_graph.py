"""Tests for ud2e.mesh.graph: mesh edges, kNN graphs and PyG-style packing."""

import numpy as np
import pytest
import torch
import trimesh

from ud2e.mesh.graph import batch_graphs, knn_edge_index, mesh_edge_index


def _edge_set(edge_index):
    return set(map(tuple, edge_index.t().tolist()))


def _assert_canonical(edge_index, num_verts):
    """Both directions, sorted by source then target, no duplicates, no self loops, in range."""
    assert edge_index.dtype == torch.long and edge_index.shape[0] == 2
    src, dst = edge_index
    key = src * num_verts + dst
    assert bool((key[1:] > key[:-1]).all()), "not strictly sorted (duplicates or unsorted)"
    assert not bool((src == dst).any())
    assert _edge_set(edge_index) == _edge_set(edge_index.flip(0))
    assert int(edge_index.min()) >= 0 and int(edge_index.max()) < num_verts


def test_tetrahedron_has_all_twelve_directed_edges():
    faces = torch.tensor([[0, 1, 2], [0, 3, 1], [1, 3, 2], [0, 2, 3]])
    edge_index = mesh_edge_index(faces, 4)
    expected = {(i, j) for i in range(4) for j in range(4) if i != j}
    assert edge_index.shape == (2, 12)
    assert _edge_set(edge_index) == expected
    _assert_canonical(edge_index, 4)


def test_quad_known_edges_and_isolated_vertex():
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    edge_index = mesh_edge_index(faces, 5)  # vertex 4 is isolated
    assert edge_index.tolist() == [[0, 0, 0, 1, 1, 2, 2, 2, 3, 3], [1, 2, 3, 0, 2, 0, 1, 3, 0, 2]]


def test_icosphere_matches_trimesh_edges():
    ico = trimesh.creation.icosphere(2)
    edge_index = mesh_edge_index(torch.from_numpy(ico.faces), len(ico.vertices))
    unique = ico.edges_unique
    expected = set(map(tuple, unique.tolist())) | set(map(tuple, unique[:, ::-1].tolist()))
    assert _edge_set(edge_index) == expected
    _assert_canonical(edge_index, len(ico.vertices))


def test_degenerate_face_gives_no_self_loop():
    edge_index = mesh_edge_index(torch.tensor([[0, 0, 1]]), 2)
    assert edge_index.tolist() == [[0, 1], [1, 0]]


def test_empty_faces_give_no_edges():
    edge_index = mesh_edge_index(torch.empty(0, 3, dtype=torch.long), 3)
    assert edge_index.shape == (2, 0)


def test_mesh_edge_index_rejects_out_of_range_faces():
    with pytest.raises(ValueError, match="num_verts is 3"):
        mesh_edge_index(torch.tensor([[0, 1, 3]]), 3)
    with pytest.raises(ValueError, match="faces index"):
        mesh_edge_index(torch.tensor([[0, -1, 2]]), 3)


def test_knn_contains_brute_force_neighbours_and_is_symmetric():
    gen = torch.Generator().manual_seed(0)
    verts = torch.rand(200, 3, generator=gen)
    k = 6
    edge_index = knn_edge_index(verts, k=k)
    _assert_canonical(edge_index, 200)
    dist = torch.cdist(verts, verts)
    dist.fill_diagonal_(float("inf"))
    nearest = dist.topk(k, largest=False).indices
    edges = _edge_set(edge_index)
    for i in range(200):
        for j in nearest[i].tolist():
            assert (i, j) in edges
    # The union with reversed edges keeps at least k neighbours per vertex, and no edge that is not
    # a kNN edge from one of its ends.
    degree = torch.bincount(edge_index[0], minlength=200)
    assert int(degree.min()) >= k
    knn_pairs = {(i, j) for i in range(200) for j in nearest[i].tolist()}
    assert edges == knn_pairs | {(j, i) for i, j in knn_pairs}


def test_knn_handles_duplicates_small_clouds_and_k_clipping():
    verts = torch.tensor([[0.0, 0, 0], [0.0, 0, 0], [1.0, 0, 0]])
    edge_index = knn_edge_index(verts, k=8)  # clipped to k = 2: everything joined
    assert _edge_set(edge_index) == {(i, j) for i in range(3) for j in range(3) if i != j}
    one = knn_edge_index(verts, k=1)
    assert (0, 1) in _edge_set(one) and (1, 0) in _edge_set(one)
    _assert_canonical(one, 3)
    assert knn_edge_index(torch.zeros(1, 3), k=4).shape == (2, 0)
    with pytest.raises(ValueError, match="k must be >= 1, got 0"):
        knn_edge_index(verts, k=0)


def test_batch_graphs_offsets_edges_and_builds_batch():
    tet = torch.tensor([[0, 1, 2], [0, 3, 1], [1, 3, 2], [0, 2, 3]])
    tri_edges = mesh_edge_index(torch.tensor([[0, 1, 2]]), 3)
    tet_edges = mesh_edge_index(tet, 4)
    verts, edge_index, batch = batch_graphs([torch.rand(3, 3), torch.rand(4, 3)], [tri_edges, tet_edges])
    assert verts.shape == (7, 3)
    assert batch.tolist() == [0, 0, 0, 1, 1, 1, 1]
    assert edge_index.shape == (2, 6 + 12)
    assert torch.equal(edge_index[:, :6], tri_edges)
    assert torch.equal(edge_index[:, 6:], tet_edges + 3)
    assert bool((batch[edge_index[0]] == batch[edge_index[1]]).all())


def test_batch_graphs_rejects_bad_input():
    edges = mesh_edge_index(torch.tensor([[0, 1, 2]]), 3)
    with pytest.raises(ValueError, match="1 verts and 2 edge_index"):
        batch_graphs([torch.rand(3, 3)], [edges, edges])
    with pytest.raises(ValueError, match="graph 0 has 2 vertices"):
        batch_graphs([torch.rand(2, 3)], [edges])
    with pytest.raises(ValueError, match="at least one graph"):
        batch_graphs([], [])


def test_knn_rejects_non_finite():
    verts = torch.tensor([[0.0, 0, 0], [np.nan, 0, 0], [1.0, 0, 0]])
    with pytest.raises(ValueError, match="non-finite"):
        knn_edge_index(verts, k=1)
