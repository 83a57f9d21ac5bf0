"""Tests for ud2e.mesh.hierarchy: level sizes, pooled positions, contracted edges, trace, batches."""

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from jaxtyping import TypeCheckError

from ud2e.mesh.decimate import decimate_mesh
from ud2e.mesh.graph import batch_graphs, mesh_edge_index
from ud2e.mesh.hierarchy import HierarchyLevel, MeshHierarchy, build_hierarchy

# ../shared/data relative to the repository root.
FAUST_REG = Path(__file__).resolve().parents[3] / "shared" / "data" / "faust" / "registrations" / "tr_reg_000.ply"


def _icosphere(subdivisions=3, dtype=torch.float64):
    ico = trimesh.creation.icosphere(subdivisions)
    verts = torch.tensor(ico.vertices, dtype=dtype)
    return verts, mesh_edge_index(torch.from_numpy(ico.faces), len(ico.vertices))


def _grid(n=12):
    xs, ys = np.meshgrid(np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64))
    verts = torch.tensor(np.stack([xs.ravel(), ys.ravel(), np.sin(xs.ravel())], 1))
    i = np.arange(n - 1)
    col, row = np.meshgrid(i, i)
    a = (row * n + col).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    return verts, mesh_edge_index(torch.from_numpy(faces), n * n)


def _trace_to(hierarchy, level):
    node = torch.arange(hierarchy.levels[0].verts.shape[0])
    for cluster in hierarchy.clusters[:level]:
        node = cluster[node]
    return node


def _naive_contraction(level, cluster):
    """Loop over the finer edges: {(c_i, c_j): summed weight} for c_i != c_j."""
    weights = {}
    for (i, j), w in zip(level.edge_index.t().tolist(), level.edge_weight.tolist()):
        ci, cj = int(cluster[i]), int(cluster[j])
        if ci != cj:
            weights[ci, cj] = weights.get((ci, cj), 0.0) + w
    return weights


@pytest.fixture
def hierarchy():
    verts, edge_index = _icosphere(3)
    return build_hierarchy(verts, edge_index, generator=torch.Generator().manual_seed(0))


def test_level_sizes_halve_and_types(hierarchy):
    assert isinstance(hierarchy, MeshHierarchy) and all(isinstance(lv, HierarchyLevel) for lv in hierarchy.levels)
    assert len(hierarchy.levels) == 4 and len(hierarchy.clusters) == 3
    sizes = [lv.verts.shape[0] for lv in hierarchy.levels]
    assert sizes[0] == 642
    for fine, coarse in zip(sizes, sizes[1:]):
        assert 0.5 * fine <= coarse <= 0.62 * fine
    for lv, cluster in zip(hierarchy.levels, hierarchy.clusters):
        assert cluster.shape == (lv.verts.shape[0],) and cluster.dtype == torch.long
    assert hierarchy.graph is hierarchy.levels[-1]
    assert hierarchy.num_graphs == 1
    assert hierarchy.levels[0].edge_weight.tolist() == [1.0] * hierarchy.levels[0].edge_index.shape[1]


def test_coarse_vertex_is_centroid_of_traced_leaves(hierarchy):
    leaves = hierarchy.levels[0].verts
    for level in range(1, len(hierarchy.levels)):
        node = _trace_to(hierarchy, level)
        lv = hierarchy.levels[level]
        count = torch.bincount(node, minlength=lv.verts.shape[0])
        centroid = torch.zeros_like(lv.verts).index_add_(0, node, leaves) / count[:, None]
        assert torch.equal(lv.count, count)
        torch.testing.assert_close(lv.verts, centroid, rtol=0, atol=1e-12)


def test_coarse_edges_are_exactly_the_contracted_edges(hierarchy):
    for fine, coarse, cluster in zip(hierarchy.levels, hierarchy.levels[1:], hierarchy.clusters):
        expected = _naive_contraction(fine, cluster)
        got = dict(zip(map(tuple, coarse.edge_index.t().tolist()), coarse.edge_weight.tolist()))
        assert got == expected
        src, dst = coarse.edge_index
        key = src * coarse.verts.shape[0] + dst
        assert bool((key[1:] > key[:-1]).all()), "edges not sorted by source or not unique"
    # Summed weights count level-0 edges: the coarsest weights add up to the level-0 edges cut by it.
    node = hierarchy.trace()
    src, dst = hierarchy.levels[0].edge_index
    assert float(hierarchy.graph.edge_weight.sum()) == float((node[src] != node[dst]).sum())


