"""Tests of ud2e.data.hard_poses: seeding, the kinds' joint angles, and the bodies they give on the small model.

Known answers are measured on the posed mesh: joint centres are the rings of vertices where two skinning
regions meet (knee: thigh and shin; ankle: shin and foot; hip: thigh and pelvis/spine), heights are in
units of the rest stature, Y up and +Z forward (the FAUST frame of ``body_model``).
"""

import json

import numpy as np
import pytest

from ud2e.data import body_model, hard_poses, poses

KINDS = hard_poses.HARD_KINDS
BODIES_PER_KIND = 8
# Where hard poses may leave the standard ranges (poses.SIDE_RANGES), and how far: arms overhead, deep hip
# and knee flexion, feet pointed back when kneeling or lying.
BEYOND_STANDARD = {
    "shoulder_raise": (-42.0, 140.0),
    "hip_flexion": (-25.0, 115.0),
    "knee": (0.0, 135.0),
    "ankle": (-40.0, 25.0),
}


def _draws(kind, n=150, seed=0):
    rng = np.random.default_rng(seed)
    return [poses.sample_pose(rng, "hard", kind) for _ in range(n)]


def _in(value, low, high):
    return low <= value <= high


@pytest.fixture(scope="module")
def small():
    return body_model.load_body_model("small")


@pytest.fixture(scope="module")
def regions(small):
    """Vertex indices of the joint rings (per side), the hands (per side) and the head."""
    idx = small.model.vertex_bone_indices.numpy()
    weights = small.model.vertex_bone_weights.numpy()
    dominant = np.array([small.bone_labels[i] for i in idx[np.arange(len(idx)), weights.argmax(1)]])
    edges = np.concatenate([small.faces[:, [0, 1]], small.faces[:, [1, 2]], small.faces[:, [2, 0]]])

    def part(prefixes, side=""):
        return np.array([d.startswith(prefixes) and d.endswith(side) for d in dominant])

    def ring(a, b):
        return np.unique(edges[a[edges[:, 0]] & b[edges[:, 1]], 0])

    out = {"head": np.flatnonzero(part(("head",)))}
    for side in ("L", "R"):
        thigh, shin, foot = part(("upperleg",), side), part(("lowerleg",), side), part(("foot", "toe"), side)
        out[f"knee.{side}"] = ring(thigh, shin)
        out[f"ankle.{side}"] = ring(shin, foot)
        out[f"hip.{side}"] = ring(thigh, part(("pelvis", "spine", "root")))
        out[f"hand.{side}"] = np.flatnonzero(part(("wrist", "finger", "metacarpal"), side))
    assert all(len(v) >= 10 for v in out.values()), {k: len(v) for k, v in out.items()}
    return out


@pytest.fixture(scope="module")
def bodies(small):
    """Per kind: posed and rest vertices of seeded bodies (own shapes) and their poses."""
    out = {}
    for k, kind in enumerate(KINDS):
        rng = np.random.default_rng(100 + k)
        phenotypes, samples = [], []
        for _ in range(BODIES_PER_KIND):
            phenotypes.append(body_model.sample_phenotypes(rng))
            samples.append(poses.sample_pose(rng, "hard", kind))
        transforms = np.stack([poses.pose_parameters(s, small.bone_labels) for s in samples])
        posed = small.pose(phenotypes, transforms).astype(np.float64)
        rest = small.pose(phenotypes, small.rest_pose(len(samples))).astype(np.float64)
        out[kind] = (posed, rest, samples)
    return out


@pytest.fixture(scope="module")
def intersecting_share(small):
    """Share of a body's triangles that cross a triangle of another body part (anny's Warp test)."""
    from ud2e.data.quiet_import import import_anny

    pytest.importorskip("warp")
    import_anny()
    import torch
    from anny.utils.collision import SelfInterpenetrationModule

    module = SelfInterpenetrationModule(small.model)

    def share(verts):
        anny_frame = torch.from_numpy((verts @ body_model.ANNY_TO_FAUST).astype(np.float32))
        return float((module.detect_self_intersections(anny_frame) >= 0).float().mean())

    return share


