"""Closest points on a mesh (`ud2e.mesh.closest`), degenerate triangles included."""

import warnings

import numpy as np

from ud2e.mesh.closest import closest_points_on_mesh


def test_a_point_above_a_triangle_lands_inside_it():
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    face, bary = closest_points_on_mesh(np.array([[0.25, 0.25, 1.0]]), verts, np.array([[0, 1, 2]]))
    assert face.tolist() == [0] and np.allclose(bary, [[0.5, 0.25, 0.25]])


def test_a_degenerate_triangle_gives_its_closest_point_and_no_warning():
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])  # three points on a line: zero area
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, bary = closest_points_on_mesh(np.array([[1.9, 0.5, 0.0], [0.5, 0.0, 0.0]]), verts, np.array([[0, 1, 2]]))
    assert np.isfinite(bary).all() and np.allclose(bary.sum(axis=1), 1.0)
    assert np.allclose(bary @ verts, [[1.9, 0.0, 0.0], [0.5, 0.0, 0.0]])


def test_closest_points_agree_with_a_brute_force_search():
    """Random triangles and queries: the Voronoi-region answer against the best of dense samples of each
    triangle (a naive reference, within its sampling step)."""
    from ud2e.mesh.closest import closest_on_triangles

    rng = np.random.default_rng(1)
    triangles, points = rng.normal(size=(300, 3, 3)), 2 * rng.normal(size=(300, 3))
    found = np.einsum("pk,pkd->pd", closest_on_triangles(triangles, points), triangles)
    s, t = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    keep = s + t <= 1
    weights = np.stack([1 - s[keep] - t[keep], s[keep], t[keep]], axis=1)  # (S, 3)
    samples = np.einsum("sk,pkd->psd", weights, triangles)
    naive = np.linalg.norm(samples - points[:, None], axis=2).min(axis=1)
    ours = np.linalg.norm(found - points, axis=1)
    assert np.all(ours <= naive + 1e-12) and np.all(naive - ours < 0.05)
