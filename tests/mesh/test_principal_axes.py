import numpy as np
import pytest

from ud2e.mesh.principal_axes import (AXIS_ROTATIONS, nearest_axis_rotation, principal_frame, random_rotations,
                                      rotation_angle)


def _skewed_cloud(rng, n=4000):
    """Points with spreads 3 > 2 > 1 along x, y, z and a positive third moment along x and y."""
    return rng.gamma(2.0, size=(n, 3)) * np.array([3.0, 2.0, 1.0])


def test_the_axis_rotations_are_the_24_proper_rotations_of_the_cube():
    assert AXIS_ROTATIONS.shape == (24, 3, 3)
    assert np.allclose(AXIS_ROTATIONS[0], np.eye(3))
    assert np.allclose(np.linalg.det(AXIS_ROTATIONS), 1.0)
    assert len({r.tobytes() for r in AXIS_ROTATIONS}) == 24
    products = {np.round(a @ b).astype(int).tobytes() for a in AXIS_ROTATIONS for b in AXIS_ROTATIONS}
    assert products == {r.astype(int).tobytes() for r in AXIS_ROTATIONS}  # a group


def test_principal_frame_recovers_a_known_rotation():
    rng = np.random.default_rng(0)
    cloud = _skewed_cloud(rng)
    rot = random_rotations(rng, 1)[0]
    center, axes = principal_frame(cloud @ rot.T + np.array([5.0, -2.0, 1.0]))
    assert rotation_angle(axes, rot.T) < 3.0  # the frame undoes the rotation (signs fixed by the skew)
    assert np.allclose(center, cloud.mean(axis=0) @ rot.T + np.array([5.0, -2.0, 1.0]))
    assert np.isclose(np.linalg.det(axes), 1.0)


def test_principal_frame_refuses_too_few_points():
    with pytest.raises(ValueError, match="P >= 4"):
        principal_frame(np.zeros((3, 3)))


def test_nearest_axis_rotation_and_angles():
    rng = np.random.default_rng(1)
    small = random_rotations(rng, 50, max_degrees=30.0)
    assert rotation_angle(small, np.eye(3)).max() <= 30.0 + 1e-9
    for k in (0, 5, 17):
        assert nearest_axis_rotation(small[k] @ AXIS_ROTATIONS[k]) == k
    quarter = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    assert np.isclose(rotation_angle(quarter, np.eye(3)), 90.0)


def test_random_rotations_are_rotations_spread_over_so3():
    rots = random_rotations(np.random.default_rng(2), 2000)
    assert np.allclose(rots @ rots.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(rots), 1.0)
    # uniform on SO(3): the angle's density is (1 - cos t) / pi, so its mean is pi/2 + 2/pi radians
    assert abs(np.radians(rotation_angle(rots, np.eye(3))).mean() - (np.pi / 2 + 2 / np.pi)) < 0.05
