"""Which frames an input is tried in (`ud2e.match.frames`), and which try is kept."""

import numpy as np

from ud2e.core.frame_estimator import FrameEstimate
from ud2e.match.frames import CLOSE_RIVAL, FRAME_DOUBT, FRAME_SURE, best_try, frame_candidates
from ud2e.mesh.frame import yaw_rotation


def _estimate(confidence, *alternatives):
    return FrameEstimate(rotation=yaw_rotation(0.0), center=np.zeros(3), confidence=confidence,
                         alternatives=tuple((yaw_rotation(a), c) for a, c in alternatives))


GIVEN = yaw_rotation(90.0)


def test_a_sure_estimate_is_tried_alone():
    frames = frame_candidates(_estimate(FRAME_SURE, (180.0, 0.05)), GIVEN, judged=True)
    assert [f.label for f in frames] == ["estimate"]


def test_an_unsure_estimate_brings_its_first_alternative_and_the_given_frame():
    frames = frame_candidates(_estimate(0.6, (180.0, 0.3), (270.0, 0.1)), GIVEN, judged=True)
    assert [f.label for f in frames] == ["estimate", "alternative 1", "given"]
    assert np.allclose(frames[1].rotation, yaw_rotation(180.0)) and frames[2].confidence is None


def test_frames_closer_than_twenty_degrees_are_one_candidate():
    frames = frame_candidates(_estimate(0.6, (10.0, 0.3), (270.0, 0.1)), yaw_rotation(-5.0), judged=True)
    assert [f.label for f in frames] == ["estimate", "alternative 2"]


def test_without_a_judge_one_frame_is_kept_by_the_confidence():
    assert [f.label for f in frame_candidates(_estimate(0.6, (180.0, 0.3)), GIVEN, judged=False)] == ["estimate"]
    low = frame_candidates(_estimate(FRAME_DOUBT - 0.01, (180.0, 0.3)), GIVEN, judged=False)
    assert [f.label for f in low] == ["given"] and np.allclose(low[0].rotation, GIVEN)


def test_the_lowest_residual_is_kept_and_a_close_one_is_its_rival():
    assert best_try([0.02, 0.01, 0.03]) == (1, None)
    assert best_try([0.02, 0.01 * CLOSE_RIVAL * 0.999, 0.01]) == (2, 1)
    assert best_try([np.inf, 0.5]) == (1, None)
    assert best_try([np.inf]) == (0, None)


def test_an_up_axis_given_constrains_only_that_inputs_estimate():
    from ud2e.match.options import MatchOptions

    assert MatchOptions().frame_mode("source") == MatchOptions().frame_mode("target") == "estimate"
    target_only = MatchOptions(target_up_axis="z")
    assert target_only.frame_mode("source") == "estimate" and target_only.frame_mode("target") == "estimate-turn"
    assert target_only.source_up == "y" and target_only.target_up == "z"
    both = MatchOptions(up_axis="z")
    assert both.frame_mode("source") == both.frame_mode("target") == "estimate-turn" and both.target_up == "z"
    assert MatchOptions(frame="given", up_axis="z").frame_mode("target") == "given"


def test_the_picture_stands_each_input_up_by_the_rotation_its_match_used():
    from ud2e.viz.match_picture import _rotation

    turned = yaw_rotation(123.0)
    assert np.allclose(_rotation({"target_rotation": turned.tolist(), "target_up_axis": "z"}, "target"), turned)
    assert np.allclose(_rotation({"source_up_axis": "y"}, "source"), np.eye(3))


def test_a_close_rival_whose_map_differs_is_warned_about_and_one_that_agrees_is_not():
    from ud2e.match.candidates import Candidate
    from ud2e.match.frames import FrameCandidate
    from ud2e.match.matcher import Matcher

    target = np.random.default_rng(0).normal(size=(50, 3))
    same, other = np.arange(50), np.roll(np.arange(50), 25)
    estimate = FrameCandidate("estimate", np.eye(3), 0.9)
    kept = Candidate(estimate, estimate, "network")
    rival = Candidate(estimate, FrameCandidate("half-turn", yaw_rotation(180.0), None), "identity")

    def warnings(rival_map, rival):
        return Matcher._rival_warnings(kept, rival, (0.91, 0.88), (same, rival_map), target)

    warned = warnings(other, rival)
    assert len(warned) == 1 and warned[0].startswith("the map may be wrong: two candidates score almost the same")
    assert "network seed, source estimate, target estimate: 0.91, kept" in warned[0]
    assert "identity seed, source estimate, target half-turn: 0.88" in warned[0]
    assert warnings(same, rival) == []
    assert warnings(other, None) == []


