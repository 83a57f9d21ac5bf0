"""Dataset loaders on small fake datasets written in each distributed layout, plus the real FAUST files."""

import dataclasses
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh

from ud2e.data.datasets import Coma, DFaust, FaustRegistrations, FaustRemeshed, FaustScans, MeshFolder
from ud2e.data.shape import Shape, correspondence_pairs, read_mesh_file

SHARED_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


def sphere(index: int = 0, subdivisions: int = 0) -> trimesh.Trimesh:
    """A small icosphere, stretched a little differently for each index so that shapes differ."""
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    return trimesh.Trimesh(mesh.vertices * (1.0 + 0.01 * index), mesh.faces, process=False)


def write_faust(folder: Path, numbers) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for k in numbers:
        sphere(k).export(folder / f"tr_reg_{k:03d}.ply")


def copy_numbered(folder: Path, pattern: str, numbers) -> None:
    """Same mesh under many numbered names (scans, where content does not matter)."""
    folder.mkdir(parents=True, exist_ok=True)
    first = folder / pattern.format(-1)
    sphere().export(first)
    for k in numbers:
        shutil.copy(first, folder / pattern.format(k))
    first.unlink()


# ---------------------------------------------------------------- Shape and the mesh reader


def test_shape_converts_dtypes_and_checks_ranges():
    mesh = sphere()
    shape = Shape("s", mesh.vertices, mesh.faces.astype(np.int32), gt_index=np.arange(12, dtype=np.int32))
    assert shape.verts.dtype == np.float32 and shape.verts.shape == (12, 3)
    assert shape.faces.dtype == np.int64 and shape.gt_index.dtype == np.int64
    assert shape.num_verts == 12 and shape.scale_to_metres == 1.0
    with pytest.raises(ValueError, match=r"verts must be \(V, 3\)"):
        Shape("s", mesh.vertices[:, :2], mesh.faces)
    with pytest.raises(ValueError, match="faces index vertices"):
        Shape("s", mesh.vertices[:5], mesh.faces)
    with pytest.raises(ValueError, match="gt_index holds vertex ids"):
        Shape("s", mesh.vertices, mesh.faces, gt_index=np.array([0, 12]))
    with pytest.raises(ValueError, match="non-finite"):
        Shape("s", np.full((3, 3), np.nan), np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(dataclasses.FrozenInstanceError):
        shape.name = "other"


def test_correspondence_pairs():
    mesh = sphere()
    a = Shape("a", mesh.vertices, mesh.faces, gt_index=np.array([3, 3, 5]))
    b = Shape("b", mesh.vertices, mesh.faces, gt_index=np.array([0, 1, 2]))
    ia, ib = correspondence_pairs(a, b)
    np.testing.assert_array_equal(ia, [3, 3, 5])
    np.testing.assert_array_equal(ib, [0, 1, 2])
    with pytest.raises(ValueError, match="'c' has no ground truth"):
        correspondence_pairs(a, Shape("c", mesh.vertices, mesh.faces))
    with pytest.raises(ValueError, match="3 and 2 ground-truth rows"):
        correspondence_pairs(a, Shape("d", mesh.vertices, mesh.faces, gt_index=np.array([0, 1])))


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".off", ".glb"])
def test_read_mesh_file_keeps_vertex_order(tmp_path, suffix):
    mesh = sphere(subdivisions=1)
    order = np.random.default_rng(0).permutation(len(mesh.vertices))  # vertex order a merge would not keep
    inverse = np.argsort(order)
    shuffled = trimesh.Trimesh(mesh.vertices[order], inverse[mesh.faces], process=False)
    shuffled.export(tmp_path / f"m{suffix}")
    verts, faces = read_mesh_file(tmp_path / f"m{suffix}")
    np.testing.assert_allclose(verts, shuffled.vertices, atol=1e-6)
    np.testing.assert_array_equal(faces, shuffled.faces)


def test_read_mesh_file_point_cloud_and_broken_files(tmp_path):
    (tmp_path / "p.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n0 0 0\n1 0 0\n0 1 0\n"
    )
    verts, faces = read_mesh_file(tmp_path / "p.ply")
    assert verts.shape == (3, 3) and faces.shape == (0, 3)
    sphere().export(tmp_path / "full.ply")
    (tmp_path / "cut.ply").write_bytes((tmp_path / "full.ply").read_bytes()[:300])
    with pytest.raises(ValueError, match="cannot read mesh .*cut.ply"):
        read_mesh_file(tmp_path / "cut.ply")


# ---------------------------------------------------------------- FAUST registrations


