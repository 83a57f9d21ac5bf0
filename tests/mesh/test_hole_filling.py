"""ud2e.mesh.hole_filling: boundary loops traced, holes capped, pieces cut apart bridged, and the Laplace-Beltrami
spectrum of the closed copy against the whole shape's (a unit-area sphere: eigenvalues l (l + 1) 4 pi)."""

import numpy as np
import pytest
import trimesh

from ud2e.mesh.checks import component_labels
from ud2e.mesh.hole_filling import MAX_LOOPS, boundary_loops, fill_holes
from ud2e.mesh.spectral import laplace_beltrami_basis

SPHERE_FIRST = 2 * 4 * np.pi  # l = 1 (three times) on a sphere of unit area: radius^2 = 1 / (4 pi)


def _sphere():
    mesh = trimesh.creation.icosphere(subdivisions=4)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _without(verts, faces, keep_face):
    """The faces kept, vertices not renumbered (unused ones stay)."""
    centroids = verts[faces].mean(axis=1)
    return faces[keep_face(centroids)]


def _boundary_edge_count(faces):
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int((counts == 1).sum())


def _pieces(faces, num_verts):
    return len(np.unique(component_labels(faces, num_verts)[0]))


def test_a_closed_mesh_is_returned_as_it_is():
    verts, faces = _sphere()
    filled = fill_holes(verts, faces)
    assert boundary_loops(faces) == [] and filled.loops == [] and filled.bridged == []
    np.testing.assert_array_equal(filled.faces, faces)
    np.testing.assert_array_equal(filled.verts, verts)


def test_a_cap_removed_is_one_loop_closed_by_one_new_vertex():
    verts, faces = _sphere()
    holed = _without(verts, faces, lambda c: c[:, 2] < 0.8)
    loops = boundary_loops(holed)
    assert len(loops) == 1
    rim = np.unique(np.concatenate([holed[:, [0, 1]], holed[:, [1, 2]], holed[:, [2, 0]]]).ravel())
    assert set(loops[0]) <= set(rim) and len(loops[0]) == _boundary_edge_count(holed)
    filled = fill_holes(verts, holed)
    assert len(filled.verts) == len(verts) + 1 and filled.bridged == []
    np.testing.assert_array_equal(filled.verts[:len(verts)], verts)  # no vertex moved or renumbered
    np.testing.assert_array_equal(filled.faces[:len(holed)], holed)
    assert _boundary_edge_count(filled.faces) == 0
    np.testing.assert_allclose(filled.verts[-1], verts[loops[0]].mean(axis=0))


def test_a_band_cut_out_leaves_two_pieces_that_are_bridged_into_one_closed_surface():
    verts, faces = _sphere()
    banded = _without(verts, faces, lambda c: np.abs(c[:, 2]) > 0.15)
    assert _pieces(banded, len(verts)) == 2 and len(boundary_loops(banded)) == 2
    filled = fill_holes(verts, banded)
    assert filled.bridged == [(0, 1)] and len(filled.verts) == len(verts)  # a bridge adds no vertex
    assert _pieces(filled.faces, len(filled.verts)) == 1 and _boundary_edge_count(filled.faces) == 0
    bridge = filled.faces[len(banded):]
    assert len(bridge) == sum(len(loop) for loop in filled.loops)  # one triangle per rim edge
    centroids = filled.verts[bridge].mean(axis=1)
    assert np.abs(centroids[:, 2]).max() < 0.2  # the band lies where the cut was, across it


def test_pieces_far_apart_are_not_bridged():
    verts, faces = _sphere()
    far = verts + np.array([10.0, 0.0, 0.0])
    both_v = np.concatenate([verts, far])
    cap = _without(verts, faces, lambda c: c[:, 0] < 0.8)
    both_f = np.concatenate([cap, cap + len(verts)])
    filled = fill_holes(both_v, both_f)
    assert filled.bridged == [] and len(filled.verts) == len(both_v) + 2
    assert _pieces(filled.faces, len(filled.verts)) == 2


def test_a_soup_of_loose_triangles_is_left_as_it_is():
    count = MAX_LOOPS + 1
    verts = np.random.default_rng(0).normal(size=(3 * count, 3))
    faces = np.arange(3 * count).reshape(count, 3)
    filled = fill_holes(verts, faces)
    assert len(filled.loops) == count and filled.bridged == []
    np.testing.assert_array_equal(filled.faces, faces)


@pytest.mark.parametrize("cut", ["cap", "band"])
def test_the_closed_copy_has_the_whole_spectrum(cut):
    """The first non-zero eigenvalues of the filled copy within 10% of the whole sphere's; the holed mesh's
    (its largest piece, as the bases take it) further off."""
    verts, faces = _sphere()
    keep = (lambda c: c[:, 2] < 0.7) if cut == "cap" else (lambda c: np.abs(c[:, 2]) > 0.12)
    holed = _without(verts, faces, keep)
    filled = fill_holes(verts, holed)
    whole = laplace_beltrami_basis(verts, faces, 5).evals[1:4]
    closed = laplace_beltrami_basis(filled.verts, filled.faces, 5).evals[1:4]
    broken = laplace_beltrami_basis(verts, holed, 5).evals[1:4]
    np.testing.assert_allclose(whole, SPHERE_FIRST, rtol=0.02)
    np.testing.assert_allclose(closed, whole, rtol=0.10)
    assert np.abs(broken / whole - 1).max() > 0.2
