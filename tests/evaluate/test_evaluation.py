"""Evaluation on hand-made shape datasets with an identity-initialized tiny model: known answers."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
import trimesh

from ud2e.config import GeometryConfig, ModelConfig, RunConfig
from ud2e.data.shape import Shape
from ud2e.evaluate.evaluation import (
    EvaluationOptions,
    count_pairs,
    evaluate_model,
    metrics_markdown,
    pck_curve,
    select_pairs,
    source_anchors,
    write_report,
)
from ud2e.nn.model import UD2ENet

TINY = RunConfig(
    name="tiny",
    model=ModelConfig(channels=(8, 8, 8, 8), global_dim=16, intrinsic_hidden=16, extrinsic_hidden=(16, 16),
                      decoder_channels=8, head_hidden=8),
    geometry=GeometryConfig(decimate_to=120),
)
WHOLE = TINY.replace(geometry=GeometryConfig(decimate_to=500))  # 162-vertex shapes are not decimated


class Blobs:
    """`n` wobbly spheres of one topology (gt_index = arange(V)), person = index // 2, in metres."""

    def __init__(self, n=6, *, translate_only=False, scale_to_metres=1.0, subjects=True, ground_truth=True):
        base = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
        self.faces = np.asarray(base.faces)
        self.base = np.asarray(base.vertices)
        self.n, self.translate_only, self.ground_truth = n, translate_only, ground_truth
        self.scale_to_metres = scale_to_metres
        self.name = "blobs"
        if subjects:
            self.subject = lambda i: i // 2

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        if not 0 <= i < self.n:
            raise IndexError(i)
        rng = np.random.default_rng(i)
        v = self.base + rng.normal(size=3)  # a rigid move of the whole shape
        if not self.translate_only:
            v = v * (1 + 0.2 * np.sin(3 * self.base[:, [1]] + i)) + 0.05 * rng.normal(size=v.shape)
        gt = np.arange(len(v)) if self.ground_truth else None
        return Shape(name=f"blob_{i}", verts=v, faces=self.faces, gt_index=gt)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return UD2ENet(TINY.model)


def fast(**kw) -> EvaluationOptions:
    """Quick options on the blobs, in their own frame (the frame estimator knows bodies, not blobs)."""
    return EvaluationOptions(**{"max_pairs": 4, "max_targets": 3, "geodesic": "dijkstra", "frame": "given", **kw})


def test_identity_initialized_model_equals_identity_baseline(model):
    report = evaluate_model(model, TINY, Blobs(), fast(), progress=False)
    assert report["counts"] == {"pairs": 4, "reconstructions": 3}
    for pair in report["correspondence"] + report["reconstruction"]:
        for key, value in pair["identity"].items():
            assert value > 0.5  # the shapes differ by centimetres
            assert pair["model"][key] == pytest.approx(value, rel=1e-5)
    means = report["means"]
    assert set(means["model"]) == {"R_Gt", "R_Ch", "C_De", "C_Pr", "geo"}
    assert report["geodesic_method"] == "dijkstra"
    np.testing.assert_allclose(report["pck"]["model"], report["pck"]["identity"])


def test_identity_baseline_matches_hand_computation(model):
    data = Blobs()
    report = evaluate_model(model, WHOLE, data, fast(max_pairs=1), progress=False)
    pair = report["correspondence"][0]
    src, tgt = data[pair["source"]].verts.astype(np.float64), data[pair["target"]].verts.astype(np.float64)
    moved = src - src.mean(0) + tgt.mean(0)
    assert pair["identity"]["C_De"] == pytest.approx(100 * np.linalg.norm(moved - tgt, axis=1).mean(), rel=1e-9)
    nearest = np.argmin(((moved[:, None] - tgt[None]) ** 2).sum(-1), axis=1)  # O(V^2) projection
    assert pair["identity"]["C_Pr"] == pytest.approx(100 * np.linalg.norm(tgt[nearest] - tgt, axis=1).mean())
    recon = report["reconstruction"][0]
    src, tgt = data[0].verts.astype(np.float64), data[recon["target"]].verts.astype(np.float64)
    moved = src - src.mean(0) + tgt.mean(0)
    d = np.sqrt(((moved[:, None] - tgt[None]) ** 2).sum(-1))
    assert recon["identity"]["R_Ch"] == pytest.approx(50 * (d.min(1).mean() + d.min(0).mean()))
    assert recon["identity"]["R_Gt"] == pytest.approx(100 * np.linalg.norm(moved - tgt, axis=1).mean(), rel=1e-9)


