"""`ud2e retrieve`, `ud2e transfer`, `ud2e interpolate` end to end on tiny meshes and an untrained checkpoint."""

import json

import numpy as np
import pytest
import torch
import trimesh

from ud2e.cli import main
from ud2e.config import GeometryConfig, ModelConfig, RunConfig
from ud2e.core.checkpoint import save_checkpoint
from ud2e.mesh.io import load_mesh, save_mesh
from ud2e.nn.model import UD2ENet

TINY = ModelConfig(channels=(8, 8, 8, 8), global_dim=16, canonical_dim=4, intrinsic_hidden=16,
                   extrinsic_hidden=(16, 8), decoder_channels=8, head_hidden=8)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Meshes (a candidate folder holding a copy of the query) and an identity-initialized checkpoint."""
    root = tmp_path_factory.mktemp("apps")
    sphere = trimesh.creation.icosphere(subdivisions=2)
    capsule = trimesh.creation.capsule(height=1.5, radius=0.4, count=[12, 12])
    box = trimesh.creation.box(extents=(1.0, 0.5, 2.0)).subdivide().subdivide()
    meshes = {"sphere": sphere, "capsule": capsule, "box": box,
              "stretched": (sphere.vertices * np.array([1.0, 1.8, 0.7]), sphere.faces)}
    cands = root / "cands"
    for name, mesh in meshes.items():
        verts, faces = (mesh.vertices, mesh.faces) if isinstance(mesh, trimesh.Trimesh) else mesh
        save_mesh(cands / f"{name}.ply", np.asarray(verts), np.asarray(faces))
    save_mesh(root / "query.ply", np.asarray(sphere.vertices), np.asarray(sphere.faces))
    save_mesh(root / "moved.off", np.asarray(capsule.vertices) + [0.5, 1.0, 0.0], np.asarray(capsule.faces))
    (root / "empty").mkdir()
    (root / "garbage.ply").write_bytes(b"ply\nthis is not a mesh\n")
    torch.manual_seed(0)
    model = UD2ENet(TINY)  # decoder heads start at the identity transform
    ckpt = root / "tiny.pt"
    save_checkpoint(ckpt, model, None, 0, {}, RunConfig(name="tiny", model=TINY, geometry=GeometryConfig(300)))
    return root, ckpt


def run_cli(*argv) -> int:
    """Spheres and boxes have no body's frame: these tests take the meshes as they are (--frame given)."""
    return main([str(a) for a in argv] + ([] if "--frame" in map(str, argv) else ["--frame", "given"]))


def test_retrieve_ranks_the_copy_first_and_writes_outputs(files, tmp_path):
    root, ckpt = files
    out = tmp_path / "ret"
    assert run_cli("retrieve", root / "query.ply", "--candidates", root / "cands", "-k", 3, "-o", out,
                   "--checkpoint", ckpt, "--quiet") == 0
    report = json.loads((out / "retrieval.json").read_text())
    assert report["num_candidates"] == 4 and report["k"] == 3
    names = [r["name"] for r in report["results"]]
    sims = [r["similarity"] for r in report["results"]]
    assert names[0] == "sphere" and sims[0] == pytest.approx(1.0, abs=1e-6)
    assert sims == sorted(sims, reverse=True) and all(-1.0 <= s <= 1.0 for s in sims)
    assert (out / "retrieval.png").stat().st_size > 1000
    assert not (out / "embeddings.npz").exists()


def test_retrieve_dataset_spec_and_cache_reuse(files, tmp_path):
    root, ckpt = files
    out = tmp_path / "ret"
    args = ["retrieve", root / "query.ply", "--candidates", f"folder:{root / 'cands'}", "-k", 4, "-o", out,
            "--checkpoint", ckpt, "--quiet", "--cache"]
    assert run_cli(*args) == 0
    first = json.loads((out / "retrieval.json").read_text())["results"]
    with np.load(out / "embeddings.npz") as data:
        cached = {key: data[key] for key in data.files}
    assert cached["features"].shape == (4, TINY.global_dim)
    # Rewrite the cache with the names reversed: a second run must read it (and so rank by the reversed names).
    cached["names"] = cached["names"][::-1].copy()
    np.savez(out / "embeddings.npz", **cached)
    assert run_cli(*args) == 2  # an earlier result is kept unless --overwrite
    assert run_cli(*args, "--overwrite") == 0
    second = json.loads((out / "retrieval.json").read_text())["results"]
    reverse = {name: rev for name, rev in zip(cached["names"][::-1], cached["names"])}
    assert [r["name"] for r in second] == [reverse[r["name"]] for r in first]


