"""Tests of ud2e.data.poses: mode mix, ranges, mirroring and the meaning of the joint angles."""

import hashlib
import json

import numpy as np
import pytest

from ud2e.data import body_model, poses


@pytest.fixture(scope="module")
def small():
    return body_model.load_body_model("small")


def test_mode_mix_over_many_draws():
    rng = np.random.default_rng(2024)
    modes = [poses.sample_pose(rng).mode for _ in range(400)]
    fractions = {m: modes.count(m) / len(modes) for m in poses.POSE_MODES}
    assert abs(fractions["bent"] - 0.13) < 0.05
    assert abs(fractions["gait"] - 0.33) < 0.07
    assert abs(fractions["random"] - 0.54) < 0.07


def test_seeded_and_forced_modes():
    a = poses.sample_pose(np.random.default_rng(7))
    b = poses.sample_pose(np.random.default_rng(7))
    assert a == b
    assert poses.sample_pose(np.random.default_rng(8)) != a
    for mode in poses.POSE_MODES:
        assert poses.sample_pose(np.random.default_rng(1), mode).mode == mode
    with pytest.raises(ValueError, match="pose mode must be one of"):
        poses.sample_pose(np.random.default_rng(1), "dance")


# Values computed with the sampler as it was before hard poses were added (existing dataset seeds must
# regenerate the same bodies): seed/mode -> (mode, left hip flexion, right knee, left shoulder raise, spine twist).
KNOWN_POSES = {
    (0, None): ("random", -13.565926662233185, 37.463986317173095, 35.19474878809005, 13.191271139965806),
    (7, None): ("random", 71.96071128064919, 18.66537688323488, 71.18385888279056, -0.21885952245470008),
    (1, "gait"): ("gait", -5.918115820930768, 5.0, -28.58841986350929, 1.7754347462792304),
    (123, "gait"): ("gait", 7.169573397410041, 5.0, -31.638788850666558, -2.150872019223012),
    (1, "bent"): ("bent", 116.33114685703868, 45.544772628247614, 10.948788310189258, 46.052690495181),
    (123, "random"): ("random", -7.287404452958602, 99.89064107751037, 74.4051477462063, 29.198580078332157),
}
KNOWN_STREAM_SHA256 = "e1ba42985e5be7c9c4d6aefc7ff69ebd7430444985675b523cdf8b9d7a747ef8"  # 200 mixed draws, seed 99


def test_standard_modes_are_unchanged():
    for (seed, mode), (name, hip, knee, shoulder, twist) in KNOWN_POSES.items():
        p = poses.sample_pose(np.random.default_rng(seed), mode)
        assert p.mode == name and p.kind is None
        drawn = (p.left["hip_flexion"], p.right["knee"], p.left["shoulder_raise"], p.central["spine_twist"])
        assert drawn == pytest.approx((hip, knee, shoulder, twist), abs=1e-12)
    rng, digest = np.random.default_rng(99), hashlib.sha256()
    for _ in range(200):
        p = poses.sample_pose(rng)
        digest.update(json.dumps([p.mode, p.left, p.right, p.central], sort_keys=True).encode())
    assert digest.hexdigest() == KNOWN_STREAM_SHA256


def test_random_mode_ranges_and_stance_leg():
    rng = np.random.default_rng(3)
    for _ in range(100):
        p = poses.sample_pose(rng, "random")
        for side in (p.left, p.right):
            for dof, value in side.items():
                low, high = poses.SIDE_RANGES[dof]
                assert low <= value <= high
        # one leg nearly straight
        assert min(p.left["knee"], p.right["knee"]) <= 30.0
        assert min(abs(p.left["hip_flexion"]), abs(p.right["hip_flexion"])) <= 20.0
        for dof, value in p.central.items():
            assert poses.CENTRAL_RANGES[dof][0] <= value <= poses.CENTRAL_RANGES[dof][1]


