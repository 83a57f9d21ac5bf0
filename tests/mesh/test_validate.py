"""Tests for ud2e.mesh.validate: each error names where it is, each fix is counted, vertices never move."""

import dataclasses

import numpy as np
import pytest
import torch
import trimesh

from ud2e.mesh.validate import MeshReport, validate_mesh


@pytest.fixture
def sphere() -> tuple[np.ndarray, np.ndarray]:
    ico = trimesh.creation.icosphere(subdivisions=1)
    return np.asarray(ico.vertices), np.asarray(ico.faces)


def _tetrahedron(offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    verts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) + offset
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return verts, faces


def _naive_clean(verts: np.ndarray, polygons: list[list[int]]) -> tuple[list[tuple[int, int, int]], int, int]:
    """Slow reference: fan, drop repeated-index / zero-area triangles, then later copies of a vertex set.

    Returns the kept triangles, the number of degenerate ones and the number of duplicates.
    """
    kept, seen, degenerate, duplicate = [], set(), 0, 0
    for polygon in polygons:
        for i in range(1, len(polygon) - 1):
            a, b, c = polygon[0], polygon[i], polygon[i + 1]
            e1, e2, e3 = verts[b] - verts[a], verts[c] - verts[a], verts[c] - verts[b]
            longest = max(e1 @ e1, e2 @ e2, e3 @ e3)
            if len({a, b, c}) < 3 or np.linalg.norm(np.cross(e1, e2)) <= 1e-8 * longest:
                degenerate += 1
            elif frozenset((a, b, c)) in seen:
                duplicate += 1
            else:
                seen.add(frozenset((a, b, c)))
                kept.append((a, b, c))
    return kept, degenerate, duplicate


# ------------------------------------------------------------------------------------------ clean input


def test_clean_mesh_passes_unchanged(sphere):
    verts, faces = sphere
    mesh, report = validate_mesh(verts, faces, name="ico")
    np.testing.assert_array_equal(mesh.verts, verts)
    np.testing.assert_array_equal(mesh.faces, faces)
    assert mesh.verts is not verts and not np.shares_memory(mesh.verts, verts)
    assert report == MeshReport(
        num_verts=42,
        num_faces=80,
        num_components=1,
        triangulated_polygons=0,
        removed_degenerate_faces=0,
        removed_duplicate_faces=0,
        unreferenced_verts=0,
        is_point_cloud=False,
        warnings=(),
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        report.num_faces = 1  # type: ignore[misc]


def test_accepts_lists_tensors_and_whole_float_indices(sphere):
    verts, faces = sphere
    for v, f in [
        (verts.tolist(), faces.tolist()),
        (torch.from_numpy(verts).float(), torch.from_numpy(faces)),
        (verts, faces.astype(np.float64)),
        (verts, faces.astype(np.uint16)),
    ]:
        mesh, report = validate_mesh(v, f)
        np.testing.assert_allclose(mesh.verts, verts, rtol=1e-6)
        np.testing.assert_array_equal(mesh.faces, faces)
        assert mesh.verts.dtype == np.float64 and mesh.faces.dtype == np.int64
        assert report.warnings == ()


# ----------------------------------------------------------------------------------------------- errors


def test_empty_mesh_is_refused():
    with pytest.raises(ValueError, match="bob: mesh is empty"):
        validate_mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), name="bob")
    with pytest.raises(ValueError, match="mesh is empty"):
        validate_mesh([], None)


@pytest.mark.parametrize("bad", [np.zeros((4, 2)), np.zeros((4, 3, 1)), np.zeros(3), np.zeros((4, 0))])
def test_verts_must_be_v_by_3(bad):
    with pytest.raises(ValueError, match=r"verts must be \(V, 3\), got shape"):
        validate_mesh(bad, None)