def test_trace_composes_cluster_maps(hierarchy):
    node = hierarchy.trace()
    expected = [
        int(hierarchy.clusters[2][hierarchy.clusters[1][hierarchy.clusters[0][v]]])
        for v in range(hierarchy.levels[0].verts.shape[0])
    ]
    assert node.tolist() == expected
    assert set(node.tolist()) == set(range(hierarchy.graph.verts.shape[0]))  # every node has leaves
    single = build_hierarchy(hierarchy.levels[0].verts, hierarchy.levels[0].edge_index, levels=1)
    assert single.clusters == () and torch.equal(single.trace(), torch.arange(642))


def test_batch_of_two_meshes_stays_separate():
    ico_verts, ico_edges = _icosphere(2)
    grid_verts, grid_edges = _grid(12)
    verts, edge_index, batch = batch_graphs([ico_verts, grid_verts], [ico_edges, grid_edges])
    hierarchy = build_hierarchy(verts, edge_index, batch=batch, generator=torch.Generator().manual_seed(1))
    assert hierarchy.num_graphs == 2
    for fine, coarse, cluster in zip(hierarchy.levels, hierarchy.levels[1:], hierarchy.clusters):
        assert torch.equal(coarse.batch[cluster], fine.batch)
        assert bool((coarse.batch[1:] >= coarse.batch[:-1]).all())
        src, dst = coarse.edge_index
        assert bool((coarse.batch[src] == coarse.batch[dst]).all())
    node = hierarchy.trace()
    assert torch.equal(hierarchy.graph.batch[node], batch)
    counts = torch.zeros(2, dtype=torch.long).index_add_(0, hierarchy.graph.batch, hierarchy.graph.count)
    assert counts.tolist() == [ico_verts.shape[0], grid_verts.shape[0]]


def test_seeded_determinism_and_variation_no_grad_and_dtype():
    verts, edge_index = _icosphere(3, dtype=torch.float32)
    verts.requires_grad_(True)
    first = build_hierarchy(verts, edge_index, generator=torch.Generator().manual_seed(5))
    again = build_hierarchy(verts, edge_index, generator=torch.Generator().manual_seed(5))
    other = build_hierarchy(verts, edge_index, generator=torch.Generator().manual_seed(6))
    assert all(torch.equal(a, b) for a, b in zip(first.clusters, again.clusters))
    assert not torch.equal(first.clusters[0], other.clusters[0])
    assert all(not lv.verts.requires_grad and lv.verts.dtype == torch.float32 for lv in first.levels)


@pytest.mark.faust
@pytest.mark.skipif(not FAUST_REG.exists(), reason="FAUST registrations not present")
def test_decimated_faust_level_sizes_near_the_paper():
    mesh = trimesh.load(FAUST_REG, process=False)
    decimated = decimate_mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), 2757)
    verts = torch.tensor(decimated.verts, dtype=torch.float32)
    edge_index = mesh_edge_index(torch.from_numpy(decimated.faces), verts.shape[0])
    hierarchy = build_hierarchy(verts, edge_index, generator=torch.Generator().manual_seed(0))
    sizes = [lv.verts.shape[0] for lv in hierarchy.levels]
    # The paper reports about 1480, 800 and 430 vertices for a 2757-vertex body.
    assert sizes[0] == 2757
    for got, paper in zip(sizes[1:], (1480, 800, 430)):
        assert abs(got - paper) <= 0.08 * paper


def test_rejects_bad_input():
    verts, edge_index = _icosphere(1)
    with pytest.raises(ValueError, match="levels must be >= 1, got 0"):
        build_hierarchy(verts, edge_index, levels=0)
    # The shape annotation catches a wrong-length batch first when jaxtyping checks are on.
    with pytest.raises((ValueError, TypeCheckError), match="batch"):
        build_hierarchy(verts, edge_index, batch=torch.zeros(3, dtype=torch.long))
    unsorted = torch.zeros(verts.shape[0], dtype=torch.long)
    unsorted[0] = 1
    with pytest.raises(ValueError, match="sorted"):
        build_hierarchy(verts, edge_index, batch=unsorted)
    with pytest.raises(ValueError, match="vertices"):
        build_hierarchy(verts[:5], edge_index)
