"""Tests of ud2e.match (the library behind `ud2e match`): units, closest points, template composition, writing."""

import json

import numpy as np
import pytest
import torch
import trimesh

from ud2e.checkpoint import save_checkpoint
from ud2e.config import GeometryConfig, ModelConfig, RunConfig
from ud2e.match import (
    MatchOptions,
    Matcher,
    _closest_points_on_mesh,
    check_result_folder,
    default_checkpoint,
    human_scale,
    write_match_result,
)
from ud2e.mesh.decimate import decimate_mesh
from ud2e.mesh.io import save_mesh
from ud2e.nn.model import UD2ENet

TINY = RunConfig(
    name="tiny",
    model=ModelConfig(
        channels=(8, 8, 8, 8), global_dim=16, canonical_dim=4, intrinsic_hidden=16, extrinsic_hidden=(16, 16),
        decoder_channels=8, head_hidden=8,
    ),
    geometry=GeometryConfig(decimate_to=300),
)


@pytest.fixture(scope="module")
def matcher():
    torch.manual_seed(0)
    return Matcher(UD2ENet(TINY.model), TINY)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """An icosphere source (642 vertices, radius 1: rescaled) and a stretched, moved copy as target."""
    root = tmp_path_factory.mktemp("meshes")
    sphere = trimesh.creation.icosphere(subdivisions=3)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    save_mesh(root / "source.ply", verts, faces)
    save_mesh(root / "target.ply", verts * [1.0, 1.3, 0.8] + [0.5, 0.0, 0.2], faces)
    save_mesh(root / "target_points.ply", verts * [1.0, 1.3, 0.8], np.zeros((0, 3), dtype=np.int64))
    save_mesh(root / "source_points.ply", verts, np.zeros((0, 3), dtype=np.int64))
    return root, verts, faces


def _center(verts, faces, scale):
    decimated = decimate_mesh(verts * scale, faces, target_verts=TINY.geometry.decimate_to)
    return decimated.verts.mean(axis=0) / scale


def test_default_checkpoint_is_the_bundled_asset():
    path = default_checkpoint()
    assert path.parts[-3:] == ("ud2e", "assets", "ud2e_synth_cpu.pt")


def test_human_scale():
    box = np.array([[0.0, 0.0, 0.0], [0.5, 1.7, 0.3]])
    assert human_scale(box) == 1.0
    assert human_scale(box * 1000.0) == pytest.approx(1.9 / (1000.0 * np.linalg.norm([0.5, 1.7, 0.3])))
    assert human_scale(box * 0.1) == pytest.approx(1.9 / (0.1 * np.linalg.norm([0.5, 1.7, 0.3])))
    with pytest.raises(ValueError, match="zero size"):
        human_scale(np.zeros((4, 3)))


def test_closest_points_match_a_brute_force_search():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    points = np.random.default_rng(0).normal(size=(200, 3)) * 0.7
    face, bary = _closest_points_on_mesh(points, verts, faces)
    found = np.einsum("pk,pkd->pd", bary, verts[faces[face]])
    # Naive reference: the closest point on every triangle, the nearest kept.
    triangles = verts[faces]
    best = np.empty(len(points))
    for i, p in enumerate(points):
        closest = trimesh.triangles.closest_point(triangles, np.repeat(p[None], len(faces), axis=0))
        best[i] = np.sqrt(((closest - p) ** 2).sum(axis=1).min())
    np.testing.assert_allclose(np.linalg.norm(found - points, axis=1), best, atol=1e-9)
    assert (bary > -1e-9).all() and np.allclose(bary.sum(axis=1), 1.0)


