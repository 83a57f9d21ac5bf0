"""`ud2e match` on the inputs and mistakes real users bring (issue 12): each gets a right result or a clear warning.

The body stand-in is a capsule 1.7 m tall standing along +Y (the network's frame). The checkpoint is an
untrained tiny network, which predicts the identity deformation, so every right answer is known: a shape
matched onto a copy of itself in any units or frame maps every vertex onto its own copy.
"""

import json

import numpy as np
import pytest
import torch
import trimesh

from ud2e.cli import main
from ud2e.core.checkpoint import save_checkpoint
from ud2e.mesh.frame import up_axis_rotation
from ud2e.mesh.io import load_mesh, save_mesh
from ud2e.nn.model import UD2ENet
from tests.synthetic_pairs import match_config

TINY = match_config(decimate_to=300)


def _body() -> tuple[np.ndarray, np.ndarray]:
    capsule = trimesh.creation.capsule(height=1.3, radius=0.2, count=[16, 16])
    verts = np.asarray(capsule.vertices)[:, [0, 2, 1]] * [1.0, 1.0, -1.0]  # stood up along +Y, height 1.7
    verts = verts * [1.2, 1.0, 0.8] + [0.0, 0.85, 0.0]  # wider than deep, feet at y = 0
    return verts, np.asarray(capsule.faces)[:, [0, 2, 1]]  # the swap mirrored it: flip the winding back


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("real")
    torch.manual_seed(0)
    save_checkpoint(root / "tiny.pt", UD2ENet(TINY.model), None, 0, {}, TINY)
    verts, faces = _body()
    save_mesh(root / "body.ply", verts, faces)
    save_mesh(root / "body.obj", verts, faces)
    save_mesh(root / "body_mm.ply", verts * 1000.0, faces)
    save_mesh(root / "body_zup.ply", verts @ up_axis_rotation("z"), faces)  # file frame: Z up, facing -Y
    save_mesh(root / "body_turned.ply", verts[:, [2, 1, 0]] * [1, 1, -1], faces)  # facing +X
    trimesh.Trimesh(verts, faces, process=False).export(root / "body.stl")
    save_mesh(root / "soup.ply", verts[faces].reshape(-1, 3), np.arange(faces.size).reshape(-1, 3))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.15)
    scene_verts = np.concatenate([verts, np.asarray(ball.vertices) + [0.9, 0.4, 0.0]])
    save_mesh(root / "body_and_ball.ply", scene_verts, np.concatenate([faces, np.asarray(ball.faces) + len(verts)]))
    return root, verts, faces


def _run(capsys, *argv):
    code = main(["match", "--frame", "given", *map(str, argv), "--threads", "1"])  # a capsule, not a body
    captured = capsys.readouterr()
    return code, captured.out, [line for line in captured.err.splitlines() if line.strip()]


def _match(capsys, data, source, target, out, *extra):
    root = data[0]
    return _run(capsys, root / source, root / target, "-o", out, "--checkpoint", root / "tiny.pt", "--no-picture",
                *extra)


def _own_copy_share(correspondence: np.ndarray) -> float:
    return float(np.mean(correspondence == np.arange(len(correspondence))))


# ------------------------------------------------------------------------------------------- formats and units


def test_stl_corners_are_merged_into_the_body_and_the_output_is_stl(data, tmp_path, capsys):
    """Before: 41,328 loose vertices from a FAUST STL; here 3F corners instead of V vertices."""
    root, verts, faces = data
    code, _, err = _match(capsys, data, "body.stl", "body.ply", tmp_path / "out")
    assert code == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["vertices"]["source"] == len(verts)  # not 3 * len(faces)
    assert any("merged" in line and "order of first appearance" in line for line in err)
    # the documented order: merged vertices in order of first appearance over the file's triangles
    _, first = np.unique(faces.ravel(), return_index=True)
    order = faces.ravel()[np.sort(first)]
    corr = np.loadtxt(tmp_path / "out" / "correspondence.txt", dtype=np.int64)
    assert np.mean(corr == order) > 0.95  # each vertex onto its own copy in the PLY target
    deformed = load_mesh(tmp_path / "out" / "deformed.stl")  # the source's format
    assert len(deformed.verts) == len(verts) and len(deformed.faces) == len(faces)


def test_a_ply_soup_keeps_its_vertex_order_and_is_flagged(data, tmp_path, capsys):
    root, verts, faces = data
    code, _, err = _match(capsys, data, "soup.ply", "body.ply", tmp_path / "out")
    assert code == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["vertices"]["source"] == faces.size  # PLY keeps every stored vertex
    assert any("triangle soup" in line for line in err)
    # A soup has no usable eigenbasis: the default route says so and keeps the network's map.
    assert any("spectral refinement failed" in line and "network's map is kept" in line for line in err)
    assert "spectral" not in report and "fit" not in report