def test_faust_official_layout(tmp_path):
    write_faust(tmp_path / "training" / "registrations", range(100))
    ds = FaustRegistrations(tmp_path)
    assert len(ds) == 100 and ds.name == "faust" and ds.scale_to_metres == 1.0
    assert [ds.subject(i) for i in (0, 9, 10, 99)] == [0, 0, 1, 9]
    shape = ds[37]
    assert shape.name == "tr_reg_037" and shape.verts.shape == (12, 3) and shape.faces.shape == (20, 3)
    np.testing.assert_array_equal(shape.gt_index, np.arange(12))
    np.testing.assert_allclose(shape.verts, sphere(37).vertices, atol=1e-6)
    assert ds[-1].name == "tr_reg_099" and ds[np.int64(5)].name == "tr_reg_005"
    with pytest.raises(IndexError):
        ds[100]
    ia, ib = correspondence_pairs(ds[0], ds[1])
    np.testing.assert_array_equal(ia, ib)


def test_faust_development_layout_and_plain_folder(tmp_path):
    write_faust(tmp_path / "registrations", range(80))
    ds = FaustRegistrations(tmp_path)
    assert len(ds) == 80 and ds.subject(79) == 7
    assert len(FaustRegistrations(tmp_path / "registrations")) == 80


def test_faust_half_downloaded(tmp_path):
    folder = tmp_path / "training" / "registrations"
    write_faust(folder, range(100))
    (folder / "tr_reg_042.ply").unlink()
    with pytest.raises(ValueError, match=r"holds 99 files.*missing tr_reg_042\.ply"):
        FaustRegistrations(tmp_path)
    for k in range(85, 100):
        (folder / f"tr_reg_{k:03d}.ply").unlink()
    with pytest.raises(ValueError, match=r"missing tr_reg_042\.ply, tr_reg_085\.ply"):
        FaustRegistrations(tmp_path)