def test_transfer_with_a1_equal_a0_returns_b0(files, tmp_path):
    root, ckpt = files
    out = tmp_path / "tr"
    b0 = root / "cands" / "box.ply"
    a0 = root / "cands" / "capsule.ply"
    assert run_cli("transfer", a0, a0, b0, "-o", out, "--checkpoint", ckpt) == 0
    b1, box = load_mesh(out / "B1.ply"), load_mesh(b0)
    np.testing.assert_array_equal(b1.faces, box.faces)
    np.testing.assert_allclose(b1.verts, box.verts, atol=1e-5)  # identity model: h1' = h0' decodes to B0
    assert (out / "transfer.png").stat().st_size > 1000


def test_transfer_moves_b_as_a_moves(files, tmp_path):
    root, ckpt = files
    out = tmp_path / "tr"
    b0 = root / "cands" / "box.ply"
    assert run_cli("transfer", root / "cands" / "capsule.ply", root / "moved.off", b0, "-o", out,
                   "--checkpoint", ckpt) == 0
    np.testing.assert_allclose(load_mesh(out / "B1.ply").verts, load_mesh(b0).verts + [0.5, 1.0, 0.0], atol=1e-5)


def test_transfer_keeps_the_input_units(files, tmp_path):
    root, ckpt = files
    box = load_mesh(root / "cands" / "box.ply")
    save_mesh(tmp_path / "box_mm.ply", box.verts * 1000.0, box.faces)  # millimetres: scaled for the network
    out = tmp_path / "tr"
    assert run_cli("transfer", tmp_path / "box_mm.ply", tmp_path / "box_mm.ply", tmp_path / "box_mm.ply",
                   "-o", out, "--checkpoint", ckpt) == 0
    np.testing.assert_allclose(load_mesh(out / "B1.ply").verts, box.verts * 1000.0, atol=1e-2)


def test_interpolate_writes_frames_on_the_source(files, tmp_path):
    root, ckpt = files
    out = tmp_path / "int"
    t0, t1 = root / "cands" / "sphere.ply", root / "moved.off"
    assert run_cli("interpolate", t0, t1, "--steps", 3, "-o", out, "--checkpoint", ckpt) == 0
    frames = [load_mesh(out / f"interp_{i:02d}.ply") for i in range(3)]
    assert not (out / "interp_03.ply").exists()
    sphere = load_mesh(t0)
    c0 = sphere.verts.mean(axis=0)
    c1 = load_mesh(root / "cands" / "capsule.ply").verts.mean(axis=0) + [0.5, 1.0, 0.0]
    for t, frame in zip((0.0, 0.5, 1.0), frames):
        np.testing.assert_array_equal(frame.faces, sphere.faces)
        # identity model: the source keeps its shape and moves with the blended (decimated-mesh) centroid
        assert np.abs(frame.verts - sphere.verts - (1 - t) * c0 - t * c1 + c0).max() < 0.05
    np.testing.assert_allclose(frames[0].verts, sphere.verts, atol=1e-5)
    assert (out / "interpolation.png").stat().st_size > 1000

    out2 = tmp_path / "int2"
    box = root / "cands" / "box.ply"
    assert run_cli("interpolate", t0, t1, "--source", box, "--steps", 2, "-o", out2, "--checkpoint", ckpt) == 0
    np.testing.assert_array_equal(load_mesh(out2 / "interp_00.ply").faces, load_mesh(box).faces)


def one_error_line(capsys, command: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"ud2e {command}: error:"), err
    return err[0]


@pytest.mark.parametrize(
    "case, match",
    [
        ("k0", "-k must be >= 1"),
        ("empty", "holds no meshes"),
        ("garbage", "cannot read mesh"),
        ("no_ckpt", "does not exist"),
    ],
)
def test_retrieve_bad_input_exits_2(files, tmp_path, capsys, case, match):
    root, ckpt = files
    query, cands, k = root / "query.ply", root / "cands", 2
    if case == "k0":
        k = 0
    elif case == "empty":
        cands = root / "empty"
    elif case == "garbage":
        query = root / "garbage.ply"
    else:
        ckpt = tmp_path / "missing.pt"
    code = run_cli("retrieve", query, "--candidates", cands, "-k", k, "-o", tmp_path / "o", "--checkpoint", ckpt)
    assert code == 2
    assert match in one_error_line(capsys, "retrieve")