def test_a_source_in_metres_and_a_target_in_millimetres(data, tmp_path, capsys):
    """Before: one factor for the pair (the source's), so every vertex went to a handful of target vertices."""
    root, verts, _ = data
    code, _, err = _match(capsys, data, "body.ply", "body_mm.ply", tmp_path / "out")
    assert (code, err) == (0, [])
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["units"]["source_scale"] == 1.0 and report["units"]["target_scale"] < 0.01
    corr = np.loadtxt(tmp_path / "out" / "correspondence.txt", dtype=np.int64)
    assert report["vertices"]["distinct_target_vertices"] > 0.5 * len(verts)
    error_mm = np.linalg.norm(verts[corr] - verts, axis=1).mean() * 1000.0
    assert error_mm < 60.0  # a few cm on a 1.7 m body
    deformed = load_mesh(tmp_path / "out" / "deformed.ply").verts
    assert np.ptp(deformed[:, 1]) == pytest.approx(1700.0, rel=0.1)  # written in the target's units


def test_wrong_units_are_warned_about_and_quiet_silences_it(data, tmp_path, capsys):
    code, _, err = _match(capsys, data, "body.ply", "body_mm.ply", tmp_path / "loud", "--units", "m")
    assert code == 0
    assert any(line.startswith("ud2e match: warning: the source and the target differ 1000x in size with --units m")
               for line in err)
    code, _, err = _match(capsys, data, "body.ply", "body_mm.ply", tmp_path / "quiet", "--units", "m", "--quiet")
    assert (code, err) == (0, [])
    report = json.loads((tmp_path / "quiet" / "report.json").read_text())
    assert any(w.startswith("the source and the target differ") for w in report["warnings"])
    code, _, err = _match(capsys, data, "body.ply", "body_mm.ply", tmp_path / "auto")  # --units auto: each its own
    assert code == 0 and not any("differ" in line and "in size" in line for line in err)


def test_a_z_up_target_is_flagged_and_matched_with_target_up_axis(data, tmp_path, capsys):
    """Before: 47 cm of error on a Z-up FAUST target, with no warning."""
    root, verts, _ = data
    code, _, err = _match(capsys, data, "body.ply", "body_zup.ply", tmp_path / "plain")
    assert code == 0
    upright = [line for line in err if "not upright" in line]
    assert len(upright) == 1 and "target" in upright[0] and "--target-up-axis z" in upright[0]
    code, _, err = _match(capsys, data, "body.ply", "body_zup.ply", tmp_path / "zup", "--target-up-axis", "z")
    assert (code, err) == (0, [])
    corr = np.loadtxt(tmp_path / "zup" / "correspondence.txt", dtype=np.int64)
    assert _own_copy_share(corr) > 0.95
    deformed = load_mesh(tmp_path / "zup" / "deformed.ply").verts  # in the target's own (Z-up) frame
    np.testing.assert_allclose(deformed, verts @ up_axis_rotation("z"), atol=5e-3)


def test_both_inputs_z_up_with_up_axis(data, tmp_path, capsys):
    code, _, err = _match(capsys, data, "body_zup.ply", "body_zup.ply", tmp_path / "out", "--up-axis", "z")
    assert (code, err) == (0, [])
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["frame"]["source_up_axis"] == report["frame"]["target_up_axis"] == "z"


def test_a_turned_body_is_warned_about(data, tmp_path, capsys):
    code, _, err = _match(capsys, data, "body.ply", "body_turned.ply", tmp_path / "out")
    assert code == 0
    assert len(err) == 1 and "deeper along Z than wide along X" in err[0] and "facing +Z" in err[0]


def test_the_frame_checks_follow_who_chose_the_frame(data, tmp_path, capsys):
    """The estimator chose the turn: no chest test (it takes arms held forward for a turned body). An up axis the
    caller gave is still checked: a Z-up target said to be Y up is flagged."""
    code, _, err = _match(capsys, data, "body.ply", "body_turned.ply", tmp_path / "estimated", "--frame", "estimate")
    assert code == 0 and not any("deeper along Z" in line for line in err)
    code, _, err = _match(capsys, data, "body.ply", "body_zup.ply", tmp_path / "up", "--frame", "estimate",
                          "--target-up-axis", "y")
    assert code == 0, err
    assert sum("not upright" in line and "--target-up-axis" in line for line in err) == 1, err


def test_a_stray_object_beside_the_body_is_warned_about(data, tmp_path, capsys):
    code, _, err = _match(capsys, data, "body_and_ball.ply", "body.ply", tmp_path / "out")
    assert code == 0
    stray = [line for line in err if "separate part of 162 vertices" in line]
    assert len(stray) == 1 and "extra object" in stray[0]
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert any("separate part" in w for w in report["warnings"])


def test_format_and_npy_options(data, tmp_path, capsys):
    root, verts, _ = data
    assert _match(capsys, data, "body.obj", "body.ply", tmp_path / "obj")[0] == 0
    assert (tmp_path / "obj" / "deformed.obj").is_file()  # the source's format by default
    assert _match(capsys, data, "body.obj", "body.ply", tmp_path / "off", "--format", "off", "--npy")[0] == 0
    names = sorted(p.name for p in (tmp_path / "off").iterdir())
    assert names == ["correspondence.npy", "correspondence.txt", "deformed.off", "report.json"]
    np.testing.assert_array_equal(np.load(tmp_path / "off" / "correspondence.npy"),
                                  np.loadtxt(tmp_path / "off" / "correspondence.txt", dtype=np.int64))