def test_identity_model_moves_the_centred_source_to_the_target_centre(matcher, files):
    root, verts, faces = files
    result = matcher.match(root / "source.ply", root / "target.ply")
    scale = result.report["units"]["unit_scale"]
    assert result.report["units"]["rescaled"] and scale == pytest.approx(1.9 / np.linalg.norm(np.ptp(verts, 0)))
    target = verts * [1.0, 1.3, 0.8] + [0.5, 0.0, 0.2]
    expected = verts - _center(verts, faces, scale) + _center(target, faces, scale)
    np.testing.assert_allclose(result.deformed, expected, atol=1e-5)
    assert result.report["chamfer"]["after"] == pytest.approx(result.report["chamfer"]["before"], rel=1e-4)
    network = result.report["stages"]["source->target"]["network"]
    assert network["chamfer_after"] == pytest.approx(network["chamfer_before"], rel=1e-5)
    nearest = np.argmin(((result.deformed[:, None] - target[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(result.correspondence, nearest)


def test_template_equal_to_the_source_gives_the_direct_match(matcher, files):
    """Identity model, template = source: template->source is the identity, so the composition is direct."""
    root, _, _ = files
    direct = matcher.match(root / "source.ply", root / "target.ply")
    composed = matcher.match(root / "source.ply", root / "target.ply", MatchOptions(template=root / "source.ply"))
    np.testing.assert_allclose(composed.deformed, direct.deformed, atol=1e-5)
    np.testing.assert_array_equal(composed.correspondence, direct.correspondence)
    assert set(composed.report["stages"]) == {"template->source", "template->target"}
    assert composed.report["template"]["vertices"] == 642


def test_point_cloud_target_uses_a_knn_graph(matcher, files):
    root, verts, _ = files
    result = matcher.match(root / "source.ply", root / "target_points.ply", MatchOptions(refine_steps=3))
    assert result.report["target_is_point_cloud"]
    assert result.deformed.shape == verts.shape
    assert result.report["vertices"]["target_decimated"] == 300  # farthest-point subsample
    assert any("point cloud" in w for w in result.report["warnings"])


def test_point_cloud_source_and_template_are_refused(matcher, files):
    root, _, _ = files
    with pytest.raises(ValueError, match="source .* is a point cloud"):
        matcher.match(root / "source_points.ply", root / "target.ply")
    with pytest.raises(ValueError, match="template .* is a point cloud"):
        matcher.match(root / "source.ply", root / "target.ply", MatchOptions(template=root / "source_points.ply"))


def test_checkpoint_round_trip_and_errors(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "tiny.pt"
    save_checkpoint(path, UD2ENet(TINY.model), None, 0, {}, TINY)
    loaded = Matcher.from_checkpoint(path)
    assert loaded.config.name == "tiny" and loaded.checkpoint == path
    with pytest.raises(ValueError, match="does not exist"):
        Matcher.from_checkpoint(tmp_path / "missing.pt")
    other = RunConfig(name="tiny", model=ModelConfig(channels=(4, 4, 4, 4), global_dim=8), geometry=TINY.geometry)
    save_checkpoint(tmp_path / "mismatch.pt", UD2ENet(TINY.model), None, 0, {}, other)
    with pytest.raises(ValueError, match="does not fit its own config"):
        Matcher.from_checkpoint(tmp_path / "mismatch.pt")


def test_write_replaces_a_result_only_when_complete(matcher, files, tmp_path, monkeypatch):
    root, verts, faces = files
    result = matcher.match(root / "source.ply", root / "target.ply")
    out = tmp_path / "result"
    write_match_result(result, out, picture=False)
    first = (out / "report.json").read_text()
    assert json.loads(first)["timings_s"]["picture"] == 0.0

    import ud2e.match as match_module

    def broken(*args, **kwargs):
        raise ValueError("disk full")

    monkeypatch.setattr(match_module.np, "savetxt", broken)
    with pytest.raises(ValueError, match="disk full"):
        write_match_result(result, out, picture=False)
    monkeypatch.undo()
    assert (out / "report.json").read_text() == first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result"]  # no temporary folder left

    write_match_result(result, out, picture=False)  # an earlier result is replaced
    assert sorted(p.name for p in out.iterdir()) == ["correspondence.txt", "deformed.ply", "report.json"]
    (tmp_path / "precious").mkdir()
    (tmp_path / "precious" / "notes.txt").write_text("keep me")
    with pytest.raises(ValueError, match="not a ud2e match result"):
        check_result_folder(tmp_path / "precious")
    with pytest.raises(ValueError, match="not a ud2e match result"):
        write_match_result(result, tmp_path / "precious", picture=False)
    assert (tmp_path / "precious" / "notes.txt").read_text() == "keep me"
