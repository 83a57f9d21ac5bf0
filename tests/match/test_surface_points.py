"""`MatchResult.surface_points` and correspondence_points.npz: a self-match lands on the vertices themselves,
the points follow the map (not the nearest surface), the file round-trips, and a point-cloud target says no."""

import json

import numpy as np
import pytest
import torch
import trimesh

from ud2e.match.matcher import Matcher, MatchResult
from ud2e.match.options import MatchOptions
from ud2e.mesh.io import Mesh, save_mesh
from ud2e.nn.model import UD2ENet
from tests.synthetic_pairs import match_config

TINY = match_config(decimate_to=300)
NETWORK_ONLY = MatchOptions(spectral_k=0, picture=False)


@pytest.fixture(scope="module")
def matcher():
    torch.manual_seed(0)
    return Matcher(UD2ENet(TINY.model), TINY)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """An icosphere (642 vertices), a stretched copy and the copy's vertices as a point cloud."""
    root = tmp_path_factory.mktemp("surface_points")
    sphere = trimesh.creation.icosphere(subdivisions=3)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    save_mesh(root / "source.ply", verts, faces)
    save_mesh(root / "target.ply", verts * [1.0, 1.3, 0.8] + [0.5, 0.0, 0.2], faces)
    save_mesh(root / "points.ply", verts * [1.0, 1.3, 0.8], np.zeros((0, 3), dtype=np.int64))
    return root, verts, faces


def test_a_mesh_matched_onto_itself_lands_on_its_own_vertices(matcher, files):
    root, verts, faces = files
    result = matcher.match(root / "source.ply", root / "source.ply", NETWORK_ONLY)
    np.testing.assert_array_equal(result.correspondence, np.arange(len(verts)))  # the identity map
    found = result.surface_points
    assert found.face.shape == (len(verts),) and found.face.dtype == np.int64
    np.testing.assert_allclose(found.points, verts, atol=1e-6)
    np.testing.assert_array_equal(faces[found.face, found.barycentric.argmax(axis=1)], np.arange(len(verts)))
    assert found.barycentric.max(axis=1).min() > 1 - 1e-5  # one-hot, up to the network's float32
    assert result.surface_points is found  # computed once


def test_an_exact_identity_result_is_one_hot():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    mesh = Mesh(np.asarray(sphere.vertices), np.asarray(sphere.faces))
    result = MatchResult(mesh, mesh, mesh.verts.copy(), np.arange(len(mesh.verts)), {})
    found = result.surface_points
    np.testing.assert_array_equal(found.points, mesh.verts)
    assert np.all(np.sort(found.barycentric, axis=1) == [0.0, 0.0, 1.0])


def test_the_points_follow_the_map_not_the_nearest_surface():
    """Two sheets 0.1 apart; every source vertex is mapped to the lower sheet but deformed to just under the
    upper one: each point lands on the lower sheet, under its deformed position."""
    from tests.mesh.test_surface_points import grid

    lower, faces = grid(5, 5)
    target = Mesh(np.concatenate([lower, lower + [0, 0, 0.1]]), np.concatenate([faces, faces + len(lower)]))
    source = Mesh(lower, faces)
    deformed = lower + [0.2, 0.3, 0.09]
    result = MatchResult(source, target, deformed, np.arange(len(lower)), {})
    found = result.surface_points
    assert (found.face < len(faces)).all()
    inside = (deformed[:, 0] <= 4) & (deformed[:, 1] <= 4)  # the others land on the sheet's edge
    np.testing.assert_allclose(found.points[inside], deformed[inside] * [1, 1, 0], atol=1e-12)
    assert (found.barycentric >= 0).all() and np.allclose(found.barycentric.sum(axis=1), 1.0)


def test_a_point_cloud_target_has_no_surface_points(matcher, files, tmp_path):
    root, _, _ = files
    result = matcher.match(root / "source.ply", root / "points.ply", NETWORK_ONLY)
    with pytest.raises(ValueError, match=r"target is a point cloud \(642 points\)"):
        result.surface_points
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="target is a point cloud"):
        result.save(out, picture=False, surface_points=True)
    assert not out.exists()  # nothing written
    result.save(out, picture=False)  # the other outputs still are
    assert "correspondence_points.npz" not in json.loads((out / "report.json").read_text())["files"]


def test_the_file_round_trips_and_overwrite_removes_it_only_when_ud2e_wrote_it(matcher, files, tmp_path):
    root, _, _ = files
    result = matcher.match(root / "source.ply", root / "target.ply", NETWORK_ONLY)
    out = tmp_path / "out"
    result.save(out, picture=False, surface_points=True)
    with np.load(out / "correspondence_points.npz") as stored:
        assert set(stored.files) == {"face", "barycentric", "points"}
        assert stored["face"].dtype == np.int64
        for name, value in result.surface_points._asdict().items():
            np.testing.assert_array_equal(stored[name], value)
    report = json.loads((out / "report.json").read_text())
    assert "correspondence_points.npz" in report["files"] and report["timings_s"]["surface_points"] >= 0
    result.save(out, picture=False, overwrite=True)  # an earlier result's own file, not written again: removed
    assert not (out / "correspondence_points.npz").exists()
    assert "surface_points" not in json.loads((out / "report.json").read_text())["timings_s"]
    (out / "notes.txt").write_text("mine")
    result.save(out, picture=False, overwrite=True, surface_points=True)
    result.save(out, picture=False, overwrite=True)
    assert (out / "notes.txt").read_text() == "mine" and not (out / "correspondence_points.npz").exists()