class ShiftedGrids:
    """Two copies of one flat 2 m x 2 m grid (n x n vertices, spacing h) whose truth is shifted along the rows.

    Row k of the truth is vertex (i, j) on shape 0 and vertex (i, j + s_i) on shape 1, s_i = 1 on even rows i
    and 3 on odd ones. The identity deformation puts every vertex on its twin, so its predicted map is
    (i, j) -> (i, j): wrong by exactly s_i * h along a grid line, where the edge-path (Dijkstra) geodesic is exact.
    """

    name = "shifted-grids"
    scale_to_metres = 1.0

    def __init__(self, n: int = 21):
        x, y = np.meshgrid(np.linspace(0.0, 2.0, n), np.linspace(0.0, 2.0, n), indexing="ij")
        self.verts = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
        idx = np.arange(n * n).reshape(n, n)
        a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        self.faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        self.h = 2.0 / (n - 1)
        self.shift = np.where(np.arange(n) % 2 == 0, 1, 3)[:, None].repeat(n - 3, axis=1)  # s_i of every row k
        rows, cols = np.meshgrid(np.arange(n), np.arange(n - 3), indexing="ij")
        self.gt = (idx[rows, cols].ravel(), idx[rows, cols + self.shift].ravel())

    def __len__(self):
        return 2

    def __getitem__(self, i):
        return Shape(name=f"grid_{i}", verts=self.verts, faces=self.faces, gt_index=self.gt[i])


def test_nonzero_errors_match_a_hand_computation(model):
    data = ShiftedGrids()
    report = evaluate_model(model, WHOLE, data, fast(), progress=False)
    error = data.shift.ravel() * data.h  # metres, along grid lines
    assert [(p["source"], p["target"]) for p in report["correspondence"]] == [(0, 1), (1, 0)]
    for pair in report["correspondence"]:
        # The deformed vertex and its projection are s_i h off (cm); so is the geodesic, over sqrt(area) = 2 m.
        expected = {"C_De": 100 * error.mean(), "C_Pr": 100 * error.mean(), "geo": 100 * error.mean() / 2.0}
        for key, value in expected.items():
            assert pair["identity"][key] == pytest.approx(value, rel=1e-6), key  # float32 shapes
            assert pair["model"][key] == pytest.approx(value, rel=1e-4), key
    recon = report["reconstruction"][0]
    assert recon["identity"]["R_Gt"] == pytest.approx(100 * error.mean(), rel=1e-6)
    assert recon["identity"]["R_Ch"] == pytest.approx(0.0, abs=1e-6)  # the same surface
    thresholds = np.asarray(report["pck"]["thresholds"])
    pck = np.asarray(report["pck"]["identity"])
    np.testing.assert_array_equal(pck[thresholds < 0.049], 0.0)  # no map is exact
    np.testing.assert_allclose(pck[thresholds > 0.051], np.mean(data.shift == 1))  # s_i = 1: 0.1 m / 2 m = 0.05


def test_translated_copies_are_matched_perfectly_by_the_baseline(model):
    report = evaluate_model(model, TINY, Blobs(translate_only=True), fast(), progress=False)
    for who in ("identity", "model"):
        assert report["means"][who]["C_De"] < 1e-3  # cm: centring removes a translation
        assert report["means"][who]["C_Pr"] == 0 and report["means"][who]["geo"] == 0
        assert report["means"][who]["R_Ch"] < 1e-3
        assert report["pck"][who][0] == 1.0  # every correspondence exact at threshold 0