def test_every_estimate_brings_its_half_turn_and_its_upside_down_flip():
    """Whatever the confidence: a body with both arms raised is estimated upside down at 0.96."""
    from ud2e.match.frames import HALF_TURN, UPSIDE_DOWN, frame_variants

    estimate = _estimate(0.99)
    frames = frame_variants(estimate, GIVEN)
    assert [f.label for f in frames] == ["estimate", "half-turn", "upside down", "given"]
    up, facing = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    half, flip = frames[1].rotation, frames[2].rotation
    assert np.allclose(half @ up, up) and np.allclose(half @ facing, -facing)  # the same up, facing back
    assert np.allclose(flip @ up, -up) and np.allclose(flip @ facing, facing)  # head down, facing the same way
    for rotation in (HALF_TURN, UPSIDE_DOWN):
        assert np.isclose(np.linalg.det(rotation), 1.0)


def test_frame_variants_keep_the_up_axis_when_it_was_given_and_drop_near_duplicates():
    from ud2e.match.frames import FRAME_VARIANTS, frame_variants

    frames = frame_variants(_estimate(0.6, (180.0, 0.3), (10.0, 0.1)), yaw_rotation(90.0), up_given=True)
    assert [f.label for f in frames] == ["estimate", "alternative 1", "given"]  # the half-turn is alternative 1
    many = frame_variants(_estimate(0.3, (90.0, 0.3), (135.0, 0.2), (225.0, 0.1)), yaw_rotation(300.0))
    assert len(many) == FRAME_VARIANTS and many[0].label == "estimate"


def test_votes_count_the_screens_whose_maps_lie_near():
    from ud2e.match.candidates import AGREE, Screen, votes

    target = np.random.default_rng(0).normal(size=(200, 3))
    size = np.linalg.norm(np.ptp(target, axis=0))
    truth = np.arange(200)
    near = np.argsort(np.linalg.norm(target[:, None] - target[None], axis=2), axis=1)[:, 1]  # each one's neighbour
    far = np.roll(truth, 100)

    def screen(map_):
        return Screen(0.9, 0.0, 1.0, 0.0, 0.0, 0.9, 0.0, map_)

    assert np.linalg.norm(target[near] - target, axis=1).mean() <= AGREE * size  # a neighbour is "the same map"
    screens = [screen(truth), screen(near), screen(far), Screen(0.9, 0.0, 1.0, 0.0, 0.0, 0.9, 0.0)]
    assert votes(truth, screens, target) == 2 and votes(far, screens, target) == 1


def test_a_tie_of_the_judge_goes_to_the_map_more_candidates_reach(monkeypatch):
    """All routed candidates scored alike: the kept one is the map most screens agree with, and the report
    says so (the demo pair: the right map, found from most seeds and frames)."""
    import importlib.resources
    from pathlib import Path

    import ud2e.match.matcher as matcher_module
    from ud2e.match.matcher import Matcher
    from ud2e.match.options import MatchOptions
    from ud2e.mesh.io import load_mesh

    assets = Path(str(importlib.resources.files("ud2e") / "assets"))
    monkeypatch.setattr(matcher_module, "judge_score", lambda orientation, ratio, belief: 0.0)
    monkeypatch.setattr(matcher_module, "settled", lambda *args, **kwargs: False)  # route the shortlist
    target = load_mesh(assets / "demo_target.ply")
    truth = np.load(assets / "demo_truth.npz")["target_of_source"]
    result = Matcher.from_checkpoint().match(assets / "demo_source.ply", (target.verts, target.faces),
                                             MatchOptions(picture=False))
    counted = [c for c in result.report["frame"]["candidates"] if "votes" in c]
    kept = [c for c in counted if c.get("kept")]
    assert len(counted) == 2 and len(kept) == 1 and kept[0]["votes"] >= max(c["votes"] for c in counted)
    assert 100 * np.linalg.norm(target.verts[result.correspondence] - target.verts[truth], axis=1).mean() < 3.0


def test_a_sure_pair_whose_first_route_keeps_the_orientation_is_settled_by_it():
    from ud2e.match.candidates import settled

    assert settled(0.85, False, unsure=False, alike=False)
    assert not settled(0.85, False, unsure=True, alike=False)  # an unsure estimate: the others are routed
    assert not settled(0.5, False, unsure=False, alike=False)  # a doubtful map
    assert not settled(0.85, True, unsure=False, alike=False)  # its spectral stage flipped the seed's sense
    assert not settled(0.85, False, unsure=False, alike=True)  # the identity seed screened much better
    assert not settled(None, False, unsure=False, alike=False)  # no orientation to read (a point cloud)


def test_the_demo_pair_is_settled_by_its_first_route():
    """Both estimates sure, the first route's map right: one candidate routed, the rest screened only."""
    import importlib.resources
    from pathlib import Path

    from ud2e.match.matcher import Matcher
    from ud2e.match.options import MatchOptions

    assets = Path(str(importlib.resources.files("ud2e") / "assets"))
    result = Matcher.from_checkpoint().match(assets / "demo_source.ply", assets / "demo_target.ply",
                                             MatchOptions(picture=False))
    rows = result.report["frame"]["candidates"]
    assert [c.get("routed", False) for c in rows].count(True) == 1 and rows[0].get("kept") and len(rows) >= 6