def test_faust_wrong_root(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        FaustRegistrations(tmp_path / "nowhere")
    (tmp_path / "training").mkdir()
    with pytest.raises(ValueError, match=r"expected training/registrations/tr_reg_000\.ply.*found none"):
        FaustRegistrations(tmp_path)


def test_faust_foreign_topology_is_refused_on_read(tmp_path):
    folder = tmp_path / "registrations"
    write_faust(folder, range(80))
    sphere(subdivisions=1).export(folder / "tr_reg_003.ply")
    ds = FaustRegistrations(tmp_path)
    ds[0]
    with pytest.raises(ValueError, match="tr_reg_003 has 42 vertices.*shared topology"):
        ds[3]


# ---------------------------------------------------------------- FAUST scans


def test_faust_scans(tmp_path):
    copy_numbered(tmp_path / "test" / "scans", "test_scan_{:03d}.ply", range(200))
    ds = FaustScans(tmp_path)
    assert len(ds) == 200 and ds.subject(0) is None and ds[5].gt_index is None
    assert ds[5].name == "test_scan_005"
    copy_numbered(tmp_path / "training" / "scans", "tr_scan_{:03d}.ply", range(100))
    ds = FaustScans(tmp_path)
    assert len(ds) == 300 and ds[0].name == "tr_scan_000" and ds[100].name == "test_scan_000"
    assert ds.subject(99) == 9 and ds.subject(100) is None
    (tmp_path / "test" / "scans" / "test_scan_150.ply").unlink()
    with pytest.raises(ValueError, match=r"missing test_scan_150\.ply"):
        FaustScans(tmp_path)
    with pytest.raises(ValueError, match="expected test/scans/test_scan_000.ply"):
        FaustScans(tmp_path / "test")


# ---------------------------------------------------------------- FAUST_r


def write_faust_r(mesh_dir: Path, vts_dir: Path, numbers, rows: int = 30) -> np.ndarray:
    """Shapes with their own vertex order each; row r of every .vts is canonical vertex `canon[r]`."""
    rng = np.random.default_rng(1)
    canon = rng.integers(0, 42, size=rows)  # repeats vertices, as the real files do
    for folder in {mesh_dir, vts_dir}:
        folder.mkdir(parents=True, exist_ok=True)
    for k in numbers:
        base = sphere(k, subdivisions=1)
        order = rng.permutation(len(base.vertices))
        inverse = np.argsort(order)
        shuffled = trimesh.Trimesh(base.vertices[order], inverse[base.faces], process=False)
        shuffled.export(mesh_dir / f"tr_reg_{k:03d}.off")
        np.savetxt(vts_dir / f"tr_reg_{k:03d}.vts", inverse[canon] + 1, fmt="%d")
    return canon


def test_faust_r_layout_here(tmp_path):
    canon = write_faust_r(tmp_path / "train", tmp_path / "train", range(80))
    np.savetxt(tmp_path / "train" / "sampleID.vts", canon + 1, fmt="%d")
    ds = FaustRemeshed(tmp_path)
    assert len(ds) == 80 and ds.subject(15) == 1 and ds.name == "faust_r"
    np.testing.assert_array_equal(ds.template_index, canon)
    a, b = ds[2], ds[13]
    assert a.name == "tr_reg_002" and a.gt_index.shape == (30,) and a.scale_to_metres is None
    ia, ib = correspondence_pairs(a, b)
    # same canonical points, each shape its own vertex order and scale
    np.testing.assert_allclose(a.verts[ia] / 1.02, b.verts[ib] / 1.13, atol=1e-5)
    np.testing.assert_allclose(a.verts[ia] / 1.02, sphere(0, 1).vertices[canon], atol=1e-5)


def test_faust_r_other_layouts(tmp_path):
    write_faust_r(tmp_path / "a" / "off", tmp_path / "a" / "corres", range(100))
    assert len(FaustRemeshed(tmp_path / "a")) == 100
    write_faust_r(tmp_path / "b" / "shapes", tmp_path / "b" / "correspondences", range(80))
    assert len(FaustRemeshed(tmp_path / "b")) == 80
    write_faust_r(tmp_path / "c" / "train", tmp_path / "c" / "train", range(80))
    write_faust_r(tmp_path / "c" / "test", tmp_path / "c" / "test", range(80, 100))
    ds = FaustRemeshed(tmp_path / "c")
    assert len(ds) == 100 and ds[99].name == "tr_reg_099" and ds.template_index is None


def test_faust_r_half_downloaded_and_bad_vts(tmp_path):
    folder = tmp_path / "train"
    write_faust_r(folder, folder, range(80))
    (folder / "tr_reg_011.vts").unlink()
    with pytest.raises(ValueError, match=r"no ground truth tr_reg_011\.vts"):
        FaustRemeshed(tmp_path)
    np.savetxt(folder / "tr_reg_011.vts", np.arange(1, 31), fmt="%d")
    (folder / "tr_reg_012.off").unlink()
    with pytest.raises(ValueError, match=r"missing tr_reg_012\.off"):
        FaustRemeshed(tmp_path)
    write_faust_r(folder, folder, [12])
    np.savetxt(folder / "tr_reg_020.vts", [0, 1, 2], fmt="%d")  # 0 is not a 1-based id
    np.savetxt(folder / "tr_reg_021.vts", np.arange(1, 11), fmt="%d")
    ds = FaustRemeshed(tmp_path)
    with pytest.raises(ValueError, match=r"tr_reg_020\.vts: ids must be 1-based in 1\.\.42, got 0\.\.2"):
        ds[20]
    ds[0]
    with pytest.raises(ValueError, match="tr_reg_021.vts has 10 rows but tr_reg_000.vts has 30"):
        ds[21]
    (tmp_path / "other").mkdir()
    with pytest.raises(ValueError, match="found no tr_reg_XXX.off"):
        FaustRemeshed(tmp_path / "other")


# ---------------------------------------------------------------- DFAUST


def write_dfaust(path: Path, sequences: dict[str, int], verts: int = 12) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(2)
    data = {key: rng.normal(size=(verts, 3, frames)).astype(np.float32) for key, frames in sequences.items()}
    with h5py.File(path, "w") as handle:
        handle["faces"] = sphere().faces.astype(np.int32)
        for key, value in data.items():
            handle[key] = value
    return data


def test_dfaust_frames_subjects_and_step(tmp_path):
    female = write_dfaust(tmp_path / "registrations_f.hdf5", {"50004_punching": 3, "50020_jumping_jacks": 2})
    write_dfaust(tmp_path / "registrations_m.hdf5", {"50002_chicken_wings": 4})
    ds = DFaust(tmp_path)
    assert len(ds) == 9 and ds.name == "dfaust"
    assert [ds.subject(i) for i in range(9)] == ["50004"] * 3 + ["50020"] * 2 + ["50002"] * 4
    assert ds.sequence(4) == ("50020_jumping_jacks", 1)
    shape = ds[1]
    assert shape.name == "50004_punching_00001" and shape.faces.shape == (20, 3)
    np.testing.assert_allclose(shape.verts, female["50004_punching"][:, :, 1])
    np.testing.assert_array_equal(shape.gt_index, np.arange(12))
    assert len(DFaust(tmp_path, frame_step=2)) == 2 + 1 + 2


def test_dfaust_broken_files(tmp_path):
    with pytest.raises(ValueError, match="expected registrations_f.hdf5 or registrations_m.hdf5"):
        DFaust(tmp_path)
    path = tmp_path / "registrations_m.hdf5"
    write_dfaust(path, {"50002_running_on_spot": 40}, verts=500)
    path.write_bytes(path.read_bytes()[:3000])
    with pytest.raises(ValueError, match="cannot open dfaust file .*registrations_m.hdf5"):
        DFaust(tmp_path)
    with h5py.File(path, "w") as handle:
        handle["50002_running"] = np.zeros((12, 3, 2), dtype=np.float32)
    with pytest.raises(ValueError, match="has no 'faces' dataset"):
        DFaust(tmp_path)
    write_dfaust(path, {"50002_running": 2})
    with h5py.File(path, "a") as handle:
        handle["nounderscore"] = np.zeros((12, 3, 2))
    with pytest.raises(ValueError, match="'nounderscore' is not a '<subject>_<sequence>' dataset"):
        DFaust(tmp_path)
    write_dfaust(path, {"50002_running": 2}, verts=8)  # faces reach vertex 11
    with pytest.raises(ValueError, match=r"must be \(V, 3, T\) with V > 11"):
        DFaust(tmp_path)


# ---------------------------------------------------------------- CoMA and folders


def test_coma(tmp_path):
    layout = {("FaceTalk_A", "bareteeth"): 3, ("FaceTalk_A", "cheeks_in"): 2, ("FaceTalk_B", "bareteeth"): 2}
    for (subject, expression), count in layout.items():
        folder = tmp_path / subject / expression
        folder.mkdir(parents=True)
        for k in range(count):
            sphere(k).export(folder / f"{expression}.{k:06d}.ply")
    ds = Coma(tmp_path)
    assert len(ds) == 7 and ds.name == "coma"
    assert [ds.subject(i) for i in range(7)] == ["FaceTalk_A"] * 5 + ["FaceTalk_B"] * 2
    assert ds[3].name == "FaceTalk_A/cheeks_in/cheeks_in.000000" and ds.expression(3) == "cheeks_in"
    np.testing.assert_array_equal(ds[6].gt_index, np.arange(12))
    (tmp_path / "FaceTalk_B" / "mouth_up").mkdir()
    with pytest.raises(ValueError, match="FaceTalk_B/mouth_up holds no .ply files"):
        Coma(tmp_path)
    with pytest.raises(ValueError, match="no subject folders"):
        Coma(tmp_path / "FaceTalk_A" / "bareteeth")


def test_mesh_folder(tmp_path):
    for name in ("b.obj", "a.ply", "c.off", "d.glb"):
        sphere().export(tmp_path / name)
    (tmp_path / "notes.txt").write_text("not a mesh")
    ds = MeshFolder(tmp_path)
    assert len(ds) == 4 and [ds[i].name for i in range(4)] == ["a", "b", "c", "d"]
    assert ds[1].gt_index is None and ds[3].verts.shape == (12, 3)
    assert [shape.name for shape in ds] == ["a", "b", "c", "d"]
    (tmp_path / "sub").mkdir()
    sphere().export(tmp_path / "sub" / "e.stl")
    assert len(MeshFolder(tmp_path)) == 4 and MeshFolder(tmp_path, recursive=True)[4].name == "sub/e"
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "readme.md").write_text("x")
    with pytest.raises(ValueError, match="holds no meshes .*found readme.md"):
        MeshFolder(empty)


