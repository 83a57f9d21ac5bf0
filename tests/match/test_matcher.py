"""Tests of ud2e.match.matcher (the library behind `ud2e match`): units, closest points, template composition, writing."""

import json

import numpy as np
import pytest
import torch
import trimesh

from ud2e.config import ModelConfig, RunConfig
from ud2e.core.checkpoint import save_checkpoint
from ud2e.core.route import ORIENTATION_DOUBT, _orientation_warnings
from ud2e.match.files import write_match_result
from ud2e.match.matcher import Matcher, default_checkpoint
from ud2e.match.options import MatchOptions
from ud2e.mesh.closest import closest_points_on_mesh
from ud2e.mesh.decimate import decimate_mesh
from ud2e.mesh.frame import human_scale
from ud2e.mesh.io import save_mesh
from ud2e.nn.model import UD2ENet
from tests.mesh.test_zoomout import bumpy_body
from tests.synthetic_pairs import match_config

TINY = match_config(decimate_to=300)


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
    face, bary = closest_points_on_mesh(points, verts, faces)
    found = np.einsum("pk,pkd->pd", bary, verts[faces[face]])
    # Naive reference: the closest point on every triangle, the nearest kept.
    triangles = verts[faces]
    best = np.empty(len(points))
    for i, p in enumerate(points):
        closest = trimesh.triangles.closest_point(triangles, np.repeat(p[None], len(faces), axis=0))
        best[i] = np.sqrt(((closest - p) ** 2).sum(axis=1).min())
    np.testing.assert_allclose(np.linalg.norm(found - points, axis=1), best, atol=1e-9)
    assert (bary > -1e-9).all() and np.allclose(bary.sum(axis=1), 1.0)


NETWORK_ONLY = MatchOptions(spectral_k=0)