def test_ragged_or_non_numeric_verts_are_refused():
    with pytest.raises(ValueError, match=r"verts must be a \(V, 3\) array of numbers, got list"):
        validate_mesh([[0, 0, 0], [1, 0]], None)
    with pytest.raises(ValueError, match="array of numbers"):
        validate_mesh([["a", "b", "c"]], None)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_vertex_is_named(sphere, value):
    verts, faces = sphere
    verts = verts.copy()
    verts[17, 2] = value
    verts[30, 0] = value
    with pytest.raises(ValueError, match=r"ico: 2 vertices have non-finite coordinates, first vertex 17 = \["):
        validate_mesh(verts, faces, name="ico")


def test_out_of_range_index_names_face_and_value(sphere):
    verts, faces = sphere
    faces = faces.copy()
    faces[5, 1] = 42
    with pytest.raises(ValueError, match=r"face 5 \[.*42.*\] has vertex index 42, but there are only 42 vertices"):
        validate_mesh(verts, faces)


def test_negative_index_names_face_and_value(sphere):
    verts, faces = sphere
    polygons = faces.tolist()[:3] + [[0, 1, 2, -1]]
    with pytest.raises(ValueError, match=r"face 3 \[0, 1, 2, -1\] has negative vertex index -1"):
        validate_mesh(verts, polygons)


def test_faces_with_fewer_than_3_indices_are_refused(sphere):
    verts, faces = sphere
    with pytest.raises(ValueError, match=r"face 2 has 2: \[4, 5\]"):
        validate_mesh(verts, [[0, 1, 2], [1, 2, 3], [4, 5]])
    with pytest.raises(ValueError, match=r"at least 3 indices, got faces of shape \(80, 2\)"):
        validate_mesh(verts, faces[:, :2])
    with pytest.raises(ValueError, match=r"face 0 has 1"):
        validate_mesh(verts, [0, 1, 2])  # a flat list is three one-index faces
    with pytest.raises(ValueError, match=r"faces must be \(F, k\).*got shape \(3,\)"):
        validate_mesh(verts, np.array([0, 1, 2]))


def test_non_integer_indices_are_refused(sphere):
    verts, faces = sphere
    with pytest.raises(ValueError, match="integer vertex indices, got dtype float64"):
        validate_mesh(verts, faces + 0.5)
    with pytest.raises(ValueError, match="integer vertex indices, got dtype bool"):
        validate_mesh(verts, np.ones((2, 3), dtype=bool))


def test_all_faces_degenerate_is_an_error():
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])  # all on one line
    with pytest.raises(ValueError, match=r"line: all 3 triangles are degenerate"):
        validate_mesh(verts, [[0, 1, 2], [1, 2, 3], [0, 0, 3]], name="line")


# ------------------------------------------------------------------------------------------------ fixes


def test_quad_array_is_fan_triangulated():
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]])
    mesh, report = validate_mesh(verts, np.array([[0, 1, 2, 3], [1, 4, 5, 2]]), name="quads")
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]])
    assert report.triangulated_polygons == 2 and report.num_faces == 4
    assert report.warnings == ("quads: triangulated 2 faces with more than 3 vertices (fan)",)


def test_mixed_polygons_keep_input_order():
    angles = np.linspace(0, 2 * np.pi, 7)[:-1]
    verts = np.stack([np.cos(angles), np.sin(angles), np.zeros(6)], axis=1)  # a convex hexagon
    polygons = [[0, 1, 2], [0, 2, 3, 4], (4, 5, 0), np.array([5, 0, 1, 2, 3])]
    mesh, report = validate_mesh(verts, polygons)
    expected = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [4, 5, 0], [5, 0, 1], [5, 1, 2], [5, 2, 3]]
    np.testing.assert_array_equal(mesh.faces, expected)
    assert report.triangulated_polygons == 2


def test_degenerate_faces_are_dropped_and_counted(sphere):
    verts, faces = sphere
    verts = np.concatenate([verts, [[5.0, 5, 5], [6, 6, 6], [7, 7, 7], [5, 5, 5]]])  # 42..45
    extra = [[0, 0, 1], [3, 4, 3], [42, 43, 44], [42, 45, 43], [45, 42, 42]]
    # repeated index x3 ; collinear distinct ; 42 and 45 coincide (distinct indices, zero area)
    mesh, report = validate_mesh(verts, np.concatenate([faces[:10], extra, faces[10:]]), name="s")
    np.testing.assert_array_equal(mesh.faces, faces)
    assert report.removed_degenerate_faces == 5
    assert "s: dropped 5 degenerate faces (repeated vertex or zero area)" in report.warnings
    assert report.unreferenced_verts == 4 and report.num_verts == 46


