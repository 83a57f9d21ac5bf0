"""`--frame estimate`: the demo pair matched with its target in 0, 90 and 180 degree turns and one random 3D
rotation; each asserts the error of the map against the known correspondence, not only the warnings.

Measured: 2.10 cm mean vertex error in every orientation with the estimated frame (2.12 upright in the given
frame); in the given frame the turned targets fail (18.95 cm at 90 degrees, 30.4 at 180 and random), which
the control below checks, so that the orientation tests cannot pass without the estimator.
"""

import importlib.resources
from pathlib import Path

import numpy as np
import pytest

from ud2e.match.matcher import Matcher
from ud2e.match.options import MatchOptions
from ud2e.mesh.frame import yaw_rotation
from ud2e.mesh.io import load_mesh
from ud2e.mesh.principal_axes import random_rotations, rotation_angle

ASSETS = Path(str(importlib.resources.files("ud2e") / "assets"))
ROTATIONS = {"0": yaw_rotation(0.0), "90": yaw_rotation(90.0), "180": yaw_rotation(180.0),
             "random": random_rotations(np.random.default_rng(0), 1)[0]}


@pytest.fixture(scope="module")
def pair():
    source, target = load_mesh(ASSETS / "demo_source.ply"), load_mesh(ASSETS / "demo_target.ply")
    return source, target, np.load(ASSETS / "demo_truth.npz")["target_of_source"], Matcher.from_checkpoint()


def _error_cm(pair, rotation, frame):
    source, target, truth, matcher = pair
    verts = target.verts @ rotation.T
    result = matcher.match((source.verts, source.faces), (verts, target.faces), MatchOptions(picture=False, frame=frame))
    return 100 * np.linalg.norm(verts[result.correspondence] - verts[truth], axis=1).mean(), result


@pytest.mark.parametrize("name", list(ROTATIONS))
def test_the_estimated_frame_matches_a_target_in_any_orientation(pair, name):
    error, result = _error_cm(pair, ROTATIONS[name], "estimate")
    assert error < 3.0, f"{name}: {error:.2f} cm"
    assert result.report["warnings"] == []
    estimate = result.report["frame"]["target_estimate"]
    # the target's estimated frame carries the applied rotation: its rotation times the applied one is the
    # estimate of the unrotated target (the estimator is equivariant)
    upright = pair[3]._frame_estimator.estimate(pair[1].verts, pair[1].faces).rotation
    assert rotation_angle(np.array(estimate["rotation"]) @ ROTATIONS[name], upright) < 0.5
    assert 0 < estimate["confidence"] <= 1


def test_without_the_estimate_a_turned_target_fails(pair):
    assert _error_cm(pair, ROTATIONS["180"], "given")[0] > 10.0


DOUBT = "the map may be wrong"


@pytest.mark.parametrize("name", ["90", "180"])
def test_a_wrong_given_frame_is_doubted_by_the_estimated_frames_try(pair, name):
    """--frame given on a turned target: the map is wrong and kept (the caller chose the frame), and the warning
    says why: matched in the target's estimated frame, the refit fits better and the map differs."""
    error, result = _error_cm(pair, ROTATIONS[name], "given")
    assert error > 10.0, f"{name}: {error:.2f} cm (the given frame's map is kept)"
    check = result.report["frame"]["given_check"]
    assert check["target"]["degrees_from_given"] > 60 and check["source"]["degrees_from_given"] < 20
    trial = check["estimated_frames_try"]
    assert trial["arap_residual"] < trial["given_arap_residual"] and trial["maps_apart"] > 0.05
    doubts = [w for w in result.report["warnings"] if w.startswith(DOUBT) and "looks turned" in w]
    assert len(doubts) == 1 and "the target" in doubts[0] and "the source" not in doubts[0]


def test_a_right_given_frame_is_not_doubted_and_costs_no_second_match(pair):
    """The control: the upright pair in the given frame is right, both estimates agree with it, nothing more is
    matched and nothing is warned."""
    error, result = _error_cm(pair, ROTATIONS["0"], "given")
    assert error < 3.0
    check = result.report["frame"]["given_check"]
    assert set(check) == {"source", "target"} and "estimated_frames_try" not in check
    assert result.report["warnings"] == []


def test_without_a_route_a_confidently_turned_given_frame_is_warned(pair):
    source, target, _, matcher = pair
    verts = target.verts @ ROTATIONS["180"].T
    result = matcher.match((source.verts, source.faces), (verts, target.faces),
                           MatchOptions(picture=False, frame="given", spectral_k=0))
    assert any("the target" in w and "looks turned" in w for w in result.report["warnings"])
    upright = matcher.match((source.verts, source.faces), (target.verts, target.faces),
                            MatchOptions(picture=False, frame="given", spectral_k=0))
    assert not any("looks turned" in w for w in upright.report["warnings"])