def test_identity_model_moves_the_centred_source_to_the_target_centre(matcher, files):
    root, verts, faces = files
    result = matcher.match(root / "source.ply", root / "target.ply", NETWORK_ONLY)
    units = result.report["units"]
    target = verts * [1.0, 1.3, 0.8] + [0.5, 0.0, 0.2]
    s, t = units["source_scale"], units["target_scale"]  # each input scaled on its own
    assert units["rescaled"] and s == pytest.approx(1.9 / np.linalg.norm(np.ptp(verts, 0)))
    assert t == pytest.approx(1.9 / np.linalg.norm(np.ptp(target, 0)))
    # the identity deformation, in the target's units: the source resized by s / t, moved to the target's centre
    expected = (s / t) * (verts - _center(verts, faces, s)) + _center(target, faces, t)
    np.testing.assert_allclose(result.deformed, expected, atol=1e-5)
    assert result.report["chamfer"]["after"] == pytest.approx(result.report["chamfer"]["before"], rel=1e-4)
    network = result.report["stages"]["source->target"]["network"]
    assert network["chamfer_after"] == pytest.approx(network["chamfer_before"], rel=1e-5)
    nearest = np.argmin(((result.deformed[:, None] - target[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(result.correspondence, nearest)


def test_template_equal_to_the_source_gives_the_direct_match(matcher, files):
    """Identity model, template = source: template->source is the identity, so the composition is direct."""
    root, _, _ = files
    direct = matcher.match(root / "source.ply", root / "target.ply", NETWORK_ONLY)
    composed = matcher.match(root / "source.ply", root / "target.ply",
                             MatchOptions(template=root / "source.ply", spectral_k=0))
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


def test_write_refuses_an_earlier_result_unless_overwrite_and_keeps_other_files(matcher, files, tmp_path, monkeypatch):
    root, verts, faces = files
    result = matcher.match(root / "source.ply", root / "target.ply")
    out = tmp_path / "result"
    write_match_result(result, out, picture=False)
    first = (out / "report.json").read_text()
    assert json.loads(first)["timings_s"]["picture"] == 0.0
    assert json.loads(first)["files"] == ["deformed.ply", "correspondence.txt", "report.json"]

    with pytest.raises(ValueError, match="already holds files .* --overwrite"):
        write_match_result(result, out, picture=False)
    (out / "notes.txt").write_text("keep me")

    import ud2e.match.files as match_files

    def broken(*args, **kwargs):
        raise ValueError("disk full")

    monkeypatch.setattr(match_files.np, "savetxt", broken)
    with pytest.raises(ValueError, match="disk full"):
        write_match_result(result, out, picture=False, overwrite=True)
    monkeypatch.undo()
    assert (out / "report.json").read_text() == first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result"]  # no temporary folder left
    assert sorted(p.name for p in out.iterdir()) == ["correspondence.txt", "deformed.ply", "notes.txt", "report.json"]

    result.save(out, picture=False, overwrite=True, mesh_format="obj", npy=True)  # an earlier result is replaced
    names = sorted(p.name for p in out.iterdir())
    assert names == ["correspondence.npy", "correspondence.txt", "deformed.obj", "notes.txt", "report.json"]
    assert (out / "notes.txt").read_text() == "keep me"  # never a file ud2e did not write
    np.testing.assert_array_equal(np.load(out / "correspondence.npy"), result.correspondence)


def test_match_accepts_paths_trimesh_objects_and_arrays(matcher, files):
    """Before: anything but a path raised TypeError."""
    root, verts, faces = files
    target = verts * [1.0, 1.3, 0.8] + [0.5, 0.0, 0.2]
    by_path = matcher.match(root / "source.ply", root / "target.ply")
    for source, tgt in ((trimesh.Trimesh(verts, faces, process=False), (target, faces)),
                        ((verts, faces), trimesh.Trimesh(target, faces, process=False))):
        result = matcher.match(source, tgt)
        np.testing.assert_allclose(result.deformed, by_path.deformed, atol=1e-9)
        np.testing.assert_array_equal(result.correspondence, by_path.correspondence)
        assert result.report["source_format"] is None and "vertices)" in result.report["source"]
    cloud = matcher.match((verts, faces), target)  # a (W, 3) array is a point cloud target
    assert cloud.report["target_is_point_cloud"]
    with pytest.raises(TypeError, match="the source must be a file path, a trimesh.Trimesh"):
        matcher.match(42, root / "target.ply")


def test_target_to_source_map_and_attribute_transfer(matcher, files, tmp_path):
    root, verts, faces = files
    result = matcher.match(root / "source.ply", root / "target.ply")
    assert result.target_to_source.shape == (len(verts),)
    nearest = np.argmin(((result.target.verts[:, None] - result.deformed[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(result.target_to_source, nearest)  # naive O(VW) reference
    labels = np.arange(len(verts)) % 7
    np.testing.assert_array_equal(result.to_source(labels), labels[result.correspondence])
    uvs = np.random.default_rng(0).random((len(verts), 2))
    np.testing.assert_array_equal(result.to_target(uvs), uvs[result.target_to_source])
    with pytest.raises(ValueError, match="target values has 3 rows"):
        result.to_source(np.zeros(3))
    folder = result.save(tmp_path / "saved", picture=False)
    assert sorted(p.name for p in folder.iterdir()) == ["correspondence.txt", "deformed.ply", "report.json"]


def test_a_deformation_worse_than_the_start_and_a_collapsed_map_are_warned_about():
    from ud2e.match.report import map_warnings as _map_warnings

    target = np.random.default_rng(0).random((100, 3))
    fine = _map_warnings({"before": 1.0, "after": 0.5}, np.arange(100), target, False)
    assert fine == []
    worse = _map_warnings({"before": 1.0, "after": 2.0}, np.arange(100), target, False)
    assert len(worse) == 1 and worse[0].startswith("the deformation made the Chamfer distance worse")
    collapsed = _map_warnings({"before": 1.0, "after": 1.0}, np.zeros(100, dtype=np.int64), target, False)
    assert len(collapsed) == 1 and "only 1 distinct target vertices of 100" in collapsed[0]
    partial = _map_warnings({"before": 1.0, "after": 2.0, "one_sided_before": 1.0, "one_sided_after": 0.1},
                            np.arange(100), target, True)
    assert partial == []  # with --partial the one-sided distance is what the match minimizes


def test_spectral_refinement_gives_both_maps_and_warns_about_a_reversed_orientation(matcher):
    """Onto itself the identity seed stays the identity, both ways; a map that keeps the orientation poorly (a
    turned, mirrored or wrong one) is warned about."""
    verts, faces, _ = bumpy_body(3)  # no symmetry, so no repeated eigenvalues
    same = matcher.match((verts, faces), (verts, faces), MatchOptions(spectral_k=16, spectral_samples=150))
    every = np.arange(len(verts))
    np.testing.assert_array_equal(same.correspondence, every)
    np.testing.assert_array_equal(same.target_to_source, every)
    assert same.report["spectral"]["orientation_score"] == pytest.approx(1.0)
    assert not any("orientation" in w for w in same.report["warnings"])
    assert _orientation_warnings({"orientation_score": 0.7}) == []
    assert _orientation_warnings({"orientation_score": None}) == []
    assert _orientation_warnings({"orientation_score": ORIENTATION_DOUBT}) == []
    (line,) = _orientation_warnings({"orientation_score": 0.3})  # below the doubt threshold (0.6)
    assert "score +0.30" in line and "may be wrong" in line and "match.png" in line
    assert "--turns" not in line  # it breaks right maps of upright bodies: not advice for every doubtful map
    with pytest.raises(ValueError, match="spectral_k"):
        MatchOptions(spectral_k=2)


def test_spectral_refinement_of_large_inputs_runs_between_the_decimations(matcher, monkeypatch):
    """Above the size limit the refinement maps decimated meshes and reads the map at full resolution near
    where the decimated map puts each vertex; a shape onto itself then maps (almost) every vertex to itself."""
    import ud2e.core.spectrum

    monkeypatch.setattr(ud2e.core.spectrum, "SPECTRAL_FULL_RESOLUTION", 500)
    sphere = trimesh.creation.icosphere(subdivisions=3)  # 642 vertices, decimated to 300
    verts, faces = np.asarray(sphere.vertices) * [0.3, 0.9, 0.2], np.asarray(sphere.faces)
    result = matcher.match((verts, faces), (verts, faces), MatchOptions(spectral_k=16, spectral_samples=150))
    assert result.report["spectral"]["resolution"].startswith("decimated")
    edge = np.linalg.norm(verts[faces[:, 0]] - verts[faces[:, 1]], axis=1).mean()
    assert np.linalg.norm(verts[result.correspondence] - verts, axis=1).mean() < 0.5 * edge
    assert np.linalg.norm(verts[result.target_to_source] - verts, axis=1).mean() < 0.5 * edge
    # read at full resolution: it reaches the full mesh's vertices, not only the 300 nearest the decimated ones
    assert len(np.unique(result.correspondence)) > 0.8 * len(verts)
    assert len(np.unique(result.target_to_source)) > 0.8 * len(verts)
    assert not any("degenerate" in w or "may be wrong" in w for w in result.report["warnings"])


@pytest.mark.parametrize("changes, flag", [
    ({"adapt_steps": -1}, "--adapt"), ({"latent_steps": -2}, "--latent-steps"), ({"refine_steps": -1}, "--refine"),
    ({"adapt_lr": 0.0}, "--adapt-lr"), ({"latent_lr": -1.0}, "--latent-lr"), ({"refine_lr": float("nan")}, "--refine-lr"),
    ({"arap_weight": -1.0}, "--arap-weight"), ({"spectral_k": 3}, "--spectral"), ({"spectral_samples": 5}, "--spectral-samples"),
    ({"spectral_k": 80, "spectral_samples": 50}, "--spectral-samples"), ({"turns": 0}, "--turns"),
    ({"turns": 4, "spectral_k": 0}, "--turns"), ({"spectral_anchor": -1.0}, "--spectral-anchor"),
])
def test_every_option_is_checked_once_and_named_by_its_flag(changes, flag):
    with pytest.raises(ValueError, match=f"^{flag} "):
        MatchOptions(**changes)


def test_an_uncertain_turn_is_warned_about_and_a_clear_one_is_not():
    from ud2e.match.matcher import TURN_DOUBT, _turn_warnings

    assert _turn_warnings({"margin": None, "chosen_deg": 0.0}) == []
    assert _turn_warnings({"margin": TURN_DOUBT, "chosen_deg": 90.0}) == []
    (line,) = _turn_warnings({"margin": TURN_DOUBT / 2, "chosen_deg": 135.0})
    assert line.startswith("the turn of the target is uncertain: 135 degrees scored only") and "front and back" in line
