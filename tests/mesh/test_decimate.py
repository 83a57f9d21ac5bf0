"""Tests for ud2e.mesh.decimate: vertex count, manifoldness, the original -> decimated vertex map."""

from pathlib import Path

import fast_simplification
import numpy as np
import pytest
import trimesh

from ud2e.mesh import decimate as decimate_module
from ud2e.mesh.decimate import Decimation, decimate_mesh, is_edge_manifold

# ../shared/data relative to the repository root.
FAUST_REG = Path(__file__).resolve().parents[3] / "shared" / "data" / "faust" / "registrations" / "tr_reg_000.ply"

TETRAHEDRON = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [0, 2, 3]])


def _mean_edge_length(verts, faces):
    return trimesh.Trimesh(verts, faces, process=False).edges_unique_length.mean()


def _assert_valid(result, verts, target):
    assert isinstance(result, Decimation)
    assert result.verts.shape == (target, 3) and result.verts.dtype == np.float64
    assert result.faces.dtype == np.int64 and result.faces.min() >= 0 and result.faces.max() < target
    assert result.vertex_map.shape == (verts.shape[0],) and result.vertex_map.dtype == np.int64
    assert result.vertex_map.min() >= 0 and result.vertex_map.max() < target
    assert np.unique(result.faces).size == target  # no unreferenced decimated vertex
    assert is_edge_manifold(result.faces)
    # Each original vertex lands on a decimated vertex of its neighbourhood.
    distance = np.linalg.norm(verts - result.verts[result.vertex_map], axis=1)
    assert distance.max() < 1.5 * _mean_edge_length(result.verts, result.faces)


def test_icosphere_hits_vertex_count_and_maps_nearby():
    ico = trimesh.creation.icosphere(5)
    result = decimate_mesh(ico.vertices, ico.faces, target_verts=2000)
    _assert_valid(result, ico.vertices, 2000)
    assert result.faces.shape[0] == 2 * 2000 - 4  # closed genus-0 surface


def test_every_decimated_vertex_has_collapsed_originals():
    ico = trimesh.creation.icosphere(4)
    result = decimate_mesh(ico.vertices, ico.faces, target_verts=700)
    assert np.unique(result.vertex_map).size == 700


def test_open_grid_within_one_vertex():
    n = 40
    xs, ys = np.meshgrid(np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64))
    verts = np.stack([xs.ravel(), ys.ravel(), np.sin(xs.ravel() / 4) * np.cos(ys.ravel() / 5)], 1)
    i = np.arange(n - 1)
    col, row = np.meshgrid(i, i)
    a = (row * n + col).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    result = decimate_mesh(verts, faces, target_verts=600)
    assert abs(result.verts.shape[0] - 600) <= 1
    assert is_edge_manifold(result.faces)


def test_identity_at_or_below_target():
    ico = trimesh.creation.icosphere(2)  # 162 vertices
    result = decimate_mesh(ico.vertices, ico.faces, target_verts=162)
    np.testing.assert_array_equal(result.verts, ico.vertices)
    np.testing.assert_array_equal(result.faces, ico.faces)
    np.testing.assert_array_equal(result.vertex_map, np.arange(162))


def test_unreferenced_vertices_map_to_nearest_decimated_vertex():
    ico = trimesh.creation.icosphere(4)
    extra = np.array([[0.0, 0.0, 1.3], [0.9, 0.0, 0.0], [0.0, -2.0, 0.0]])
    verts = np.concatenate([ico.vertices, extra])
    result = decimate_mesh(verts, ico.faces, target_verts=500)
    assert result.verts.shape[0] == 500
    mapped = result.vertex_map[len(ico.vertices) :]
    nearest = np.linalg.norm(extra[:, None] - result.verts[None], axis=2).argmin(1)
    np.testing.assert_array_equal(mapped, nearest)


def test_non_manifold_output_is_retried_with_lower_agg(monkeypatch):
    ico = trimesh.creation.icosphere(4)
    aggs = []
    real_simplify = fast_simplification.simplify

    def recording_simplify(*args, agg, **kwargs):
        aggs.append(agg)
        return real_simplify(*args, agg=agg, **kwargs)

    verdicts = iter([True, False, True])  # input manifold, first output not, second output fine

    monkeypatch.setattr(decimate_module.fast_simplification, "simplify", recording_simplify)
    monkeypatch.setattr(decimate_module, "is_edge_manifold", lambda faces: next(verdicts))
    result = decimate_mesh(ico.vertices, ico.faces, target_verts=800)
    assert aggs == [5.0, 4.0]
    assert result.verts.shape[0] == 800


def test_is_edge_manifold_cases():
    assert is_edge_manifold(TETRAHEDRON)
    assert is_edge_manifold(np.zeros((0, 3), dtype=np.int64))
    flipped = TETRAHEDRON.copy()
    flipped[0] = flipped[0, ::-1]
    assert not is_edge_manifold(flipped)  # shared edges traversed the same way
    fin = np.concatenate([TETRAHEDRON, [[0, 4, 1]]])
    assert not is_edge_manifold(fin)  # edge 0-1 in three faces
    assert not is_edge_manifold(np.array([[0, 0, 1]]))  # degenerate
    assert is_edge_manifold(np.array([[0, 1, 2], [0, 3, 4]]))  # bow-tie vertex is allowed


def test_rejects_bad_input():
    verts = trimesh.creation.icosphere(1).vertices
    with pytest.raises(ValueError, match="faces index vertices"):
        decimate_mesh(verts, np.array([[0, 1, 99]]), target_verts=10)
    with pytest.raises(ValueError, match="target_verts must be an int >= 4, got 3"):
        decimate_mesh(verts, TETRAHEDRON, target_verts=3)
    with pytest.raises(ValueError, match="point cloud"):
        decimate_mesh(verts, np.zeros((0, 3), dtype=np.int64), target_verts=10)
    with pytest.raises(ValueError, match="non-finite"):
        decimate_mesh(np.full((5, 3), np.nan), TETRAHEDRON, target_verts=4)


@pytest.mark.faust
@pytest.mark.skipif(not FAUST_REG.exists(), reason="FAUST registrations not present")
def test_faust_registration_to_2757():
    mesh = trimesh.load(FAUST_REG, process=False)
    verts = np.asarray(mesh.vertices)
    assert verts.shape[0] == 6890
    result = decimate_mesh(verts, np.asarray(mesh.faces), target_verts=2757)
    assert result.verts.shape[0] == 2757 and result.faces.shape[0] == 5510
    assert is_edge_manifold(result.faces)
    distance = np.linalg.norm(verts - result.verts[result.vertex_map], axis=1)
    assert distance.max() < 5 * _mean_edge_length(result.verts, result.faces)
