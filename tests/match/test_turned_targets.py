"""A target turned about the vertical, or lying Z-up, is matched about as well as the unturned one (within 1.5x
of its error) by the default route, whose frames are estimated (`MatchOptions.frame`); no warning excuses a
miss. The bundled model on the bundled demo pair (synthetic bodies with a known correspondence); in the given
frame, `--turns 4` recovers a target turned back to front."""

import importlib.resources
from pathlib import Path

import numpy as np
import pytest

from ud2e.match.matcher import Matcher
from ud2e.match.options import MatchOptions
from ud2e.mesh.frame import yaw_rotation
from ud2e.mesh.io import load_mesh

ASSETS = Path(str(importlib.resources.files("ud2e") / "assets"))
SOURCE = ASSETS / "demo_source.ply"


@pytest.fixture(scope="module")
def pair():
    target = load_mesh(ASSETS / "demo_target.ply")
    truth = np.load(ASSETS / "demo_truth.npz")["target_of_source"].astype(np.int64)
    return Matcher.from_checkpoint(), target, truth


def error(result, target, truth) -> float:
    """Mean distance (m) between the predicted and the true target vertex of every source vertex."""
    return float(np.linalg.norm(target.verts[result.correspondence] - target.verts[truth], axis=1).mean())


@pytest.fixture(scope="module")
def unturned(pair):
    matcher, target, truth = pair
    result = matcher.match(SOURCE, (target.verts, target.faces), MatchOptions(picture=False))
    return error(result, target, truth)


def test_the_unturned_right_match_is_not_warned_about(pair):
    """Without this, "matched or warned" below would pass on a tool that warns about everything."""
    matcher, target, truth = pair
    result = matcher.match(SOURCE, (target.verts, target.faces), MatchOptions(picture=False))
    assert error(result, target, truth) < 0.04
    assert result.report["warnings"] == []


@pytest.mark.parametrize("degrees", [45, 90, 135, 180])
def test_a_turned_target_is_matched(pair, unturned, degrees):
    matcher, target, truth = pair
    turned = target.verts @ yaw_rotation(degrees).T
    result = matcher.match(SOURCE, (turned, target.faces), MatchOptions(picture=False))
    err = error(result, target, truth)
    print(f"turned {degrees}: error {100 * err:.1f} cm (unturned {100 * unturned:.1f})")
    assert err <= 1.5 * unturned
    assert result.report["warnings"] == []


def test_a_z_up_target_is_matched(pair, unturned):
    matcher, target, truth = pair
    z_up = target.verts[:, [0, 2, 1]] * [1.0, -1.0, 1.0]  # Y up -> Z up (a rotation: +Y -> +Z, +Z -> -Y)
    result = matcher.match(SOURCE, (z_up, target.faces), MatchOptions(picture=False))
    assert error(result, target, truth) <= 1.5 * unturned


def test_turns_recover_a_target_turned_back_to_front(pair, unturned):
    matcher, target, truth = pair
    turned = target.verts @ yaw_rotation(180).T
    result = matcher.match(SOURCE, (turned, target.faces), MatchOptions(picture=False, turns=4, frame="given"))
    assert result.report["turns"]["chosen_deg"] == 180.0
    assert error(result, target, truth) <= 1.5 * unturned

