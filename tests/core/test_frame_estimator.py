"""The frame estimator's plumbing: the up constraint, merged candidates, repeatable estimates, refused files."""

import numpy as np
import pytest
import torch

from ud2e.core.frame_estimator import FrameEstimate, FrameEstimator, _keep_turn, _merge, frame_payload
from ud2e.mesh.frame import up_axis_rotation, yaw_rotation
from ud2e.mesh.principal_axes import random_rotations, rotation_angle
from ud2e.nn.frame_net import FrameNetConfig, FrameNets

SMALL = FrameNetConfig(point_widths=(16, 32), head=32)


def test_keep_turn_puts_the_given_up_on_y_and_keeps_the_facing():
    up = np.array([0.0, 0.0, 1.0])  # a Z-up file
    truth = yaw_rotation(30.0) @ up_axis_rotation("z")
    tilted = random_rotations(np.random.default_rng(0), 1, max_degrees=10.0)[0] @ truth
    kept = _keep_turn(tilted, up)
    assert np.allclose(kept @ up, [0.0, 1.0, 0.0])
    assert np.allclose(kept @ kept.T, np.eye(3)) and np.isclose(np.linalg.det(kept), 1.0)
    assert rotation_angle(kept, truth) < rotation_angle(tilted, truth) + 1e-9


def test_merge_pools_the_probability_of_candidates_that_agree():
    a = np.eye(3)
    near = random_rotations(np.random.default_rng(1), 1, max_degrees=5.0)[0]
    far = yaw_rotation(180.0)
    estimate = _merge(np.stack([far, a, near]), np.array([0.4, 0.35, 0.25]), np.zeros(3))
    assert rotation_angle(estimate.rotation, a) < 1e-9 and np.isclose(estimate.confidence, 0.6)
    assert len(estimate.alternatives) == 1 and np.isclose(estimate.alternatives[0][1], 0.4)
    report = estimate.to_report()
    assert report["up_in_input"] == [0.0, 1.0, 0.0] and report["alternatives"][0]["confidence"] == 0.4


def test_an_estimate_is_a_rotation_and_respects_a_given_up(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "frame.pt"
    torch.save(frame_payload(FrameNets(SMALL), points=128), path)
    estimator = FrameEstimator.from_file(path)
    verts = np.random.default_rng(2).normal(size=(300, 3)) * [0.2, 0.9, 0.1]
    free = estimator.estimate(verts)
    assert isinstance(free, FrameEstimate) and 0 < free.confidence <= 1
    assert np.allclose(free.rotation @ free.rotation.T, np.eye(3), atol=1e-6)
    fixed = estimator.estimate(verts, up=np.array([1.0, 0.0, 0.0]))
    assert np.allclose(fixed.rotation @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-9)
    assert estimator.estimate(verts).rotation.tobytes() == free.rotation.tobytes()  # seeded: repeatable


def test_files_that_are_not_frame_estimators_are_refused(tmp_path):
    with pytest.raises(ValueError, match="no frame-estimator file"):
        FrameEstimator.from_file(tmp_path / "missing.pt")
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="is not a frame-estimator file"):
        FrameEstimator.from_file(tmp_path / "other.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="cannot read"):
        FrameEstimator.from_file(tmp_path / "junk.pt")


def test_an_estimator_with_normals_reads_meshes_and_point_clouds(tmp_path):
    torch.manual_seed(1)
    path = tmp_path / "frame.pt"
    torch.save(frame_payload(FrameNets(FrameNetConfig(point_widths=(16, 32), head=32, normals=True)), points=64), path)
    estimator = FrameEstimator.from_file(path)
    assert estimator.nets.config.normals
    verts = np.random.default_rng(3).normal(size=(200, 3)) * [0.2, 0.9, 0.1]
    for faces in (None, np.array([[0, 1, 2], [2, 3, 4], [4, 5, 6]])):
        rotation = estimator.estimate(verts, faces).rotation
        assert np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)


def test_an_extra_object_beside_the_body_does_not_move_the_estimate():
    """A ball beside the body (a scan's stray object) would move the principal axes: only the largest piece
    is read, so the estimate is the body's own."""
    import importlib.resources
    from pathlib import Path

    import trimesh

    from ud2e.core.frame_estimator import FrameEstimator
    from ud2e.mesh.io import load_mesh

    body = load_mesh(Path(str(importlib.resources.files("ud2e") / "assets")) / "demo_source.ply")
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    verts = np.concatenate([body.verts, np.asarray(ball.vertices) + body.verts.min(axis=0) - 0.3])
    faces = np.concatenate([body.faces, np.asarray(ball.faces) + len(body.verts)])
    estimator = FrameEstimator.from_file()
    alone, beside = estimator.estimate(body.verts, body.faces), estimator.estimate(verts, faces)
    np.testing.assert_allclose(beside.rotation, alone.rotation, atol=1e-9)
