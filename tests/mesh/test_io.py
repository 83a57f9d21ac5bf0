"""Tests for ud2e.mesh.io: vertex order survives every format, polygons become triangles, bad files are refused."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

import ud2e.mesh.io as mesh_io
from ud2e.mesh.io import Mesh, load_mesh, save_mesh

FORMATS = ("ply", "obj", "off")
FAUST_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


@pytest.fixture
def shuffled_sphere() -> tuple[np.ndarray, np.ndarray]:
    """An icosphere whose vertices are randomly permuted, so that any reordering on load shows."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    perm = np.random.default_rng(0).permutation(len(sphere.vertices))
    inverse = np.argsort(perm)  # new index of each old vertex
    verts = np.asarray(sphere.vertices)[perm] * 1.7 + np.array([0.3, -2.0, 5.0])
    faces = inverse[np.asarray(sphere.faces)]
    return verts, faces


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ------------------------------------------------------------------------------------------ round trips


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_round_trip_keeps_vertex_order(tmp_path, shuffled_sphere, fmt, dtype):
    verts, faces = shuffled_sphere
    verts = verts.astype(dtype)
    path = tmp_path / f"sphere.{fmt}"
    save_mesh(path, verts, faces)
    mesh = load_mesh(path)
    assert mesh.verts.dtype == np.float64 and mesh.faces.dtype == np.int64
    assert mesh.verts.shape == verts.shape
    np.testing.assert_array_equal(mesh.faces, faces)
    if fmt == "ply":
        np.testing.assert_array_equal(mesh.verts, verts.astype(np.float64))  # bit-exact as written
    else:
        np.testing.assert_allclose(mesh.verts, verts, rtol=1e-6, atol=1e-12)


def test_ply_stores_the_float_type_it_is_given(tmp_path, shuffled_sphere):
    verts, faces = shuffled_sphere
    save_mesh(tmp_path / "f32.ply", verts.astype(np.float32), faces)
    save_mesh(tmp_path / "f64.ply", verts, faces)
    assert b"property float x" in (tmp_path / "f32.ply").read_bytes()[:400]
    assert b"property double x" in (tmp_path / "f64.ply").read_bytes()[:400]


@pytest.mark.parametrize("fmt", FORMATS)
def test_unreferenced_vertices_survive_a_round_trip(tmp_path, shuffled_sphere, fmt):
    verts, faces = shuffled_sphere
    verts = np.concatenate([[[9.0, 9.0, 9.0]], verts, [[-9.0, 0.0, 0.0]]])
    faces = faces + 1
    save_mesh(tmp_path / f"extra.{fmt}", verts, faces)
    mesh = load_mesh(tmp_path / f"extra.{fmt}")
    np.testing.assert_allclose(mesh.verts, verts, rtol=1e-6)
    np.testing.assert_array_equal(mesh.faces, faces)


@pytest.mark.parametrize("fmt", FORMATS)
def test_point_cloud_round_trip(tmp_path, fmt):
    points = np.random.default_rng(1).normal(size=(20, 3))
    save_mesh(tmp_path / f"cloud.{fmt}", points, np.zeros((0, 3), dtype=np.int64))
    mesh = load_mesh(tmp_path / f"cloud.{fmt}")
    assert mesh.is_point_cloud and mesh.faces.shape == (0, 3)
    np.testing.assert_allclose(mesh.verts, points, rtol=1e-6)


@pytest.mark.parametrize("fmt", FORMATS)
def test_vertex_colors_are_written(tmp_path, shuffled_sphere, fmt):
    verts, faces = shuffled_sphere
    colors = np.random.default_rng(2).integers(0, 256, size=(len(verts), 3)).astype(np.uint8)
    save_mesh(tmp_path / f"colored.{fmt}", verts, faces, vertex_colors=colors)
    mesh = load_mesh(tmp_path / f"colored.{fmt}")
    np.testing.assert_allclose(mesh.verts, verts, rtol=1e-6)
    if fmt != "off":  # trimesh ignores COFF colours; PLY and OBJ ones it reads back
        read = trimesh.load(tmp_path / f"colored.{fmt}", process=False).visual.vertex_colors[:, :3]
        np.testing.assert_array_equal(read, colors)


def test_float_colors_become_bytes(tmp_path, shuffled_sphere):
    verts, faces = shuffled_sphere
    colors = np.tile([[1.0, 0.5, 0.0, 1.0]], (len(verts), 1))
    save_mesh(tmp_path / "c.ply", verts, faces, vertex_colors=colors)
    read = trimesh.load(tmp_path / "c.ply", process=False).visual.vertex_colors
    np.testing.assert_array_equal(read[0], [255, 128, 0, 255])


# ------------------------------------------------------------------------------- polygons and OBJ corners


