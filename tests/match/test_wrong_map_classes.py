"""The four classes of wrong maps (shared/notes/orientation.md), each built here and matched through the default
route with the bundled models; each test asserts the map's error against the known correspondence.

1. A confident wrong frame: a body with both arms raised whose frame the estimator gives upside down with
   confidence 0.96 (what it did on a real arms-raised scan) is matched through its frame variants and judged.
2. Tries judged by a hair: a crouching body matched onto a standing one in random orientations (the former
   judge, the ARAP residual alone, kept a worse frame).
3. A seed that leads into the mirror: the network's prediction replaced by the source mirrored left to right;
   the identity seed is a candidate too, and the judge sees the mirror.
4. A false warning on real meshes: the demo target QEM-simplified (skinny triangles): the map is right and
   nothing is warned (the former per-triangle orientation score warned at every size tried, 1000-3000).
"""

import importlib.resources
from pathlib import Path

import numpy as np
import pytest
import torch

import dataclasses
from copy import deepcopy

from ud2e.data import body_model, hard_poses, poses
from ud2e.match.frames import UPSIDE_DOWN
from ud2e.match.matcher import Matcher
from ud2e.match.options import MatchOptions
from ud2e.mesh.decimate import decimate_mesh
from ud2e.mesh.io import load_mesh
from ud2e.mesh.principal_axes import random_rotations

ASSETS = Path(str(importlib.resources.files("ud2e") / "assets"))
DOUBT = "the map may be wrong"


@pytest.fixture(scope="module")
def matcher():
    return Matcher.from_checkpoint()


@pytest.fixture(scope="module")
def demo():
    source, target = load_mesh(ASSETS / "demo_source.ply"), load_mesh(ASSETS / "demo_target.ply")
    return source, target, np.load(ASSETS / "demo_truth.npz")["target_of_source"].astype(np.int64)


def _bodies(kinds: tuple[str, str], seed: int):
    """Two bodies of the small body model (2757 vertices) in the given pose kinds, the target QEM-simplified to
    2000 vertices (its own connectivity); the truth: every source vertex's target vertex."""
    small = body_model.load_body_model("small")
    rng = np.random.default_rng(seed)
    phenotypes = [body_model.sample_phenotypes(rng) for _ in range(2)]
    samples = [poses.sample_pose(rng, "hard", kind) if kind in hard_poses.HARD_KINDS else poses.sample_pose(rng, kind)
               for kind in kinds]
    verts = small.pose(phenotypes, np.stack([poses.pose_parameters(s, small.bone_labels) for s in samples]))
    faces = np.asarray(small.faces)
    target = decimate_mesh(verts[1].astype(np.float64), faces, 2000)
    return (verts[0].astype(np.float64), faces), (target.verts, target.faces), target.vertex_map


def _error_cm(target_verts, correspondence, truth) -> float:
    return 100 * float(np.linalg.norm(target_verts[correspondence] - target_verts[truth], axis=1).mean())


class _UpsideDownTarget:
    """The bundled estimator, except that the second input it sees (the target) is estimated upside down (the
    right frame flipped about the facing axis) with confidence 0.96 and no alternative."""

    def __init__(self, estimator):
        self.estimator, self.calls = estimator, 0

    def estimate(self, verts, faces=None, *, up=None):
        estimate = self.estimator.estimate(verts, faces, up=up)
        self.calls += 1
        if self.calls != 2:
            return estimate
        return dataclasses.replace(estimate, rotation=UPSIDE_DOWN @ estimate.rotation, confidence=0.96, alternatives=())


def test_a_confident_upside_down_frame_of_an_arms_raised_body_is_overruled(matcher):
    from ud2e.core.frame_estimator import bundled_frame_estimator

    source, target, truth = _bodies(("gait", "arms_up"), seed=3)
    rotation = random_rotations(np.random.default_rng(3), 1)[0]
    fooled = Matcher(matcher.model, matcher.config)
    fooled._frame_estimator = _UpsideDownTarget(bundled_frame_estimator())
    result = fooled.match(source, (target[0] @ rotation.T, target[1]), MatchOptions(picture=False))
    error = _error_cm(target[0], result.correspondence, truth)
    assert result.report["frame"]["target_estimate"]["frame_used"] == "upside down"
    assert error < 5.0, error
    control = Matcher(matcher.model, matcher.config)  # the estimate alone, as a sure estimate was used before
    control._frame_estimator = _UpsideDownTarget(bundled_frame_estimator())
    alone = control.match(source, (target[0] @ rotation.T, target[1]), MatchOptions(picture=False, spectral_k=0))
    assert _error_cm(target[0], alone.correspondence, truth) > 20.0  # the frame it was given is wrong


