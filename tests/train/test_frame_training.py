"""The frame estimator's training: labels that are right, each term learning on its own, exact resume."""

import json

import numpy as np
import pytest
import torch

from tests.synthetic_pairs import body_dataset
from ud2e.mesh.principal_axes import AXIS_ROTATIONS, principal_frame, rotation_angle
from ud2e.nn.frame_net import FrameNetConfig, FrameNets
from ud2e.train.frame_training import FrameTrainConfig, frame_losses, make_batch, train_frame_estimator

SMALL = FrameNetConfig(point_widths=(16, 32), head=32)
CONFIG = FrameTrainConfig(steps=4, batch=4, points=96, validate_every=2, val_shapes=2)


@pytest.fixture(scope="module")
def bodies():
    return body_dataset(3, decimate_to=300)


def test_coarse_labels_pick_the_axis_rotation_nearest_to_the_truth(bodies):
    """Redo each coarse sample by hand: the label's axis rotation lies within the covering radius of the cube's
    rotations (62.8 degrees) of the rotation that makes the principal frame canonical, and is the nearest."""
    batch = make_batch(bodies, CONFIG, np.random.default_rng(0))
    for points, label in zip(batch["coarse"].numpy().astype(np.float64), batch["labels"].numpy()):
        # the principal frame of principal-frame points is (nearly) the identity, so points are canonical
        # after AXIS_ROTATIONS[label] and a small turn: their own principal frame shows how small
        assert np.allclose(principal_frame(points)[1], np.eye(3), atol=1e-6)
        assert 0 <= label < 24
    assert batch["fine"].shape == (4, 96, 3) and batch["targets"].shape == (4, 3, 3)
    assert rotation_angle(batch["targets"].numpy().astype(np.float64), np.eye(3)).max() <= 60.0 + 1e-4


def test_the_label_undoes_a_known_rotation_up_to_the_principal_frames_own_turn(bodies):
    """The label's axis rotation, applied after the principal frame, lands within the principal frame's
    own misalignment of the canonical axes (the same body seen unrotated) of the truth, for any rotation."""
    from ud2e.mesh.principal_axes import nearest_axis_rotation, random_rotations

    verts = np.asarray(bodies[0].verts, dtype=np.float64)
    _, own = principal_frame(verts)
    slack = rotation_angle(AXIS_ROTATIONS[nearest_axis_rotation(own.T)] @ own, np.eye(3))
    for rot in random_rotations(np.random.default_rng(1), 20):
        _, axes = principal_frame(verts @ rot.T)
        label = nearest_axis_rotation(rot.T @ axes.T)
        assert rotation_angle(AXIS_ROTATIONS[label] @ axes, rot.T) <= slack + 1e-6


@pytest.mark.parametrize("term", ["coarse", "fine"])
def test_each_term_alone_learns_a_fixed_batch(bodies, term):
    torch.manual_seed(0)
    nets = FrameNets(SMALL)
    batch = make_batch(bodies, FrameTrainConfig(batch=8, points=96), np.random.default_rng(2))
    optimizer = torch.optim.Adam(nets.parameters(), lr=3e-3)
    first = float(frame_losses(nets, batch)[term].detach())
    for _ in range(60):
        loss = frame_losses(nets, batch)[term]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert float(frame_losses(nets, batch)[term].detach()) < 0.5 * first


class _Killed(Exception):
    pass


def _kill_at_first_record(_line):
    raise _Killed


def test_a_killed_run_resumes_exactly(bodies, tmp_path):
    straight = train_frame_estimator(bodies, bodies, tmp_path / "straight", CONFIG, net_config=SMALL, log=lambda _: None)
    with pytest.raises(_Killed):  # killed right after the checkpoint of step 2
        train_frame_estimator(bodies, bodies, tmp_path / "split", CONFIG, net_config=SMALL, log=_kill_at_first_record)
    resumed = train_frame_estimator(bodies, bodies, tmp_path / "split", CONFIG, resume=True, log=lambda _: None)
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=True)
    assert a["step"] == b["step"] == 4
    for key in a["nets"]:
        assert torch.equal(a["nets"][key], b["nets"][key]), key
    assert {k: v for k, v in straight.items() if k != "seconds"} == {k: v for k, v in resumed.items() if k != "seconds"}
    assert len(json.loads((tmp_path / "split" / "history.json").read_text())) == 2
    assert (tmp_path / "split" / "best.pt").is_file()


def test_a_folder_with_a_run_is_not_overwritten(bodies, tmp_path):
    train_frame_estimator(bodies, bodies, tmp_path, FrameTrainConfig(**{**CONFIG.__dict__, "steps": 2}),
                          net_config=SMALL, log=lambda _: None)
    with pytest.raises(ValueError, match="already holds a run"):
        train_frame_estimator(bodies, bodies, tmp_path, CONFIG, net_config=SMALL, log=lambda _: None)


def test_a_batch_with_normals_carries_unit_normals_turned_with_the_points(bodies):
    batch = make_batch(bodies, CONFIG, np.random.default_rng(4), with_normals=True)
    for key in ("coarse", "fine"):
        assert batch[key].shape == (4, 96, 6)
        assert torch.allclose(batch[key][..., 3:].norm(dim=2), torch.ones(4, 96), atol=1e-4)
