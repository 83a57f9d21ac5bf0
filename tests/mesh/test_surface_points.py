"""Closest points searched near a given vertex (`ud2e.mesh.surface_points`): known answers, a brute-force
reference over the same rings, and points that stay on their own sheet when another passes close."""

import numpy as np
import pytest
import trimesh

from ud2e.mesh.closest import closest_points_on_mesh
from ud2e.mesh.surface_points import closest_points_near_vertices, ring_faces


def icosphere(subdivisions: int = 2, noise: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces, dtype=np.int64)
    return verts + noise * np.random.default_rng(seed).normal(size=verts.shape), faces


def grid(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """An n x m grid of unit squares' corners in the plane z = 0, each square split into two triangles."""
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(m, dtype=float), indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(n * m)], axis=1)
    index = np.arange(n * m).reshape(n, m)
    a, b, c, d = index[:-1, :-1].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    return verts, np.concatenate([np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1)])


def naive_ring_faces(faces: np.ndarray, seed: int, rings: int) -> set[int]:
    """Ring by ring, in plain Python: the triangles holding a reached vertex, then their corners."""
    reached, found = {seed}, set()
    for _ in range(rings):
        found = {f for f, tri in enumerate(faces.tolist()) if reached & set(tri)}
        reached = {v for f in found for v in faces[f].tolist()}
    return found


def test_a_vertex_maps_onto_itself_one_hot():
    verts, faces = icosphere(2, noise=0.02)
    found = closest_points_near_vertices(verts, np.arange(len(verts)), verts, faces)
    np.testing.assert_array_equal(found.points, verts)
    assert found.face.dtype == np.int64 and found.face.shape == (len(verts),)
    assert found.barycentric.shape == (len(verts), 3) and found.barycentric.dtype == np.float64
    assert np.all(np.sort(found.barycentric, axis=1) == [0.0, 0.0, 1.0])  # one-hot
    corner = faces[found.face, found.barycentric.argmax(axis=1)]
    np.testing.assert_array_equal(corner, np.arange(len(verts)))


def test_ring_faces_of_a_fan_by_hand():
    """A hexagon fan around vertex 0 (rim 1..6): vertex 0 holds all six triangles, a rim vertex two; two rings
    of a rim vertex reach every triangle."""
    rim = np.arange(1, 7)
    faces = np.stack([np.zeros(6, dtype=np.int64), rim, np.roll(rim, -1)], axis=1)
    rings = ring_faces(faces, 7, np.array([0, 1]), 1).toarray()
    assert rings[0].tolist() == [1] * 6
    assert np.flatnonzero(rings[1]).tolist() == [0, 5]  # the triangles (0, 1, 2) and (0, 6, 1)
    assert ring_faces(faces, 7, np.array([1]), 2).toarray().tolist() == [[1] * 6]


@pytest.mark.parametrize("rings", [1, 2, 3])
def test_ring_faces_agree_with_a_plain_search(rings):
    verts, faces = icosphere(1)
    seeds = np.arange(len(verts))
    found = ring_faces(faces, len(verts), seeds, rings)
    for seed in seeds:
        assert set(found[seed].indices.tolist()) == naive_ring_faces(faces, seed, rings)


@pytest.mark.parametrize("rings", [1, 2, 3])
def test_agrees_with_a_brute_force_search_over_the_same_rings(rings):
    """Queries up to a few edges from their vertex: the nearest point over every candidate triangle
    (trimesh's closest point per triangle, a loop over queries) is what is returned, and the triangle is one
    of the candidates."""
    verts, faces = icosphere(2, noise=0.03, seed=1)
    rng = np.random.default_rng(2)
    near = rng.integers(0, len(verts), size=150)
    points = verts[near] + 0.3 * rng.normal(size=(150, 3))  # edges are about 0.3 long
    found = closest_points_near_vertices(points, near, verts, faces, rings=rings)
    for i, (p, v) in enumerate(zip(points, near)):
        candidates = sorted(naive_ring_faces(faces, v, rings))
        triangles = verts[faces[candidates]]
        closest = trimesh.triangles.closest_point(triangles, np.repeat(p[None], len(candidates), axis=0))
        best = np.sqrt(((closest - p) ** 2).sum(axis=1)).min()
        assert found.face[i] in candidates
        assert np.linalg.norm(found.points[i] - p) == pytest.approx(best, abs=1e-9)
    np.testing.assert_allclose(found.points, np.einsum("pk,pkd->pd", found.barycentric, verts[faces[found.face]]))


