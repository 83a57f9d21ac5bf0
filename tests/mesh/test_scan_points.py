import numpy as np
from scipy.spatial import cKDTree

from ud2e.mesh.scan_points import (ScanDefects, estimate_normals, point_features, rotate_features, scan_defects,
                                   surface_points)

SQUARE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])


def test_surface_points_lie_on_the_mesh_uniformly_by_area():
    # two triangles of areas 1/2 (x <= 1) and 3/2 (x >= 1, a wider one): a quarter of the points on the first
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [4, 0, 0], [4, 1, 0]])
    faces = np.array([[0, 1, 2], [1, 3, 4]])
    points, normals = surface_points(verts, faces, 20000, np.random.default_rng(0))
    assert np.allclose(points[:, 2], 0.0) and points[:, 1].min() >= 0 and points[:, 1].max() <= 1
    assert abs(np.mean(points[:, 0] < 1) - 0.25) < 0.02
    assert np.allclose(np.abs(normals[:, 2]), 1.0)


def test_surface_points_of_a_point_cloud_are_its_points():
    cloud = np.random.default_rng(1).normal(size=(50, 3))
    points, normals = surface_points(cloud, np.zeros((0, 3), dtype=np.int64), 30, np.random.default_rng(2))
    assert normals is None and len({tuple(p) for p in points}) == 30
    assert all((np.isclose(cloud, p).all(axis=1)).any() for p in points)


def test_holes_remove_the_points_near_their_centre():
    rng = np.random.default_rng(3)
    points = rng.uniform(-1, 1, size=(5000, 3))
    defects = ScanDefects(noise=0.0, hole_chance=1.0, holes=1, hole_radius=(0.5, 0.5), view_chance=0.0)
    out, no_normals = scan_defects(points, None, 3000, rng, defects)
    intact, _ = scan_defects(points, None, 3000, rng, ScanDefects(noise=0.0, hole_chance=0.0, view_chance=0.0))
    assert out.shape == intact.shape == (3000, 3) and no_normals is None
    # some input point (the hole's centre) has no output point within the radius; without the hole, none
    assert cKDTree(out).query(points)[0].max() >= 0.5 - 1e-9
    assert cKDTree(intact).query(points)[0].max() < 0.3


def test_a_single_view_keeps_the_points_facing_one_way():
    rng = np.random.default_rng(4)
    normals = rng.normal(size=(4000, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    points = normals.copy()  # a unit sphere
    out, kept = scan_defects(points, normals, 2000, rng, ScanDefects(noise=0.0, hole_chance=0.0, view_chance=1.0))
    assert np.allclose(out, kept)  # a point of the unit sphere is its own normal, and they travel together
    mean = out.mean(axis=0)  # a hemisphere: its centroid sits 0.5 from the centre, along the view
    assert 0.4 < np.linalg.norm(mean) < 0.6
    assert (out @ (mean / np.linalg.norm(mean)) > -0.15).all()  # (the centroid misses the view by a few degrees)


def test_estimated_normals_of_a_sphere_point_outward():
    rng = np.random.default_rng(5)
    points = rng.normal(size=(2000, 3))
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    assert np.einsum("pi,pi->p", estimate_normals(points), points).min() > 0.95


def test_features_rotate_positions_and_normals_alike():
    from ud2e.mesh.principal_axes import random_rotations

    rng = np.random.default_rng(6)
    points, normals = surface_points(SQUARE, np.array([[0, 1, 2], [0, 2, 3]]), 50, rng)
    features = point_features(points, normals, True)
    rot = random_rotations(rng, 1)[0]
    turned = rotate_features(features, rot)
    assert np.allclose(turned[:, :3], points @ rot.T) and np.allclose(turned[:, 3:], normals @ rot.T)
    assert point_features(points, None, False).shape == (50, 3)
