"""open_dataset(spec) and split suffixes, on small fake datasets in each layout."""

import sys
import types
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh

from ud2e.data.datasets import Coma, DFaust, FaustRegistrations, FaustRemeshed, FaustScans, MeshFolder
from ud2e.data.pairs import faust_pairs
from ud2e.data.spec import SCHEMES, Subset, open_dataset, parse_split, split_dataset, subset

SHARED_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


def sphere(index: int = 0) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=0)
    return trimesh.Trimesh(mesh.vertices * (1.0 + 0.01 * index), mesh.faces, process=False)


def write_meshes(folder: Path, names) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(names):
        sphere(k).export(folder / name)
    return folder


@pytest.fixture
def faust_root(tmp_path):
    write_meshes(tmp_path / "faust" / "registrations", [f"tr_reg_{k:03d}.ply" for k in range(80)])
    return tmp_path / "faust"


def test_parse_split():
    assert parse_split("faust:/data/MPI-FAUST@60:80") == ("faust:/data/MPI-FAUST", slice(60, 80))
    assert parse_split("synth:runs/h@:900") == ("synth:runs/h", slice(None, 900))
    assert parse_split("x@-20:") == ("x", slice(-20, None))
    assert parse_split("/home/me@host/data") == ("/home/me@host/data", None)
    with pytest.raises(ValueError, match="written @START:STOP"):
        parse_split("faust:/x@60")
    with pytest.raises(ValueError, match="no dataset before"):
        parse_split("@1:2")


def test_faust_spec_and_validation_split(faust_root):
    full = open_dataset(f"faust:{faust_root}")
    assert isinstance(full, FaustRegistrations) and len(full) == 80
    valid = open_dataset(f"faust:{faust_root}@60:80")
    assert isinstance(valid, Subset) and len(valid) == 20 and valid.name == "faust@60:80"
    assert valid[0].name == "tr_reg_060" and valid[-1].name == "tr_reg_079"
    assert valid.subject(0) == 6 and valid.scale_to_metres == 1.0
    assert len(faust_pairs(valid, "intra")) == 2 * 10 * 9
    assert [s.name for s in open_dataset(f"faust:{faust_root}@-2:")] == ["tr_reg_078", "tr_reg_079"]
    with pytest.raises(ValueError, match="split 70:90 selects nothing valid in faust of 80 shapes"):
        open_dataset(f"faust:{faust_root}@70:90")
    with pytest.raises(IndexError):
        valid[20]


def test_split_without_subjects(tmp_path):
    folder = write_meshes(tmp_path / "m", ["a.ply", "b.obj", "c.off"])
    part = split_dataset(MeshFolder(folder), slice(1, None))
    assert [s.name for s in part] == ["b", "c"] and not hasattr(part, "subject")
    picked = subset(MeshFolder(folder), np.array([2, 0]))
    assert [s.name for s in picked] == ["c", "a"] and picked.name == "folder:m[2]"
    with pytest.raises(ValueError, match=r"indices \[3\] out of range for folder:m of 3 shapes"):
        subset(MeshFolder(folder), [0, 3])
    with pytest.raises(ValueError, match="takes no step"):
        split_dataset(MeshFolder(folder), slice(0, 3, 2))


def test_every_scheme(tmp_path):
    write_meshes(tmp_path / "scans" / "test" / "scans", [f"test_scan_{k:03d}.ply" for k in range(200)])
    assert isinstance(open_dataset(f"faust_scans:{tmp_path / 'scans'}"), FaustScans)
    r = write_meshes(tmp_path / "faust_r" / "train", [f"tr_reg_{k:03d}.off" for k in range(80)])
    for k in range(80):
        np.savetxt(r / f"tr_reg_{k:03d}.vts", [1, 2, 3], fmt="%d")
    assert isinstance(open_dataset(f"faust_r:{tmp_path / 'faust_r'}"), FaustRemeshed)
    (tmp_path / "dfaust").mkdir()
    with h5py.File(tmp_path / "dfaust" / "registrations_f.hdf5", "w") as handle:
        handle["faces"] = sphere().faces
        handle["50004_punching"] = np.zeros((12, 3, 2), dtype=np.float32)
    dfaust = open_dataset(f"dfaust:{tmp_path / 'dfaust'}@1:2")
    assert isinstance(dfaust.dataset, DFaust) and dfaust.subject(0) == "50004"
    write_meshes(tmp_path / "coma" / "FaceTalk_A" / "bareteeth", ["bareteeth.000001.ply"])
    assert isinstance(open_dataset(f"coma:{tmp_path / 'coma'}"), Coma)
    folder = write_meshes(tmp_path / "mine", ["x.ply", "y.stl"])
    assert isinstance(open_dataset(f"folder:{folder}"), MeshFolder)
    bare = open_dataset(str(folder))
    assert isinstance(bare, MeshFolder) and len(bare) == 2
    assert set(SCHEMES) == {"synth", "faust", "faust_scans", "faust_r", "dfaust", "coma", "folder"}


def test_synthetic_specs(tmp_path, monkeypatch):
    class FakeSyntheticHumans:
        name = "synth"

        def __init__(self, root):
            self.root = Path(root)

        def __len__(self):
            return 5

    module = types.ModuleType("ud2e.data.synthetic")
    module.SyntheticHumans = FakeSyntheticHumans
    monkeypatch.setitem(sys.modules, "ud2e.data.synthetic", module)
    (tmp_path / "index.json").write_text("{}")
    assert open_dataset(f"synth:{tmp_path}").root == tmp_path
    assert isinstance(open_dataset(str(tmp_path)), FakeSyntheticHumans)  # a bare folder with index.json
    part = open_dataset(f"synth:{tmp_path}@0:3")
    assert len(part) == 3 and part.name == "synth@0:3"


def test_bad_specs(tmp_path):
    with pytest.raises(ValueError, match="unknown scheme 'shrec'.*faust:PATH.*folder of meshes"):
        open_dataset(f"shrec:{tmp_path}")
    with pytest.raises(ValueError, match="does not exist"):
        open_dataset(f"faust:{tmp_path / 'nowhere'}")
    with pytest.raises(ValueError, match="no such path; use synth:PATH"):
        open_dataset(str(tmp_path / "nowhere"))
    with pytest.raises(ValueError, match="names no path"):
        open_dataset("faust:")
    sphere().export(tmp_path / "one.ply")
    with pytest.raises(ValueError, match="is a file"):
        open_dataset(str(tmp_path / "one.ply"))
    with pytest.raises(ValueError, match=r"expected training/registrations"):
        open_dataset(f"faust:{tmp_path}")


@pytest.mark.faust
def test_real_faust_validation_split():
    root = SHARED_DATA / "faust"
    if not root.is_dir():
        pytest.skip(f"{root} absent")
    valid = open_dataset(f"faust:{root}@60:80")
    assert len(valid) == 20 and valid[0].verts.shape == (6890, 3) and valid.subject(19) == 7