def test_barycentric_coordinates_are_non_negative_and_sum_to_one():
    verts, faces = icosphere(2, noise=0.05, seed=3)
    rng = np.random.default_rng(4)
    near = rng.integers(0, len(verts), size=2000)
    points = verts[near] + rng.normal(size=(2000, 3)) * rng.choice([0.01, 0.3, 3.0], size=(2000, 1))
    bary = closest_points_near_vertices(points, near, verts, faces, rings=2).barycentric
    assert (bary >= 0).all()
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-12)


def test_a_point_stays_on_its_own_sheet_when_the_other_is_nearer():
    """Two parallel sheets 0.1 apart (unit edges): a point mapped to the lower sheet but deformed to 0.09 above
    it, nearer the upper one, stays on the lower sheet, just below where it was (the unrestricted closest
    point would take the upper sheet)."""
    lower_verts, lower_faces = grid(6, 6)
    upper_verts = lower_verts + [0.0, 0.0, 0.1]
    verts = np.concatenate([lower_verts, upper_verts])
    faces = np.concatenate([lower_faces, lower_faces + len(lower_verts)])
    near = np.array([14, 15, 21])  # inner vertices of the lower sheet
    points = lower_verts[near] + [[0.3, 0.2, 0.09], [-0.4, 0.1, 0.09], [0.0, 0.0, 0.09]]
    unrestricted, _ = closest_points_on_mesh(points, verts, faces)
    assert (unrestricted >= len(lower_faces)).all()  # the trap is real
    found = closest_points_near_vertices(points, near, verts, faces)
    assert (found.face < len(lower_faces)).all()
    np.testing.assert_allclose(found.points, points * [1.0, 1.0, 0.0], atol=1e-12)


def test_a_point_stays_near_its_vertex_on_a_folded_sheet():
    """One strip folded into a U, its arms 0.2 apart but 16 edges apart along the surface: a point mapped to
    the lower arm and deformed next to the upper arm lands within two rings of its vertex."""
    flat, faces = grid(25, 3)
    x = flat[:, 0]
    bend = np.clip((x - 10) / 4.0, 0.0, 1.0) * np.pi  # x in [10, 14] is the fold, a half circle of radius 0.1
    radius = 4.0 / np.pi
    folded = np.stack([np.where(x < 10, x, np.where(x > 14, 10 - (x - 14), 10 + radius * np.sin(bend))),
                       flat[:, 1], np.where(x < 10, 0.0, radius * (1 - np.cos(bend)))], axis=1)
    folded[:, 2] *= 0.2 / (2 * radius)  # squash the fold: the arms 0.2 apart
    v = 4 * 3 + 1  # x = 4 on the lower arm; x = 20 lies right above it
    point = folded[v] + [0.0, 0.0, 0.18]
    found = closest_points_near_vertices(point[None], np.array([v]), folded, faces)
    assert int(found.face[0]) in naive_ring_faces(faces, v, 2)
    assert found.points[0, 2] == pytest.approx(0.0) and abs(found.points[0, 0] - 4.0) < 1e-9
    unrestricted, _ = closest_points_on_mesh(point[None], folded, faces)
    assert folded[faces[unrestricted[0]], 2].min() > 0.1  # the upper arm


def test_a_vertex_no_triangle_holds_gets_the_closest_point_of_the_whole_mesh():
    verts, faces = grid(3, 3)
    verts = np.concatenate([verts, [[0.5, 0.5, 2.0]]])  # vertex 9: in no triangle
    points = np.array([[1.2, 0.7, 0.5], [0.1, 0.2, 0.3]])
    found = closest_points_near_vertices(points, np.array([9, 0]), verts, faces)
    np.testing.assert_allclose(found.points, points * [1.0, 1.0, 0.0], atol=1e-12)


def test_no_queries_give_empty_arrays():
    verts, faces = grid(3, 3)
    found = closest_points_near_vertices(np.zeros((0, 3)), np.zeros(0, dtype=np.int64), verts, faces)
    assert found.face.shape == (0,) and found.barycentric.shape == (0, 3) and found.points.shape == (0, 3)


def test_bad_inputs_say_what_arrived():
    verts, faces = grid(3, 3)
    points, near = verts[:2], np.array([0, 1])
    with pytest.raises(ValueError, match="point cloud"):
        closest_points_near_vertices(points, near, verts, np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(ValueError, match=r"near must index the 9 vertices; got values in \[0, 9\]"):
        closest_points_near_vertices(points, np.array([0, 9]), verts, faces)
    with pytest.raises(ValueError, match="rings must be >= 1, got 0"):
        closest_points_near_vertices(points, near, verts, faces, rings=0)
    with pytest.raises(ValueError, match="faces must index the 9 vertices"):
        closest_points_near_vertices(points, near, verts, faces + 1)