def _joints(verts, regions):
    return {name: verts[i].mean(0) for name, i in regions.items() if name.split(".")[0] in ("knee", "ankle", "hip")}


def _reach(verts, rest_verts, regions):
    """Hip-to-ankle distance of each leg over its rest length (1: straight)."""
    j, jr = _joints(verts, regions), _joints(rest_verts, regions)
    return [
        np.linalg.norm(j[f"hip.{s}"] - j[f"ankle.{s}"]) / np.linalg.norm(jr[f"hip.{s}"] - jr[f"ankle.{s}"])
        for s in ("L", "R")
    ]


def _stature(rest):
    return float(rest[:, 1].max() - rest[:, 1].min())


# Sampling.


def test_hard_mode_is_seeded_and_draws_every_kind():
    a = poses.sample_pose(np.random.default_rng(7), "hard")
    assert a == poses.sample_pose(np.random.default_rng(7), "hard")
    assert a.mode == "hard" and a.kind in KINDS
    rng = np.random.default_rng(2025)
    kinds = [poses.sample_pose(rng, "hard").kind for _ in range(500)]
    for kind in KINDS:
        assert abs(kinds.count(kind) / len(kinds) - 1.0 / len(KINDS)) < 0.06, kind
    for kind in KINDS:
        p = poses.sample_pose(np.random.default_rng(1), "hard", kind)
        assert p.mode == "hard" and p.kind == kind
        assert set(p.left) == set(p.right) == set(poses.SIDE_RANGES) and set(p.central) == set(poses.CENTRAL_RANGES)
        assert p == hard_poses.sample_hard_pose(np.random.default_rng(1), kind)
        assert p != poses.sample_pose(np.random.default_rng(2), "hard", kind)


def test_bad_kinds_are_refused():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="hard pose kind must be one of"):
        poses.sample_pose(rng, "hard", "dance")
    with pytest.raises(ValueError, match="needs mode 'hard'"):
        poses.sample_pose(rng, "gait", "sit")
    with pytest.raises(ValueError, match="needs mode 'hard'"):
        poses.sample_pose(rng, None, "sit")


def test_pose_to_dict_names_the_kind():
    d = poses.pose_to_dict(poses.sample_pose(np.random.default_rng(3), "hard", "kneel"))
    assert list(d)[:2] == ["mode", "kind"] and d["mode"] == "hard" and d["kind"] == "kneel"
    assert json.loads(json.dumps(d)) == d
    assert "kind" not in poses.pose_to_dict(poses.sample_pose(np.random.default_rng(3), "gait"))


# Joint angles of each kind (degrees; literal bounds, independent of the module's tables).


def test_hard_poses_leave_the_standard_ranges_only_where_they_must():
    for kind in KINDS:
        for p in _draws(kind, n=100):
            for side in (p.left, p.right):
                for dof, value in side.items():
                    assert _in(value, *BEYOND_STANDARD.get(dof, poses.SIDE_RANGES[dof])), (kind, dof, value)
            for dof, value in p.central.items():
                assert _in(value, *poses.CENTRAL_RANGES[dof]), (kind, dof, value)


def test_arms_up_angles():
    draws = _draws("arms_up")
    for p in draws:
        for side in (p.left, p.right):
            assert _in(side["shoulder_raise"], 110.0, 140.0) and _in(side["clavicle_raise"], 0.0, 15.0)
            assert side["elbow"] <= 0.0  # at most the rest bend (about 47 degrees): arms nearly straight
            assert side["knee"] <= 20.0 and _in(side["hip_flexion"], -8.0, 12.0)  # standing
        assert abs(p.left["shoulder_raise"] - p.right["shoulder_raise"]) <= 12.0  # nearly symmetric
    assert np.std([p.left["shoulder_raise"] - p.right["shoulder_raise"] for p in draws]) > 3.0  # not mirrored