def test_tiny_but_well_shaped_triangles_are_kept():
    verts = np.array([[0.0, 0, 0], [1e-9, 0, 0], [0, 1e-9, 0]]) + 1e3
    mesh, report = validate_mesh(verts, [[0, 1, 2]])
    assert report.num_faces == 1 and report.removed_degenerate_faces == 0


def test_duplicate_faces_are_dropped_whatever_their_winding(sphere):
    verts, faces = sphere
    dups = np.stack([faces[3], faces[3][::-1], np.roll(faces[7], 1), faces[3]])
    mesh, report = validate_mesh(verts, np.concatenate([faces, dups]))
    np.testing.assert_array_equal(mesh.faces, faces)  # first occurrences kept, order unchanged
    assert report.removed_duplicate_faces == 4
    assert report.warnings == ("mesh: dropped 4 duplicate faces (same vertices as an earlier face)",)


def test_agrees_with_the_naive_reference():
    rng = np.random.default_rng(3)
    verts = rng.normal(size=(30, 3))
    verts[25] = verts[3]  # a coincident pair
    verts[26] = (verts[0] + verts[1]) / 2  # a collinear triple 0, 26, 1
    polygons = [list(rng.choice(30, size=rng.integers(3, 7), replace=False)) for _ in range(60)]
    polygons += [[3, 25, 8], [0, 26, 1], [5, 5, 9], [9, 8, 7, 6], [6, 7, 8, 9]]
    polygons += [list(reversed(p)) for p in polygons[:10]]
    mesh, report = validate_mesh(verts, polygons)
    expected, num_degenerate, num_duplicate = _naive_clean(verts, [[int(i) for i in p] for p in polygons])
    np.testing.assert_array_equal(mesh.faces, np.array(expected))
    assert (report.removed_degenerate_faces, report.removed_duplicate_faces) == (num_degenerate, num_duplicate)
    assert num_degenerate >= 3 and num_duplicate >= 1  # the case exercises both fixes
    used = {i for face in expected for i in face}
    assert report.unreferenced_verts == 30 - len(used)


def test_unreferenced_vertices_are_kept_in_place(sphere):
    verts, faces = sphere
    verts = np.concatenate([[[9.0, 9, 9]], verts, [[8.0, 8, 8]]])
    mesh, report = validate_mesh(verts, faces + 1)
    np.testing.assert_array_equal(mesh.verts, verts)
    np.testing.assert_array_equal(mesh.faces, faces + 1)
    assert report.unreferenced_verts == 2 and report.num_verts == 44
    assert report.num_components == 1  # stray vertices are reported as unreferenced, not as components
    assert any("2 vertices are used by no face" in line for line in report.warnings)


def test_two_components_are_reported():
    v1, f1 = _tetrahedron()
    v2, f2 = _tetrahedron(offset=5.0)
    mesh, report = validate_mesh(np.concatenate([v1, v2]), np.concatenate([f1, f2 + 4]), name="pair")
    assert report.num_components == 2
    assert report.warnings == ("pair: 2 connected components",)
    assert mesh.faces.shape == (8, 3)


@pytest.mark.parametrize("faces", [None, [], np.zeros((0, 3), dtype=np.int64), torch.zeros(0, 3, dtype=torch.long)])
def test_point_cloud_is_allowed_and_flagged(faces):
    points = np.random.default_rng(4).normal(size=(12, 3))
    mesh, report = validate_mesh(points, faces, name="scan")
    assert mesh.is_point_cloud and report.is_point_cloud
    assert mesh.faces.shape == (0, 3) and mesh.faces.dtype == np.int64
    np.testing.assert_array_equal(mesh.verts, points)
    assert report.num_verts == 12 and report.num_faces == 0
    assert len(report.warnings) == 1 and "kNN graph" in report.warnings[0]
    assert report.warnings[0].startswith("scan: ")