def test_errors_are_in_centimetres_of_the_scaled_data(model):
    one = evaluate_model(model, WHOLE, Blobs(), fast(geodesic="none"), progress=False)
    two = evaluate_model(model, WHOLE, Blobs(scale_to_metres=2.0), fast(geodesic="none"), progress=False)
    for key in ("R_Gt", "R_Ch", "C_De", "C_Pr"):
        assert two["means"]["identity"][key] == pytest.approx(2 * one["means"]["identity"][key], rel=1e-9)
    assert one["means"]["model"]["geo"] is None and "model" not in one["pck"]


def test_knn_assignment_is_used_for_the_full_resolution_source(model):
    knn = TINY.replace(geometry=dataclasses.replace(TINY.geometry, assignment="knn"))
    report = evaluate_model(model, knn, Blobs(), fast(max_pairs=2, geodesic="none"), progress=False)
    for pair in report["correspondence"]:
        assert pair["model"]["C_De"] == pytest.approx(pair["identity"]["C_De"], rel=1e-5)
    from ud2e.evaluate.evaluation import _ShapeCache

    prepared = _ShapeCache(Blobs(), knn.geometry, 0).get(0)["prepared"]
    anchors = source_anchors(prepared, knn.geometry)
    assert anchors.index.shape == (162, knn.geometry.knn_anchors)
    np.testing.assert_allclose(anchors.weight.sum(1).numpy(), 1.0, atol=1e-6)