QUADS_OBJ = """# two quads sharing an edge, one with texture and normal references
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 2 0 0
v 2 1 0
vt 0 0
vn 0 0 1
f 1 2 3 4
f 2/1/1 5/1/1 6/1/1 3/1/1
"""

QUADS_OFF = """OFF
# two quads sharing an edge
6 2 0
0 0 0
1 0 0
1 1 0
0 1 0
2 0 0
2 1 0
4 0 1 2 3
4 1 4 5 2
"""

QUAD_TRIANGLES = {(0, 1, 2), (0, 2, 3), (1, 4, 5), (1, 5, 2)}


def _triangle_set(faces: np.ndarray) -> set[tuple[int, ...]]:
    """Triangles up to rotation of their corners (winding kept)."""
    return {tuple(np.roll(face, -int(np.argmin(face)))) for face in faces.tolist()}


@pytest.mark.parametrize(("name", "text"), [("quads.obj", QUADS_OBJ), ("quads.off", QUADS_OFF)])
def test_quads_load_as_two_triangles_each(tmp_path, name, text):
    mesh = load_mesh(_write(tmp_path / name, text))
    assert mesh.verts.shape == (6, 3)
    assert mesh.faces.shape == (4, 3)
    assert _triangle_set(mesh.faces) == _triangle_set(np.array(sorted(QUAD_TRIANGLES)))


def test_quad_ply_loads_as_two_triangles(tmp_path):
    header = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
    header += "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    mesh = load_mesh(_write(tmp_path / "quad.ply", header + "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n"))
    assert mesh.faces.shape == (2, 3)
    assert _triangle_set(mesh.faces) == {(0, 1, 2), (0, 2, 3)}


def test_obj_textured_file_keeps_every_vertex(tmp_path):
    # trimesh drops vertex 5 (unused) here, or without maintain_order splits vertex 1 (two texture coordinates).
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 5 5 5\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt .5 .5\n"
    text += "f 1/1 2/2 3/3\nf 1/5 3/3 4/4\n"
    mesh = load_mesh(_write(tmp_path / "textured.obj", text))
    np.testing.assert_array_equal(mesh.verts[4], [5, 5, 5])
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 2, 3]])


def test_obj_negative_indices_count_back_from_the_last_vertex(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 0 0 1\nf 1 2 -1\n"
    mesh = load_mesh(_write(tmp_path / "relative.obj", text))
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 1, 3]])


def test_obj_pentagon_is_fanned(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 2 1 0\nv 1 2 0\nv 0 1 0\nf 1 2 3 4 5\n"
    mesh = load_mesh(_write(tmp_path / "pentagon.obj", text))
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 2, 3], [0, 3, 4]])


def test_ply_point_cloud_has_no_faces(tmp_path):
    text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    text += "end_header\n0 0 0\n1 0 0\n0 1 0\n"
    mesh = load_mesh(_write(tmp_path / "points.ply", text))
    assert mesh.is_point_cloud
    np.testing.assert_array_equal(mesh.verts, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])


def test_scene_geometries_are_concatenated(tmp_path):
    scene = trimesh.Scene([trimesh.creation.box(), trimesh.creation.box().apply_translation([3.0, 0.0, 0.0])])
    scene.export(tmp_path / "two_boxes.glb")
    mesh = load_mesh(tmp_path / "two_boxes.glb")
    assert mesh.verts.shape == (16, 3) and mesh.faces.shape == (24, 3)
    assert mesh.verts[:, 0].max() == pytest.approx(3.5)
    assert mesh.faces.max() == 15


# -------------------------------------------------------------------------------------------- bad files


def test_missing_file_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match=r"cannot read mesh .*nowhere\.ply: no such file"):
        load_mesh(tmp_path / "nowhere.ply")