def test_crouch_angles():
    for p in _draws("crouch"):
        for side in (p.left, p.right):
            assert _in(side["hip_flexion"], 90.0, 115.0) and _in(side["knee"], 105.0, 135.0)
            assert _in(side["ankle"], 5.0, 25.0) and side["hip_twist"] <= 0.0  # feet flat-ish, knees apart
        assert abs(p.left["knee"] - p.right["knee"]) <= 12.0
        assert _in(p.central["spine_flexion"], 10.0, 40.0)


def test_kneel_angles():
    both, down_sides = 0, set()
    for p in _draws("kneel"):
        kneeling = [
            name for name, side in (("left", p.left), ("right", p.right))
            if _in(side["hip_flexion"], -5.0, 25.0) and _in(side["knee"], 80.0, 110.0)
            and _in(side["ankle"], -40.0, -10.0)  # the foot pointed back
        ]
        assert kneeling, (p.left, p.right)
        if len(kneeling) == 2:
            both += 1
        else:
            other = p.right if kneeling == ["left"] else p.left
            assert _in(other["hip_flexion"], 70.0, 100.0) and _in(other["knee"], 75.0, 105.0)  # the foot forward
            down_sides.add(kneeling[0])
    assert 0.3 < both / 150 < 0.7 and down_sides == {"left", "right"}


def test_sit_angles():
    for p in _draws("sit"):
        for side in (p.left, p.right):
            assert _in(side["hip_flexion"], 80.0, 100.0) and _in(side["knee"], 80.0, 100.0)
            assert side["hip_twist"] <= 0.0  # the knees never pressed together
        assert _in(p.central["spine_flexion"], -5.0, 20.0)


def test_lie_angles():
    def straight(s):
        return _in(s["hip_flexion"], -10.0, 12.0) and _in(s["knee"], 0.0, 15.0)

    def knee_up(s):
        return _in(s["hip_flexion"], 40.0, 80.0) and _in(s["knee"], 70.0, 110.0)

    def lower(s):  # lying on the side: the leg underneath, nearly straight
        return _in(s["hip_flexion"], 0.0, 30.0) and _in(s["knee"], 10.0, 45.0)

    def upper(s):  # ... and the leg on top, drawn forward
        return _in(s["hip_flexion"], 45.0, 90.0) and _in(s["knee"], 50.0, 100.0)

    on_side, overhead = 0, 0
    for p in _draws("lie"):
        l, r = p.left, p.right
        on_back = all(straight(s) or knee_up(s) for s in (l, r)) and not (knee_up(l) and knee_up(r))
        sideways = (lower(l) and upper(r)) or (upper(l) and lower(r))
        assert on_back or sideways, (l, r)
        on_side += sideways and not on_back
        overhead += max(l["shoulder_raise"], r["shoulder_raise"]) >= 110.0
    assert 0.15 < on_side / 150 < 0.45 and overhead > 10


# Bodies on the small model.


def test_the_soundness_checks_catch_a_broken_pose(small, intersecting_share):
    zero = {k: 0.0 for k in poses.SIDE_RANGES}
    ph = {k: 0.5 for k in body_model.PHENOTYPES}
    rest = small.pose([ph], small.rest_pose(1))[0].astype(np.float64)
    assert intersecting_share(rest) == 0.0
    folded = {**zero, "hip_flexion": 150.0}  # the thighs through the belly
    sample = poses.PoseSample("x", folded, dict(folded), {k: 0.0 for k in poses.CENTRAL_RANGES})
    verts = small.pose([ph], poses.pose_parameters(sample, small.bone_labels)[None])[0].astype(np.float64)
    assert intersecting_share(verts) > 0.06