def test_pair_selection_counts_and_kinds():
    data = Blobs(6)  # subjects 0, 0, 1, 1, 2, 2
    assert len(select_pairs(data, "all", None, 0)) == 30
    intra = select_pairs(data, "intra", None, 0)
    inter = select_pairs(data, "inter", None, 0)
    assert len(intra) == 6 and len(inter) == 24
    assert all(i // 2 == j // 2 for i, j in intra) and all(i // 2 != j // 2 for i, j in inter)
    subset = select_pairs(data, "inter", 5, seed=3)
    assert len(subset) == 5 and set(subset) <= set(inter) and subset == select_pairs(data, "inter", 5, seed=3)
    assert select_pairs(data, "intra", 100, 0) == intra  # more than exist: all of them
    assert count_pairs([0, 0, 1], 3, "intra") == 2 and count_pairs([0, 0, 1], 3, "inter") == 4


def test_pair_selection_errors():
    with pytest.raises(ValueError, match="no subjects"):
        select_pairs(Blobs(subjects=False), "intra", None, 0)
    assert len(select_pairs(Blobs(subjects=False), "all", None, 0)) == 30
    own = Blobs(4)
    own.subject = lambda i: i  # synthetic humans: every sample its own subject
    with pytest.raises(ValueError, match="no intra pairs"):
        select_pairs(own, "intra", None, 0)
    with pytest.raises(ValueError, match="pairs must be one of"):
        select_pairs(own, "cross", None, 0)


def test_bad_datasets_and_options(model):
    with pytest.raises(ValueError, match="no ground truth"):
        evaluate_model(model, TINY, Blobs(ground_truth=False), fast(), progress=False)
    with pytest.raises(ValueError, match="template_index"):
        evaluate_model(model, TINY, Blobs(), fast(template_index=6), progress=False)
    with pytest.raises(ValueError, match="at least 2"):
        evaluate_model(model, TINY, Blobs(1), fast(), progress=False)
    for bad, match in [({"pairs": "both"}, "pairs must be"), ({"max_pairs": 0}, "max_pairs"),
                       ({"geodesic": "exact"}, "geodesic must be")]:
        with pytest.raises(ValueError, match=match):
            EvaluationOptions(**bad).validate()


def test_pck_curve_known_values():
    thresholds = np.array([0.0, 0.1, 0.2, 0.3])
    curve = pck_curve(np.array([0.0, 0.1, 0.25, np.inf]), thresholds)
    np.testing.assert_allclose(curve, [0.25, 0.5, 0.5, 0.75])


def test_write_report_files(model, tmp_path):
    report = evaluate_model(model, TINY, Blobs(), fast(max_pairs=2, max_targets=1), progress=False)
    paths = write_report(report, tmp_path / "out")
    assert {p.name for p in paths.values()} == {"metrics.json", "metrics.md", "pck.png"}
    data = json.loads(paths["json"].read_text())
    assert data["means"] == report["means"] and len(data["correspondence"]) == 2
    assert paths["pck"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = metrics_markdown(report)
    assert "| identity |" in text and "| model |" in text and "blob_" in text


def test_adapted_method_fits_each_pair_better_than_the_model(model):
    report = evaluate_model(model, WHOLE, Blobs(), fast(max_pairs=2, max_targets=1, adapt_steps=25, adapt_lr=3e-3),
                            progress=False)
    assert set(report["means"]) == {"identity", "model", "adapted"}
    # Fine-tuned on the pair itself, it deforms clearly closer to the target: measured 0.54 and 0.74 of the
    # untrained model's C_De, 0.61 of its R_Ch; any decrease at all would not show that adaptation works.
    for pair in report["correspondence"]:
        assert pair["adapted"]["C_De"] < 0.85 * pair["model"]["C_De"]
    assert report["reconstruction"][0]["adapted"]["R_Ch"] < 0.8 * report["reconstruction"][0]["model"]["R_Ch"]
    assert len(report["pck"]["adapted"]) == len(report["pck"]["thresholds"])
    text = metrics_markdown(report)
    assert "| adapted |" in text and "adapted C_De" in text
    with pytest.raises(ValueError, match="adapt_steps must be >= 0"):
        fast(adapt_steps=-1).validate()


def test_the_default_route_is_evaluated_on_its_own_map(model):
    """`spectral_k` adds ud2e match's default route: on wobbly copies of one sphere (vertex i <-> vertex i) the
    anchored ZoomOut and the refit land closer to the truth than the untrained model (measured 0.56 and 0.72 of
    its C_De, 0.72 and 0.74 of its geodesic error: a near-sphere is close to the worst case for spectral maps,
    its eigenvalues nearly repeat)."""
    report = evaluate_model(model, WHOLE, Blobs(), fast(max_pairs=2, max_targets=1, spectral_k=20), progress=False)
    assert set(report["means"]) == {"identity", "model", "default_route"}
    for pair in report["correspondence"]:
        assert pair["default_route"]["C_De"] < 0.8 * pair["model"]["C_De"]
        assert pair["default_route"]["geo"] < 0.85 * pair["model"]["geo"]
    with pytest.raises(ValueError, match="spectral_k"):
        fast(spectral_k=2).validate()


class Turned(Blobs):
    """The blobs, each in its own seeded random orientation."""

    def __getitem__(self, i):
        from ud2e.mesh.principal_axes import random_rotations

        shape = super().__getitem__(i)
        rotation = random_rotations(np.random.default_rng(100 + i), 1)[0]
        return dataclasses.replace(shape, verts=shape.verts @ rotation.T)


def test_with_estimated_frames_the_orientation_of_each_shape_changes_nothing(model):
    """frame="estimate" turns every shape into the estimator's frame first (equivariant), so blobs each turned
    at random give the errors of the upright blobs; in the dataset's frame they do not (the control)."""
    upright = evaluate_model(model, TINY, Blobs(), fast(frame="estimate"), progress=False)["means"]
    turned = evaluate_model(model, TINY, Turned(), fast(frame="estimate"), progress=False)["means"]
    for who in ("identity", "model"):
        assert turned[who]["C_De"] == pytest.approx(upright[who]["C_De"], rel=1e-4)
    turned_given = evaluate_model(model, TINY, Turned(), fast(), progress=False)["means"]
    upright_given = evaluate_model(model, TINY, Blobs(), fast(), progress=False)["means"]
    assert turned_given["identity"]["C_De"] != pytest.approx(upright_given["identity"]["C_De"], rel=3e-3)
    with pytest.raises(ValueError, match="frame must be"):
        fast(frame="guess").validate()