def test_the_frame_option_is_checked():
    with pytest.raises(ValueError, match="--frame must be one of"):
        MatchOptions(frame="guess")
    with pytest.raises(ValueError, match="it needs --frame given"):
        MatchOptions(turns=4)  # the default frame is estimated
    assert MatchOptions(turns=4, frame="given").turns == 4


class _DoubtfulEstimator:
    """Answers a half turn with a low confidence; with `sure_first`, the first input (the source) gets the
    right answer (the identity) with a high one."""

    def __init__(self, sure_first=False):
        self.calls = 0
        self.sure_first = sure_first

    def estimate(self, verts, faces=None, *, up=None):
        from ud2e.core.frame_estimator import FrameEstimate

        self.calls += 1
        if self.sure_first and self.calls == 1:
            return FrameEstimate(rotation=np.eye(3), center=np.zeros(3), confidence=0.99)
        return FrameEstimate(rotation=yaw_rotation(180.0), center=np.zeros(3), confidence=0.3)


def test_a_wrong_estimate_loses_to_its_half_turn_in_the_judge(pair):
    """The target's estimate is a half turn (confidence 0.3): its half-turn variant (the right frame) is a
    candidate too, and the judge keeps it over the estimate, so the match is right and the report says why."""
    source, target, truth, _ = pair
    matcher = Matcher.from_checkpoint()
    matcher._frame_estimator = _DoubtfulEstimator(sure_first=True)
    result = matcher.match((source.verts, source.faces), (target.verts, target.faces),
                           MatchOptions(picture=False, frame="estimate"))
    frame = result.report["frame"]
    assert frame["target_estimate"]["frame_used"] == "half-turn" and frame["source_estimate"]["frame_used"] == "estimate"
    assert np.allclose(frame["target_rotation"], np.eye(3), atol=1e-6)
    routed = [c for c in frame["candidates"] if c.get("routed")]
    kept = [c for c in frame["candidates"] if c.get("kept")]
    assert len(kept) == 1 and kept[0]["judge_score"] == max(c["judge_score"] for c in routed)
    assert {c["target_frame"] for c in frame["candidates"]} >= {"estimate", "half-turn"}
    error = 100 * np.linalg.norm(target.verts[result.correspondence] - target.verts[truth], axis=1).mean()
    assert error < 3.0  # the half turn was not applied


def test_without_a_route_a_doubtful_estimate_keeps_the_given_frame_and_says_so(pair):
    from ud2e.match.frames import FRAME_DOUBT

    source, target, truth, _ = pair
    matcher = Matcher.from_checkpoint()
    matcher._frame_estimator = _DoubtfulEstimator()
    result = matcher.match((source.verts, source.faces), (target.verts, target.faces),
                           MatchOptions(picture=False, frame="estimate", spectral_k=0))
    assert 0.3 < FRAME_DOUBT
    assert sum("estimated frame is uncertain" in w for w in result.report["warnings"]) == 2
    assert result.report["frame"]["target_estimate"]["used"] is False
    assert "tries" not in result.report["frame"]


class _TurnedEstimator:
    """Says the target (the second input) is turned half round, with the given confidence; the source upright."""

    def __init__(self, confidence):
        self.confidence, self.calls = confidence, 0

    def estimate(self, verts, faces=None, *, up=None):
        from ud2e.core.frame_estimator import FrameEstimate

        self.calls += 1
        if self.calls % 2 == 1:
            return FrameEstimate(rotation=np.eye(3), center=np.zeros(3), confidence=0.99)
        return FrameEstimate(rotation=yaw_rotation(180.0), center=np.zeros(3), confidence=self.confidence)


@pytest.mark.parametrize("confidence", [0.99, 0.8])  # sure, and checked but unsure
def test_a_sure_estimate_doubts_the_given_frame_even_where_the_residual_does_not(pair, confidence):
    """A body turned back to front can be fitted almost rigidly the wrong way round, so the residual alone may
    prefer a wrong given frame (measured on FAUST: 5 of 34 half-turned targets). Here the upright demo pair with
    an estimator that wrongly says the target is half turned: the given frame's refit wins on residual, the
    maps differ, and only a sure estimate (>= FRAME_SURE) doubts the kept map; an unsure one does not."""
    source, target, truth, _ = pair
    matcher = Matcher.from_checkpoint()
    matcher._frame_estimator = _TurnedEstimator(confidence)
    result = matcher.match((source.verts, source.faces), (target.verts, target.faces),
                           MatchOptions(picture=False, frame="given"))
    assert 100 * np.linalg.norm(target.verts[result.correspondence] - target.verts[truth], axis=1).mean() < 3.0
    trial = result.report["frame"]["given_check"]["estimated_frames_try"]
    assert trial["given_arap_residual"] < trial["arap_residual"] and trial["maps_apart"] > 0.05
    doubted = any(w.startswith(DOUBT) and "looks turned" in w for w in result.report["warnings"])
    assert doubted == (confidence >= 0.9)