@pytest.mark.parametrize("kind", KINDS)
def test_each_kind_gives_a_sound_mesh(small, bodies, intersecting_share, kind):
    posed, rest, _ = bodies[kind]
    a, b = small.faces[:, [0, 1, 2]].T, small.faces[:, [1, 2, 0]].T
    shares = []
    for verts, rest_verts in zip(posed, rest):
        assert np.isfinite(verts).all()
        ratio = np.linalg.norm(verts[a] - verts[b], axis=-1) / np.linalg.norm(rest_verts[a] - rest_verts[b], axis=-1)
        assert ratio.max() < 10.0 and np.quantile(ratio, 0.999) < 4.0  # skin stretches (armpits), never tears
        assert ratio.min() > 0.01  # nothing collapses
        shares.append(intersecting_share(verts))
    # No limb through the body on a big scale (the standard mix: 0.35% of the triangles on average).
    assert max(shares) < 0.06 and np.mean(shares) < 0.01, shares


def test_arms_up_hands_above_the_head(bodies, regions):
    posed, rest, _ = bodies["arms_up"]
    for verts, rest_verts in zip(posed, rest):
        stature, head_top = _stature(rest_verts), verts[regions["head"], 1].max()
        for side in ("L", "R"):
            assert verts[regions[f"hand.{side}"], 1].max() > head_top + 0.03 * stature
        assert min(_reach(verts, rest_verts, regions)) > 0.95  # standing on straight legs


def test_crouch_pelvis_low_knees_up_and_forward(bodies, regions):
    posed, rest, _ = bodies["crouch"]
    for verts, rest_verts in zip(posed, rest):
        stature, j = _stature(rest_verts), _joints(verts, regions)
        pelvis = 0.5 * (j["hip.L"][1] + j["hip.R"][1]) - verts[:, 1].min()
        assert pelvis < 0.3 * stature  # standing: about 0.5
        for s in ("L", "R"):
            knee, hip, ankle = j[f"knee.{s}"], j[f"hip.{s}"], j[f"ankle.{s}"]
            assert knee[1] > hip[1] and knee[2] > hip[2] + 0.15 * stature  # thighs at or above horizontal
            assert ankle[1] < knee[1] - 0.12 * stature and ankle[2] < knee[2] + 0.02 * stature  # shins down, back


def test_sit_thighs_horizontal_shins_vertical(bodies, regions):
    posed, rest, _ = bodies["sit"]
    for verts, rest_verts in zip(posed, rest):
        stature, j = _stature(rest_verts), _joints(verts, regions)
        pelvis = 0.5 * (j["hip.L"][1] + j["hip.R"][1]) - verts[:, 1].min()
        assert 0.18 * stature < pelvis < 0.38 * stature
        for s in ("L", "R"):
            knee, hip, ankle = j[f"knee.{s}"], j[f"hip.{s}"], j[f"ankle.{s}"]
            assert abs(knee[1] - hip[1]) < 0.1 * stature and knee[2] > hip[2] + 0.15 * stature
            assert ankle[1] < knee[1] - 0.18 * stature and abs(ankle[2] - knee[2]) < 0.1 * stature


def test_kneel_a_thigh_down_and_its_shin_back(bodies, regions):
    posed, rest, _ = bodies["kneel"]
    for verts, rest_verts in zip(posed, rest):
        stature, j = _stature(rest_verts), _joints(verts, regions)
        kneeling = [
            s for s in ("L", "R")
            if j[f"knee.{s}"][1] < j[f"hip.{s}"][1] - 0.15 * stature  # thigh near vertical
            and j[f"ankle.{s}"][2] < j[f"knee.{s}"][2] - 0.12 * stature  # shin back
            and abs(j[f"ankle.{s}"][1] - j[f"knee.{s}"][1]) < 0.15 * stature  # ... near horizontal
        ]
        assert kneeling


def test_lie_keeps_a_leg_nearly_straight(bodies, regions):
    posed, rest, _ = bodies["lie"]
    for verts, rest_verts in zip(posed, rest):
        assert max(_reach(verts, rest_verts, regions)) > 0.9  # on the back both legs or one, on the side the lower
        j = _joints(verts, regions)
        pelvis = 0.5 * (j["hip.L"][1] + j["hip.R"][1]) - verts[:, 1].min()
        assert pelvis > 0.44 * _stature(rest_verts)  # the body stretched out, not folded