def test_a_crouching_body_onto_a_standing_one_in_random_orientations(matcher):
    """Class 2: bodies 49 (crouching) and 168 (standing) of `ud2e synth --seed 4 --poses mixed` (the judge's
    calibration set), made on the small body model, both turned at random: the map is right (measured 2.39 cm;
    the former route, the ARAP residual alone judging the frames of the unsure crouching estimate: 6.92 cm,
    warned)."""
    from ud2e.data import synthetic

    small = body_model.load_body_model("small")
    seeds = [synthetic.sample_seed(4, i) for i in (49, 168)]
    posed, _ = synthetic.pose_bodies(small, seeds, [synthetic.draws_hard_pose(s, "mixed") for s in seeds])
    posed, faces = posed.astype(np.float64), np.asarray(small.faces)
    target = decimate_mesh(posed[1], faces, 2000)
    rotations = random_rotations(np.random.default_rng([0, 49, 168]), 2)
    result = matcher.match((posed[0] @ rotations[0].T, faces), (target.verts @ rotations[1].T, target.faces),
                           MatchOptions(picture=False))
    assert _error_cm(target.verts, result.correspondence, target.vertex_map) < 4.0
    assert not any(DOUBT in w for w in result.report["warnings"])


def _mirroring(model):
    """A copy of the bundled network whose prediction of a source onto another shape mirrors the source left
    to right about its centre (x -> -x on the centred nodes); onto itself it predicts the identity."""
    copy = deepcopy(model)
    forward = copy.forward

    def mirrored(src_inputs, tgt_inputs, both_directions=False):
        out = forward(src_inputs, tgt_inputs, both_directions=both_directions)
        nodes = src_inputs.positions
        count = nodes.shape[0]
        if src_inputs is tgt_inputs:
            transforms = type(out.transforms_st)(torch.eye(3).repeat(count, 1, 1), torch.zeros(count, 3))
        else:
            mirror = torch.diag(torch.tensor([-1.0, 1.0, 1.0]))
            transforms = type(out.transforms_st)(mirror.repeat(count, 1, 1), nodes @ mirror.T - nodes)
        return out._replace(transforms_st=transforms)

    copy.forward = mirrored
    return copy


def test_a_seed_that_leads_into_the_mirror_loses_to_the_identity_seed(matcher, demo):
    source, target, truth = demo
    mirroring = Matcher(_mirroring(matcher.model), matcher.config)
    seeded = mirroring.match((source.verts, source.faces), (target.verts, target.faces),
                             MatchOptions(picture=False, spectral_k=0))
    assert _error_cm(target.verts, seeded.correspondence, truth) > 20.0  # the seed alone is mirrored
    result = mirroring.match((source.verts, source.faces), (target.verts, target.faces), MatchOptions(picture=False))
    assert _error_cm(target.verts, result.correspondence, truth) < 4.0
    assert result.report["frame"]["seed"] == "identity"
    assert not any(DOUBT in w for w in result.report["warnings"])


@pytest.mark.parametrize("size", [3000, 1500])
def test_a_qem_simplified_target_is_matched_without_a_false_warning(matcher, demo, size):
    source, target, truth = demo
    simplified = decimate_mesh(target.verts, target.faces, size)
    result = matcher.match((source.verts, source.faces), (simplified.verts, simplified.faces),
                           MatchOptions(picture=False))
    assert _error_cm(simplified.verts, result.correspondence, simplified.vertex_map[truth]) < 3.0
    assert result.report["spectral"]["orientation_score"] > 0.8
    assert not any(DOUBT in w for w in result.report["warnings"])
