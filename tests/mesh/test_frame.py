"""Tests for ud2e.mesh.frame: up-axis rotations are proper and land on +Y; units and the per-input size guess."""

import numpy as np
import pytest

from ud2e.mesh.frame import UNIT_FACTORS, human_scale, input_scale, up_axis_rotation, validate_frame

AXES = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1], "-x": [-1, 0, 0], "-y": [0, -1, 0], "-z": [0, 0, -1]}


@pytest.mark.parametrize("axis", list(AXES))
def test_each_up_axis_is_a_proper_rotation_onto_plus_y(axis):
    rot = up_axis_rotation(axis)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    np.testing.assert_allclose(rot @ np.array(AXES[axis], dtype=float), [0, 1, 0], atol=1e-12)


def test_a_z_up_body_facing_minus_y_ends_facing_plus_z():
    np.testing.assert_allclose(up_axis_rotation("z") @ [0.0, -1.0, 0.0], [0, 0, 1], atol=1e-12)


def test_units_and_the_size_guess():
    box = np.array([[0.0, 0.0, 0.0], [0.5, 1.7, 0.3]])
    assert human_scale(box) == 1.0 and input_scale(box, "auto") == 1.0
    assert input_scale(box * 1000, "auto") == pytest.approx(1.9 / (1000 * np.linalg.norm([0.5, 1.7, 0.3])))
    assert input_scale(box * 1000, "mm") == UNIT_FACTORS["mm"] == 0.001
    assert input_scale(box, "in") == 0.0254
    with pytest.raises(ValueError, match="units must be one of"):
        input_scale(box, "furlong")
    with pytest.raises(ValueError, match="up_axis must be one of"):
        validate_frame("up", "auto")
    with pytest.raises(ValueError, match="zero size"):
        human_scale(np.zeros((3, 3)))


def test_yaw_rotation_turns_about_the_vertical():
    from ud2e.mesh.frame import yaw_rotation

    np.testing.assert_allclose(yaw_rotation(90.0) @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(yaw_rotation(90.0) @ [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(yaw_rotation(180.0) @ yaw_rotation(180.0), np.eye(3), atol=1e-12)
