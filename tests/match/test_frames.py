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
    from ud2e.match.matcher import Matcher

    target = np.random.default_rng(0).normal(size=(50, 3))
    same, other = np.arange(50), np.roll(np.arange(50), 25)
    labels = [("estimate", "estimate"), ("estimate", "alternative 1")]

    def warnings(rival_map, rival):
        return Matcher._frame_warnings([same, rival_map], [0.0116, 0.0120], 0, rival, labels, ("a", "b"), None,
                                       None, target)

    warned = warnings(other, 1)
    assert len(warned) == 1 and "the frame of the pair is uncertain" in warned[0] and "1.03x" in warned[0]
    assert warnings(same, 1) == []
    assert warnings(other, None) == []