def test_directory_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="cannot read mesh .*directory"):
        load_mesh(tmp_path)


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("garbled.ply", b"not a mesh at all \x00\x01\x02\xff"),
        ("garbled.off", b"OFF\n5 2 0\n0 0 0\ngarbage here\n"),
        ("garbled.obj", b"v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n"),
        ("short_vertex.obj", b"v 0 0\n"),
        ("bad_face.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n"),
        ("two_corner.obj", b"v 0 0 0\nv 1 0 0\nf 1 2\n"),
        ("zero_index.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n"),
        ("out_of_range.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"),
        ("empty.obj", b""),
        ("binary.obj", bytes(range(256)) * 4),
        ("short_header.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n"),
    ],
)
def test_garbled_file_is_a_value_error(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(ValueError, match=f"cannot read mesh .*{name}"):
        load_mesh(path)


def test_obj_errors_name_the_line(tmp_path):
    path = _write(tmp_path / "bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n")
    with pytest.raises(ValueError, match="line 4"):
        load_mesh(path)


# --------------------------------------------------------------------------------------- saving safely


def test_unknown_suffix_is_refused(tmp_path, shuffled_sphere):
    with pytest.raises(ValueError, match=r"suffix must be one of .*'\.stl'.*got '\.xyz'"):
        save_mesh(tmp_path / "sphere.xyz", *shuffled_sphere)
    assert not list(tmp_path.iterdir())


def test_bad_arrays_are_refused(tmp_path, shuffled_sphere):
    verts, faces = shuffled_sphere
    with pytest.raises(ValueError, match=r"face 3 is .*outside"):
        save_mesh(tmp_path / "a.ply", verts, np.concatenate([faces[:3], [[0, 1, len(verts)]]]))
    bad = verts.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ValueError, match="vertex 7"):
        save_mesh(tmp_path / "a.ply", bad, faces)
    with pytest.raises(ValueError, match="vertex_colors must be"):
        save_mesh(tmp_path / "a.ply", verts, faces, vertex_colors=np.zeros((3, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        save_mesh(tmp_path / "a.ply", verts, faces, vertex_colors=np.full((len(verts), 3), 2.0))


def test_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path, shuffled_sphere, monkeypatch):
    verts, faces = shuffled_sphere
    path = tmp_path / "sphere.ply"
    save_mesh(path, verts, faces)
    before = path.read_bytes()

    def crash_halfway(handle, *args):
        handle.write(b"ply\nformat binary_little_endian 1.0\n")
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(mesh_io, "_write_ply", crash_halfway)
    with pytest.raises(RuntimeError, match="disk on fire"):
        save_mesh(path, verts[::-1].copy(), faces)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["sphere.ply"]


def test_save_replaces_an_existing_file_and_creates_folders(tmp_path, shuffled_sphere):
    verts, faces = shuffled_sphere
    path = tmp_path / "deep" / "er" / "sphere.obj"
    save_mesh(path, verts, faces)
    save_mesh(path, verts[:3], np.array([[0, 1, 2]]))
    assert load_mesh(path).verts.shape == (3, 3)
    assert [p.name for p in path.parent.iterdir()] == ["sphere.obj"]
    reference = tmp_path / "plain.txt"
    reference.write_text("x")  # a file made the ordinary way gets the umask's permissions; so must ours
    assert path.stat().st_mode & 0o777 == reference.stat().st_mode & 0o777


# ------------------------------------------------------------------------------------------------ Mesh


def test_mesh_copies_and_converts():
    verts = np.zeros((3, 3), dtype=np.float32)
    faces = np.array([[0, 1, 2]], dtype=np.int32)
    mesh = Mesh(verts, faces)
    assert mesh.verts.dtype == np.float64 and mesh.faces.dtype == np.int64
    verts[0, 0] = 1.0
    assert mesh.verts[0, 0] == 0.0
    assert not mesh.is_point_cloud
    assert Mesh(verts, np.zeros((0, 3), dtype=np.int64)).is_point_cloud
    with pytest.raises(AttributeError):
        mesh.verts = verts  # type: ignore[misc]


def test_mesh_refuses_out_of_range_faces():
    with pytest.raises(ValueError, match=r"3 vertices; face 1 is \[0, 1, 3\]"):
        Mesh(np.zeros((3, 3)), np.array([[0, 1, 2], [0, 1, 3]]))


# ----------------------------------------------------------------------------------------------- FAUST


@pytest.mark.faust
def test_faust_registration_loads_with_its_topology():
    path = FAUST_DATA / "faust" / "registrations" / "tr_reg_000.ply"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    mesh = load_mesh(path)
    assert mesh.verts.shape == (6890, 3)
    assert mesh.faces.shape == (13776, 3)
    assert np.isfinite(mesh.verts).all()


def test_binary_ply_and_off_of_triangles_load_without_trimesh_as_trimesh_loads_them(tmp_path):
    """The fast readers (`_read_simple_ply`, `_read_simple_off`) give trimesh's arrays exactly, and files they
    do not take (polygons) still load, through trimesh."""
    import trimesh

    from ud2e.mesh import io

    sphere = trimesh.creation.icosphere(subdivisions=2)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    for name in ("s.ply", "s.off"):
        io.save_mesh(tmp_path / name, verts, faces)
        fast = io._FAST_READERS[name[-4:]](tmp_path / name)
        assert fast is not None
        slow = io._read_with_trimesh(tmp_path / name)
        np.testing.assert_array_equal(fast[0], slow[0])
        np.testing.assert_array_equal(fast[1], slow[1])
    (tmp_path / "quad.off").write_text("OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    assert io._read_simple_off(tmp_path / "quad.off") is None
    assert load_mesh(tmp_path / "quad.off").faces.tolist() == [[0, 1, 2], [2, 3, 0]]  # trimesh's triangles
