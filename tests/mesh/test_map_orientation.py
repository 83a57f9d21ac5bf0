"""Tests of ud2e.mesh.map_orientation: near +1 for maps that keep the orientation and near -1 for mirrored ones,
on skinny triangles and under one-triangle map noise too (where the former per-triangle score falls), against
naive references of the patches, their triangles and their medians."""

import numpy as np
import pytest
import trimesh
from scipy.optimize import minimize
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from ud2e.mesh.decimate import decimate_mesh
from ud2e.mesh.geodesic import edge_graph
from ud2e.mesh.map_orientation import (ORIENTATION_SAMPLES, _area_and_unit_normals, _cloud_normals, _patch_medians,
                                       _source_patches, _validate_inputs, orientation_score,
                                       triangle_orientation_score)

NO_FACES = np.zeros((0, 3), dtype=np.int64)


def symmetric_body(subdivisions: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """An ellipsoid with smooth bumps placed symmetrically in x and nowhere else: its only symmetry is x -> -x."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    dirs = np.asarray(sphere.vertices)
    x, y, z = dirs.T
    bumps = 0.25 * np.exp(-8 * ((np.abs(x) - 0.6) ** 2 + (y - 0.5) ** 2 + (z - 0.4) ** 2)) \
        + 0.15 * np.exp(-10 * (x ** 2 + (y + 0.7) ** 2 + (z - 0.5) ** 2)) \
        + 0.2 * np.exp(-6 * ((np.abs(x) - 0.5) ** 2 + (y + 0.3) ** 2 + (z + 0.6) ** 2))
    return dirs * (1.0 + bumps)[:, None] * [1.0, 1.6, 0.7], np.asarray(sphere.faces)


@pytest.fixture(scope="module")
def body():
    """The symmetric body (2562 vertices), a permuted copy of it, the right map onto the copy and the mirror map
    (each vertex to the copy's vertex nearest its x-reflection)."""
    verts, faces = symmetric_body(4)
    order = np.random.default_rng(0).permutation(len(verts))  # copy vertex k is body vertex order[k]
    right = np.argsort(order)
    copy_verts, copy_faces = verts[order], right[faces]
    mirror = cKDTree(copy_verts).query(verts * [-1.0, 1.0, 1.0])[1]
    assert (verts[order[mirror]] * [-1.0, 1.0, 1.0] - verts).std() < 1e-9  # the bumps are symmetric in x
    return verts, faces, copy_verts, copy_faces, right, mirror


def random_hops(verts: np.ndarray, faces: np.ndarray, start: np.ndarray, hops: int, seed: int = 0) -> np.ndarray:
    """Each entry of a map moved `hops` times to a random neighbour along the target's edges."""
    rng = np.random.default_rng(seed)
    graph = edge_graph(verts, faces)
    graph = (graph + graph.T).tocsr()
    degree = np.diff(graph.indptr)
    at = np.asarray(start).copy()
    for _ in range(hops):
        at = graph.indices[graph.indptr[at] + (rng.random(len(at)) * degree[at]).astype(np.int64)]
    return at


def test_a_right_map_scores_one_and_its_mirror_minus_one(body):
    verts, faces, copy_verts, copy_faces, right, mirror = body
    assert orientation_score(verts, faces, copy_verts, copy_faces, right) == pytest.approx(1.0)
    assert orientation_score(verts, faces, copy_verts, copy_faces, mirror) < -0.9


def test_a_mirrored_target_reverses_the_identity():
    """The identity onto the mirror image of a shape (rewound to face outwards): -1, the other way round."""
    verts, faces = symmetric_body(3)
    verts = verts + [0.0, 0.0, 0.3] * verts[:, :1]  # no longer symmetric
    mirror, mirror_faces = verts * [-1.0, 1.0, 1.0], faces[:, ::-1]
    assert trimesh.Trimesh(mirror, mirror_faces).volume > 0
    assert orientation_score(verts, faces, mirror, mirror_faces, np.arange(len(verts))) == pytest.approx(-1.0)


def test_skinny_triangles_of_a_simplified_target_keep_the_score(body):
    """The right map onto a QEM simplification (each vertex to the nearest decimated vertex): the per-triangle
    score falls (the failing-before check), the patch score does not; the mirror stays below -0.8."""
    verts, faces, copy_verts, copy_faces, _, _ = body
    for count in (1000, 500):
        coarse = decimate_mesh(copy_verts, copy_faces, count)
        tree = cKDTree(coarse.verts)
        right, mirror = tree.query(verts)[1], tree.query(verts * [-1.0, 1.0, 1.0])[1]
        assert triangle_orientation_score(verts, faces, coarse.verts, coarse.faces, right) < 0.5
        assert orientation_score(verts, faces, coarse.verts, coarse.faces, right) > 0.8
        assert orientation_score(verts, faces, coarse.verts, coarse.faces, mirror) < -0.8


def test_a_simplified_source_onto_the_full_target(body):
    """As the matcher calls it: a decimated source (its own vertices and faces) onto the full target."""
    verts, faces, copy_verts, copy_faces, _, _ = body
    coarse = decimate_mesh(verts, faces, 400)
    tree = cKDTree(copy_verts)
    right, mirror = tree.query(coarse.verts)[1], tree.query(coarse.verts * [-1.0, 1.0, 1.0])[1]
    assert orientation_score(coarse.verts, coarse.faces, copy_verts, copy_faces, right) > 0.9
    assert orientation_score(coarse.verts, coarse.faces, copy_verts, copy_faces, mirror) < -0.9


def test_one_edge_of_map_noise_keeps_the_score(body):
    """Every image moved to a random neighbour (one or two edge lengths of noise) folds many single triangles,
    few patches."""
    verts, faces, copy_verts, copy_faces, right, mirror = body
    for hops in (1, 2):
        noisy = random_hops(copy_verts, copy_faces, right, hops)
        assert triangle_orientation_score(verts, faces, copy_verts, copy_faces, noisy) < 0.5
        assert orientation_score(verts, faces, copy_verts, copy_faces, noisy) > 0.8
        flipped = random_hops(copy_verts, copy_faces, mirror, hops, seed=1)
        assert orientation_score(verts, faces, copy_verts, copy_faces, flipped) < -0.8


def test_a_minority_of_wild_images_moves_no_patch(body):
    """20% of the vertices sent anywhere: the patches' geometric medians stay put."""
    verts, faces, copy_verts, copy_faces, right, _ = body
    rng = np.random.default_rng(0)
    wild = right.copy()
    chosen = rng.random(len(wild)) < 0.2
    wild[chosen] = rng.integers(0, len(copy_verts), chosen.sum())
    assert orientation_score(verts, faces, copy_verts, copy_faces, wild) > 0.9


def test_a_map_mirrored_on_part_of_the_shape_scores_the_area_difference(body):
    """Right above a cut, mirrored below: the score is the area kept minus the area reversed (a known answer,
    up to the patches straddling the cut)."""
    verts, faces, copy_verts, copy_faces, right, mirror = body
    area = trimesh.Trimesh(verts, faces, process=False).area_faces
    for cut in (-0.8, 0.0, 0.6):
        kept = verts[faces].mean(axis=1)[:, 1] > cut
        expected = (area[kept].sum() - area[~kept].sum()) / area.sum()
        mixed = np.where(verts[:, 1] > cut, right, mirror)
        assert orientation_score(verts, faces, copy_verts, copy_faces, mixed) == pytest.approx(expected, abs=0.1)


def test_a_random_map_scores_near_zero_and_a_collapsed_one_zero(body):
    verts, faces, copy_verts, copy_faces, _, _ = body
    scattered = np.random.default_rng(0).integers(0, len(copy_verts), len(verts))
    assert abs(orientation_score(verts, faces, copy_verts, copy_faces, scattered)) < 0.15
    assert orientation_score(verts, faces, copy_verts, copy_faces, np.zeros(len(verts), dtype=np.int64)) == 0.0


def test_rigid_motions_and_scale_of_either_shape_change_nothing(body):
    verts, faces, copy_verts, copy_faces, right, mirror = body
    noisy = random_hops(copy_verts, copy_faces, np.where(verts[:, 1] > 0.0, right, mirror), 3)
    base = orientation_score(verts, faces, copy_verts, copy_faces, noisy)
    assert abs(base) < 0.5  # half of it reversed: the invariances are not read on a constant
    rotation = trimesh.transformations.random_rotation_matrix(np.random.default_rng(1).random(3))[:3, :3]
    moved = copy_verts @ rotation.T + [3.0, -1.0, 2.0]
    assert orientation_score(verts, faces, moved, copy_faces, noisy) == pytest.approx(base, abs=1e-9)
    assert orientation_score(verts, faces, 1e3 * copy_verts, copy_faces, noisy) == pytest.approx(base, abs=1e-9)
    assert orientation_score(1e-3 * verts, faces, copy_verts, copy_faces, noisy) == pytest.approx(base, abs=1e-9)


def test_the_seed_and_the_patch_count_barely_matter(body):
    verts, faces, copy_verts, copy_faces, right, mirror = body
    noisy = random_hops(copy_verts, copy_faces, right, 2)
    scores = [orientation_score(verts, faces, copy_verts, copy_faces, noisy, samples=samples, seed=seed)
              for samples in (50, 100, 400) for seed in (0, 1)]
    assert min(scores) > 0.9
    assert orientation_score(verts, faces, copy_verts, copy_faces, mirror, samples=60, seed=3) < -0.9


def test_a_point_cloud_target_gets_normals_of_its_own(body):
    """No faces on the target: its normals come from its points, oriented outwards consistently."""
    verts, faces, copy_verts, _, right, mirror = body
    assert orientation_score(verts, faces, copy_verts, NO_FACES, right) > 0.9
    assert orientation_score(verts, faces, copy_verts, NO_FACES, mirror) < -0.9
    with pytest.raises(ValueError, match="faces"):
        triangle_orientation_score(verts, faces, copy_verts, NO_FACES, right)


def test_point_cloud_normals_turn_outwards_where_the_centroid_would_mislead():
    """On a torus the inner ring's outward normals point at the centroid: the spanning-tree orientation still
    gets every point right (against the mesh's own normals)."""
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=48, minor_sections=24)
    verts, faces = np.asarray(torus.vertices), np.asarray(torus.faces)
    assert trimesh.Trimesh(verts, faces).volume > 0
    _, truth = _area_and_unit_normals(verts, faces)
    inner = np.einsum("vd,vd->v", truth, verts - verts.mean(axis=0)) < 0
    assert inner.mean() > 0.2  # the points a centroid test would turn the wrong way
    assert np.all(np.einsum("vd,vd->v", _cloud_normals(verts), truth) > 0.9)


def test_the_patches_are_geodesic_voronoi_cells_and_their_triangles():
    """Against naive references: every vertex's cell is the sample nearest along the edges (a full Dijkstra
    from each sample), and the triangles are the distinct triples of cells of the faces, found by a loop."""
    verts, faces = symmetric_body(3)
    area, _ = _area_and_unit_normals(verts, faces)
    patches = _source_patches(verts, faces, area, samples=40, seed=2)
    assert len(patches.samples) == 40 and len(np.unique(patches.samples)) == 40
    distance = dijkstra(edge_graph(verts, faces), directed=False, indices=patches.samples)  # (S, V)
    np.testing.assert_array_equal(patches.cell, distance.argmin(axis=0))
    naive = set()
    for face in faces:
        cells = tuple(patches.cell[face])
        if len(set(cells)) == 3:
            naive.add(tuple(sorted(cells)))
    assert set(map(tuple, np.sort(patches.triangles, axis=1))) == naive
    assert len(patches.triangles) == len(naive)


def test_the_patch_centres_are_weighted_geometric_medians():
    """Against a general-purpose minimiser of the weighted sum of distances, cell by cell."""
    rng = np.random.default_rng(0)
    cell = rng.integers(0, 4, 60)
    points = rng.normal(size=(60, 3)) + 5.0 * cell[:, None]
    points[:3] += 40.0  # far outliers, which a mean would follow
    weight = rng.uniform(0.5, 2.0, 60)
    centres = _patch_medians(points, cell, weight, 4)
    for c in range(4):
        p, w = points[cell == c], weight[cell == c]
        best = minimize(lambda x: (w * np.linalg.norm(p - x, axis=1)).sum(), p.mean(axis=0), method="Nelder-Mead",
                        options={"xatol": 1e-8, "fatol": 1e-10, "maxiter": 4000}).x
        spread = np.linalg.norm(p - best, axis=1).mean()
        assert np.linalg.norm(centres[c] - best) < 0.05 * spread


def test_malformed_input_is_refused(body):
    verts, faces, copy_verts, copy_faces, right, _ = body
    cases = [
        ((verts, NO_FACES, copy_verts, copy_faces, right), {}, "faces on the source"),
        ((verts, faces + len(verts), copy_verts, copy_faces, right), {}, "source_faces index"),
        ((verts, faces, copy_verts, copy_faces, right + len(copy_verts)), {}, "the target has"),
        ((np.where(np.arange(len(verts))[:, None] == 5, np.nan, verts), faces, copy_verts, copy_faces, right), {},
         "non-finite"),
        ((verts, faces, copy_verts[:5], NO_FACES, np.zeros(len(verts), dtype=np.int64)), {}, "point-cloud target"),
        ((verts, faces, copy_verts, copy_faces, right), {"samples": 3}, "samples must be"),
        ((np.zeros_like(verts), faces, copy_verts, copy_faces, right), {}, "no area"),
    ]
    for args, kwargs, message in cases:
        with pytest.raises(ValueError, match=message):
            orientation_score(*args, **kwargs)
    # wrong shapes and dtypes: the test suite's jaxtyping check stops them at the call, so the validator's own
    # messages (what a caller without the check sees) are read from it directly
    shapes = [
        ((verts[:, :2], faces, copy_verts, copy_faces, right), "source_verts must be"),
        ((verts, faces, copy_verts, copy_faces[:, :2], right), "target_faces must be"),
        ((verts, faces, copy_verts, copy_faces, right[:-1]), "source_to_target must be"),
        ((verts, faces, copy_verts, copy_faces, right.astype(np.float64)), "integers"),
    ]
    for args, message in shapes:
        with pytest.raises(ValueError, match=message):
            _validate_inputs(*args, ORIENTATION_SAMPLES)
