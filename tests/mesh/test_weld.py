"""Tests for ud2e.mesh.weld and STL in ud2e.mesh.io: soups are welded in the documented order, PLY/OBJ/OFF never."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from ud2e.mesh.io import load_mesh, load_mesh_with_notes, save_mesh
from ud2e.mesh.weld import is_triangle_soup, merge_duplicate_vertices

FAUST_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


@pytest.fixture
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _first_appearance(faces: np.ndarray) -> np.ndarray:
    """Naive reference: the vertices in the order a reader meets them, corner after corner."""
    seen, order = set(), []
    for v in faces.ravel():
        if v not in seen:
            seen.add(v)
            order.append(v)
    return np.array(order)


def test_a_soup_welds_back_into_the_indexed_mesh_in_order_of_first_appearance(sphere):
    verts, faces = sphere
    soup_verts, soup_faces = verts[faces].reshape(-1, 3), np.arange(faces.size).reshape(-1, 3)
    assert is_triangle_soup(soup_faces, len(soup_verts)) and not is_triangle_soup(faces, len(verts))
    welded = merge_duplicate_vertices(soup_verts, soup_faces)
    order = _first_appearance(faces)
    np.testing.assert_array_equal(welded.verts, verts[order])
    np.testing.assert_array_equal(welded.verts[welded.faces], verts[faces])  # same triangles, same winding
    np.testing.assert_array_equal(welded.verts[welded.index], soup_verts)
    assert welded.faces.shape == faces.shape


def test_negative_zero_welds_and_nearly_equal_corners_stay_apart():
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [-0.0, 0, 0], [1, 0, 0], [0, 0, 1 + 1e-12]])
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    welded = merge_duplicate_vertices(verts, faces)
    np.testing.assert_array_equal(welded.index, [0, 1, 2, 0, 1, 3])


def test_unused_vertices_come_last_in_input_order():
    verts = np.array([[5.0, 5, 5], [0, 0, 0], [1, 0, 0], [0, 1, 0], [6, 6, 6]])
    welded = merge_duplicate_vertices(verts, np.array([[1, 2, 3]]))
    np.testing.assert_array_equal(welded.verts, verts[[1, 2, 3, 0, 4]])


@pytest.mark.parametrize("writer", ["trimesh", "ud2e"])
def test_stl_is_welded_on_load_and_round_trips(sphere, tmp_path, writer):
    verts, faces = sphere
    path = tmp_path / "sphere.stl"
    if writer == "trimesh":
        trimesh.Trimesh(verts, faces, process=False).export(path)
    else:
        save_mesh(path, verts, faces)
    mesh, notes = load_mesh_with_notes(path)
    order = _first_appearance(faces)
    np.testing.assert_allclose(mesh.verts, verts[order], atol=1e-6)  # float32 in the file
    assert len(mesh.faces) == len(faces) and len(notes) == 1 and "order of first appearance" in notes[0]
    assert len(load_mesh(path, merge="never").verts) == faces.size


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".off"])
def test_indexed_formats_keep_a_soup_exactly_unless_asked(sphere, tmp_path, suffix):
    verts, faces = sphere
    soup_verts, soup_faces = verts[faces].reshape(-1, 3), np.arange(faces.size).reshape(-1, 3)
    save_mesh(tmp_path / f"soup{suffix}", soup_verts, soup_faces)
    mesh, notes = load_mesh_with_notes(tmp_path / f"soup{suffix}")
    np.testing.assert_array_equal(mesh.verts, soup_verts) if suffix == ".ply" else None
    assert len(mesh.verts) == faces.size and notes == ()
    assert len(load_mesh(tmp_path / f"soup{suffix}", merge="always").verts) == len(verts)


def test_stl_refuses_a_point_cloud_and_a_bad_merge_choice(tmp_path, sphere):
    with pytest.raises(ValueError, match="STL stores triangles"):
        save_mesh(tmp_path / "points.stl", sphere[0], np.zeros((0, 3), dtype=np.int64))
    save_mesh(tmp_path / "s.ply", *sphere)
    with pytest.raises(ValueError, match="merge must be one of"):
        load_mesh(tmp_path / "s.ply", merge="sometimes")


@pytest.mark.faust
@pytest.mark.skipif(not (FAUST_DATA / "faust").is_dir(), reason="FAUST data (../shared/data) absent")
def test_a_faust_registration_as_stl_welds_back_to_its_6890_vertices(tmp_path):
    registrations = sorted((FAUST_DATA / "faust").rglob("tr_reg_000.ply"))
    if not registrations:
        pytest.skip("no tr_reg_000.ply under ../shared/data/faust")
    body = load_mesh(registrations[0])
    save_mesh(tmp_path / "body.stl", body.verts, body.faces)
    assert len(load_mesh(tmp_path / "body.stl").verts) == len(np.unique(body.faces))
