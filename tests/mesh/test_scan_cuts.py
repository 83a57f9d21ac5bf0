"""Scan cuts (`ud2e.mesh.scan_cuts`): what a camera sees of a sphere and of one sheet behind another, holes that
remove the asked share of the area, and the kept indices that carry ground truth over."""

import numpy as np
import pytest
import trimesh

from ud2e.mesh.scan_cuts import camera_direction, cut_holes, single_view, view_direction


def _sphere():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(sphere.vertices), np.asarray(sphere.faces)


def _sheet(size: float, z: float, n: int = 12):
    """A square grid of n x n vertices in the plane z, facing +Z (counter-clockwise seen from +Z)."""
    x, y = np.meshgrid(np.linspace(-size, size, n), np.linspace(-size, size, n))
    verts = np.stack([x.ravel(), y.ravel(), np.full(n * n, z)], axis=1)
    k = np.arange(n * n).reshape(n, n)[:-1, :-1].ravel()
    faces = np.concatenate([np.stack([k, k + 1, k + n + 1], 1), np.stack([k, k + n + 1, k + n], 1)])
    return verts, faces


def _area(verts, faces):
    t = verts[faces]
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()


def test_view_directions_name_the_usual_cameras():
    np.testing.assert_allclose(view_direction(0), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(view_direction(180), [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(view_direction(90), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(view_direction(0, 90), [0, 1, 0], atol=1e-12)


def test_a_sphere_seen_from_the_front_keeps_its_front_half():
    verts, faces = _sphere()
    cut = single_view(verts, faces, view_direction(0))
    np.testing.assert_array_equal(cut.verts, verts[cut.kept])
    assert cut.verts[:, 2].min() > -0.15  # nothing of the back
    front = np.flatnonzero(verts[:, 2] > 0.3)  # facing the camera well beyond grazing: all seen
    assert np.isin(front, cut.kept).all()
    assert 0.35 < _area(cut.verts, cut.faces) / _area(verts, faces) < 0.5
    # every kept triangle is a triangle of the input, through kept
    original = {tuple(sorted(f)) for f in faces.tolist()}
    assert all(tuple(sorted(f)) in original for f in cut.kept[cut.faces].tolist())


def test_a_sheet_behind_another_is_hidden_from_the_front_and_seen_from_the_back():
    front_v, front_f = _sheet(1.0, 0.0)
    back_v, back_f = _sheet(0.5, -0.5)
    back_f = back_f[:, ::-1]  # the back sheet faces -Z, away from the front one
    verts = np.concatenate([front_v, back_v])
    faces = np.concatenate([front_f, back_f + len(front_v)])
    ahead = single_view(verts, faces, view_direction(0))
    np.testing.assert_array_equal(ahead.kept, np.arange(len(front_v)))  # the front sheet whole, nothing behind
    behind = single_view(verts, faces, view_direction(180))
    np.testing.assert_array_equal(behind.kept, len(front_v) + np.arange(len(back_v)))  # the front sheet faces away


def test_holes_remove_about_the_share_asked_in_patches():
    verts, faces = _sphere()
    for seed in range(3):
        cut = cut_holes(verts, faces, share=0.1, patches=8, seed=seed)
        removed = 1.0 - _area(cut.verts, cut.faces) / _area(verts, faces)
        assert 0.05 < removed <= 0.1 + 1e-9  # overlapping patches remove a little less
        np.testing.assert_array_equal(cut.verts, verts[cut.kept])
    a, b = cut_holes(verts, faces, seed=1), cut_holes(verts, faces, seed=1)
    np.testing.assert_array_equal(a.faces, b.faces)


def test_bad_inputs_say_what_arrived():
    verts, faces = _sphere()
    with pytest.raises(ValueError, match="non-zero"):
        single_view(verts, faces, np.zeros(3))
    with pytest.raises(ValueError, match="F > 0"):
        single_view(verts, np.zeros((0, 3), dtype=np.int64), view_direction(0))
    with pytest.raises(ValueError, match="share"):
        cut_holes(verts, faces, share=1.5)
    with pytest.raises(ValueError, match="patches"):
        cut_holes(verts, faces, patches=0)


def test_camera_direction_of_a_hemisphere_a_patch_and_a_closed_sphere():
    """Known answers: the normals of a hemisphere sum to pi r^2 along its axis over an area of 2 pi r^2 (0.5);
    a flat patch's to its area (1); a closed surface's to 0."""
    sphere = trimesh.creation.icosphere(subdivisions=4)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    axis = np.array([0.6, 0.0, 0.8])
    front = faces[verts[faces].mean(axis=1) @ axis > 0]
    direction, strength = camera_direction(verts, front)
    np.testing.assert_allclose(direction, axis, atol=0.01)
    assert abs(strength - 0.5) < 0.01
    assert camera_direction(verts, faces)[1] < 1e-6
    square = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    direction, strength = camera_direction(square, np.array([[0, 1, 2], [0, 2, 3]]))
    np.testing.assert_allclose(direction, [0.0, 0.0, 1.0])
    assert strength == pytest.approx(1.0)
    view = single_view(verts, faces, axis)
    direction, strength = camera_direction(view.verts, view.faces)
    # the view keeps the triangles facing the camera by more than GRAZING (0.1): a cap to cos 0.1, whose normals
    # sum to pi r^2 (1 - 0.1^2) over 2 pi r^2 (1 - 0.1): 0.55
    assert np.degrees(np.arccos(direction @ axis)) < 2.0 and abs(strength - 0.55) < 0.01