# ---------------------------------------------------------------- the real files (skipped when absent)


@pytest.mark.faust
def test_real_faust_registrations():
    root = SHARED_DATA / "faust"
    if not root.is_dir():
        pytest.skip(f"{root} absent")
    ds = FaustRegistrations(root)
    assert len(ds) == 80 and ds.subject(79) == 7
    shape = ds[0]
    assert shape.verts.shape == (6890, 3) and shape.faces.shape == (13776, 3)
    np.testing.assert_array_equal(shape.gt_index, np.arange(6890))


@pytest.mark.faust
def test_real_faust_r_matches_registrations():
    root_r, root = SHARED_DATA / "faust_r", SHARED_DATA / "faust"
    if not (root_r.is_dir() and root.is_dir()):
        pytest.skip(f"{root_r} or {root} absent")
    ds = FaustRemeshed(root_r)
    assert len(ds) == 80 and ds.template_index.shape == (5000,)
    remeshed, registration = ds[0], FaustRegistrations(root)[0]
    assert remeshed.gt_index.shape == (5000,) and 3000 < len(np.unique(remeshed.gt_index)) < 5000
    assert abs(np.ptp(remeshed.verts[:, 1]) - 1.0) < 0.01  # height about 1, not metres
    # row k of the .vts and SMPL vertex sampleID[k] are the same body point, up to a scale
    a = registration.verts[ds.template_index]
    b = remeshed.verts[remeshed.gt_index]
    a, b = a - a.mean(0), b - b.mean(0)
    scale = np.sqrt((a**2).sum() / (b**2).sum())
    assert 1.5 < scale < 2.2
    assert np.linalg.norm(b * scale - a, axis=1).mean() < 0.015  # metres
