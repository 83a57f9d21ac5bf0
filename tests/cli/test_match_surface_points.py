"""`ud2e match --surface-points`: the file is written, listed in report.json and round-trips; a point-cloud
target and --pairs are refused in one line, exit 2, nothing written."""

import json

import numpy as np
import pytest
import torch
import trimesh

from ud2e.cli import main
from ud2e.core.checkpoint import save_checkpoint
from ud2e.mesh.io import load_mesh, save_mesh
from ud2e.nn.model import UD2ENet
from tests.synthetic_pairs import match_config

TINY = match_config(decimate_to=300)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("match_surface_points")
    torch.manual_seed(0)
    save_checkpoint(root / "tiny.pt", UD2ENet(TINY.model), None, 0, {}, TINY)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    save_mesh(root / "sphere.ply", verts, faces)
    save_mesh(root / "ellipsoid.off", verts * [1.0, 1.3, 0.8] + [0.5, 0.0, 0.2], faces)
    save_mesh(root / "points.ply", verts, np.zeros((0, 3), dtype=np.int64))
    return root


def _run(capsys, root, *argv):
    code = main(["match", *map(str, argv), "--checkpoint", str(root / "tiny.pt"), "--frame", "given",
                 "--network-only", "--no-picture", "--threads", "1"])
    captured = capsys.readouterr()
    return code, [line for line in captured.err.splitlines() if line.strip()]


def test_surface_points_are_written_and_round_trip(data, tmp_path, capsys):
    out = tmp_path / "out"
    code, err = _run(capsys, data, data / "sphere.ply", data / "ellipsoid.off", "-o", out, "--surface-points")
    assert (code, err) == (0, [])
    target = load_mesh(data / "ellipsoid.off")
    deformed = load_mesh(out / "deformed.ply").verts
    correspondence = np.loadtxt(out / "correspondence.txt", dtype=np.int64)
    with np.load(out / "correspondence_points.npz") as stored:
        face, bary, points = stored["face"], stored["barycentric"], stored["points"]
    assert face.shape == (len(deformed),) and face.dtype == np.int64 and bary.shape == points.shape == deformed.shape
    np.testing.assert_allclose(points, np.einsum("pk,pkd->pd", bary, target.verts[target.faces[face]]), atol=1e-12)
    assert (bary >= 0).all() and np.allclose(bary.sum(axis=1), 1.0)
    # each point lies on a triangle within two rings of its mapped vertex: no farther from it than two of
    # the target's longest edges
    edges = target.verts[target.faces] - target.verts[target.faces[:, [1, 2, 0]]]
    longest = np.linalg.norm(edges, axis=2).max()
    assert np.linalg.norm(points - target.verts[correspondence], axis=1).max() <= 2 * longest + 1e-9
    # the closest point in the two rings is no farther from the deformed vertex (float32 in deformed.ply)
    # than the mapped vertex itself
    gap = np.linalg.norm(points - deformed, axis=1)
    assert (gap <= np.linalg.norm(target.verts[correspondence] - deformed, axis=1) + 1e-6).all()
    report = json.loads((out / "report.json").read_text())
    assert "correspondence_points.npz" in report["files"]


def test_without_the_flag_no_file(data, tmp_path, capsys):
    out = tmp_path / "out"
    code, _ = _run(capsys, data, data / "sphere.ply", data / "ellipsoid.off", "-o", out)
    assert code == 0 and not (out / "correspondence_points.npz").exists()


def test_a_point_cloud_target_is_refused_in_one_line(data, tmp_path, capsys):
    out = tmp_path / "out"
    code, err = _run(capsys, data, data / "sphere.ply", data / "points.ply", "-o", out, "--surface-points",
                     "--quiet")  # no warnings: the error alone
    assert code == 2 and not out.exists()
    assert len(err) == 1 and "--surface-points needs a target mesh with faces" in err[0]
    assert "points.ply is a point cloud (642 points)" in err[0]


def test_pairs_are_refused_before_any_work(data, tmp_path, capsys):
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{data / 'sphere.ply'} {data / 'ellipsoid.off'}\n")
    out = tmp_path / "out"
    code, err = _run(capsys, data, "--pairs", pairs, "-o", out, "--surface-points")
    assert code == 2 and not out.exists()
    assert len(err) == 1 and "--surface-points" in err[0] and "--pairs" in err[0]