@pytest.mark.parametrize("command", ["transfer", "interpolate", "retrieve"])
def test_a_folder_with_files_is_refused_and_overwrite_keeps_the_users_own(files, tmp_path, capsys, command):
    root, ckpt = files
    shape = root / "query.ply"
    argv = {"transfer": [shape, shape, shape], "interpolate": [shape, shape, "--steps", 2],
            "retrieve": [shape, "--candidates", root / "cands", "-k", 1]}[command]
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert run_cli(command, *argv, "-o", out, "--checkpoint", ckpt) == 2
    assert "--overwrite" in one_error_line(capsys, command)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]  # refused before any work: nothing written
    assert run_cli(command, *argv, "-o", out, "--checkpoint", ckpt, "--overwrite") == 0
    assert (out / "notes.txt").read_text() == "mine" and len(list(out.iterdir())) > 1


def test_transfer_and_interpolate_bad_input_exit_2(files, tmp_path, capsys):
    root, ckpt = files
    good = root / "query.ply"
    assert run_cli("transfer", good, root / "garbage.ply", good, "-o", tmp_path, "--checkpoint", ckpt) == 2
    assert "cannot read mesh" in one_error_line(capsys, "transfer")
    assert run_cli("transfer", good, good, good, "-o", tmp_path, "--checkpoint", tmp_path / "nope.pt") == 2
    assert "does not exist" in one_error_line(capsys, "transfer")
    assert run_cli("interpolate", good, good, "--steps", 1, "-o", tmp_path, "--checkpoint", ckpt) == 2
    assert "--steps must be >= 2" in one_error_line(capsys, "interpolate")
    assert run_cli("interpolate", good, root / "missing.ply", "-o", tmp_path, "--checkpoint", ckpt) == 2
    assert "cannot read mesh" in one_error_line(capsys, "interpolate")


def test_default_checkpoint_is_used_or_required(files, tmp_path, capsys, monkeypatch):
    import ud2e.match.matcher

    root, ckpt = files
    good = root / "query.ply"
    monkeypatch.setattr(ud2e.match.matcher, "default_checkpoint", lambda: tmp_path / "not_bundled.pt")
    assert run_cli("transfer", good, good, good, "-o", tmp_path / "a") == 2
    assert "pass --checkpoint" in one_error_line(capsys, "transfer")
    monkeypatch.setattr(ud2e.match.matcher, "default_checkpoint", lambda: ckpt)
    assert run_cli("transfer", good, good, good, "-o", tmp_path / "b") == 0
    assert (tmp_path / "b" / "B1.ply").is_file()


def test_retrieve_skips_a_bad_candidate_with_a_warning(files, tmp_path, capsys):
    """Before: one unreadable candidate aborted the whole retrieval."""
    root, ckpt = files
    cands = tmp_path / "cands"
    cands.mkdir()
    for path in (root / "cands").iterdir():
        (cands / path.name).write_bytes(path.read_bytes())
    (cands / "broken.ply").write_bytes(b"ply\nthis is not a mesh\n")
    out = tmp_path / "ret"
    assert run_cli("retrieve", root / "query.ply", "--candidates", cands, "-k", 2, "-o", out, "--checkpoint",
                   ckpt) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if "ud2e retrieve:" in line]  # not the bar
    assert len(err) == 1 and err[0].startswith("ud2e retrieve: warning: skipped candidate ")
    report = json.loads((out / "retrieval.json").read_text())
    assert report["num_candidates"] == 4 and len(report["skipped"]) == 1
    assert report["results"][0]["name"] == "sphere"


def test_latent_commands_check_the_output_before_any_work(files, tmp_path, capsys):
    """Before: -o below a regular file raised FileExistsError (interpolate) after the computation."""
    root, ckpt = files
    (tmp_path / "file").write_text("in the way")
    good = root / "query.ply"
    for argv in (("interpolate", good, good), ("transfer", good, good, good),
                 ("retrieve", good, "--candidates", root / "cands")):
        assert run_cli(*argv, "-o", tmp_path / "file" / "out", "--checkpoint", ckpt) == 2
        assert "is a file, not a folder" in one_error_line(capsys, argv[0])
    assert (tmp_path / "file").read_text() == "in the way"
