"""Closest points on a mesh (`ud2e.mesh.closest`), degenerate triangles included."""

import warnings

import numpy as np

from ud2e.mesh.closest import closest_points_on_mesh


def test_a_point_above_a_triangle_lands_inside_it():
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    face, bary = closest_points_on_mesh(np.array([[0.25, 0.25, 1.0]]), verts, np.array([[0, 1, 2]]))
    assert face.tolist() == [0] and np.allclose(bary, [[0.5, 0.25, 0.25]])


def test_a_degenerate_triangle_gives_its_nearest_corner_and_no_warning():
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])  # three points on a line: zero area
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, bary = closest_points_on_mesh(np.array([[1.9, 0.5, 0.0]]), verts, np.array([[0, 1, 2]]))
    assert np.isfinite(bary).all() and np.allclose(bary, [[0.0, 0.0, 1.0]])