def test_gait_swings_in_antiphase():
    rng = np.random.default_rng(4)
    for _ in range(30):
        p = poses.sample_pose(rng, "gait")
        assert p.left["hip_flexion"] == pytest.approx(-p.right["hip_flexion"], abs=1e-9)
        assert abs(p.left["hip_flexion"]) <= 45.0
        assert p.left["shoulder_forward"] == pytest.approx(-0.8 * p.left["hip_flexion"])


def test_pose_parameters_are_rotations_on_main_joints_only(small):
    p = poses.sample_pose(np.random.default_rng(5), "bent")
    transforms = poses.pose_parameters(p, small.bone_labels)
    assert transforms.shape == (len(small.bone_labels), 4, 4) and transforms.dtype == np.float32
    rot = transforms[:, :3, :3].astype(np.float64)
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-5)
    np.testing.assert_array_equal(transforms[:, :3, 3], 0.0)
    for bone in ("root", "pelvis.L", "upperleg02.L", "upperarm02.R", "lowerleg02.L", "finger2-1.L", "neck03"):
        np.testing.assert_array_equal(transforms[small.bone_labels.index(bone)], np.eye(4))
    assert not np.allclose(transforms[small.bone_labels.index("upperleg01.R")], np.eye(4))


def test_rest_directions_match_the_model(small):
    heads = small.model.template_bone_heads.numpy().astype(np.float64)
    labels = list(small.bone_labels)
    pairs = {
        "thigh": ("upperleg01.L", "lowerleg01.L"),
        "shin": ("lowerleg01.L", "foot.L"),
        "upperarm": ("upperarm01.L", "lowerarm01.L"),
        "forearm": ("lowerarm01.L", "wrist.L"),
    }
    for name, (a, b) in pairs.items():
        d = heads[labels.index(b)] - heads[labels.index(a)]
        cos = d @ np.asarray(poses.REST_DIRECTIONS[name]) / np.linalg.norm(d) / np.linalg.norm(poses.REST_DIRECTIONS[name])
        assert cos > np.cos(np.deg2rad(3.0)), name


def _pose_left(small, left_angles):
    base = poses.sample_pose(np.random.default_rng(0), "random")
    zero = {k: 0.0 for k in base.left}
    sample = poses.PoseSample("random", {**zero, **left_angles}, dict(zero), {k: 0.0 for k in base.central})
    ph = {k: 0.5 for k in body_model.PHENOTYPES}
    return small.pose([ph], poses.pose_parameters(sample, small.bone_labels)[None])[0]


def test_joint_angles_mean_what_they_say(small):
    rest = _pose_left(small, {})
    left_foot = np.flatnonzero((rest[:, 0] > 0.03) & (rest[:, 1] < rest[:, 1].min() + 0.1))  # +X is the left
    right_foot = np.flatnonzero((rest[:, 0] < -0.03) & (rest[:, 1] < rest[:, 1].min() + 0.1))
    assert len(left_foot) > 20 and len(right_foot) > 20
    flexed = _pose_left(small, {"hip_flexion": 60.0})
    assert flexed[left_foot, 2].mean() > rest[left_foot, 2].mean() + 0.2  # hip flexion: the foot goes forward (+Z)
    assert flexed[left_foot, 1].mean() > rest[left_foot, 1].mean() + 0.1  # ... and up
    knee = _pose_left(small, {"knee": 90.0})
    assert knee[left_foot, 2].mean() < rest[left_foot, 2].mean() - 0.2  # knee flexion: the shin goes back
    raised = _pose_left(small, {"shoulder_raise": 80.0})
    hand = np.flatnonzero(rest[:, 0] > rest[:, 0].max() - 0.05)
    assert raised[hand, 1].mean() > rest[hand, 1].mean() + 0.3  # the left arm rises
    # The right leg does not move (up to the re-centring at the vertex mean).
    np.testing.assert_allclose(raised[right_foot] - raised[right_foot].mean(0), rest[right_foot] - rest[right_foot].mean(0), atol=1e-4)
