"""Tests of ud2e.mesh.zoomout: nearest rows against a k-d tree, functional maps of known maps, and ZoomOut
recovering a permutation and a remeshing from a corrupted seed."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from ud2e.mesh.spectral import laplace_beltrami_basis
from ud2e.mesh.zoomout import (functional_map, nearest_rows, refine_map_spectrally, refine_map_through_decimation,
                               zoomout)


def bumpy_body(subdivisions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An ellipsoid with smooth bumps that break every symmetry (vertices, faces, unit directions)."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    dirs = np.asarray(sphere.vertices)
    bumps = 0.25 * np.exp(-8 * np.square(dirs - [0.6, 0.7, 0.4]).sum(1)) \
        + 0.15 * np.exp(-10 * np.square(dirs - [-0.8, 0.1, 0.5]).sum(1)) \
        + 0.1 * np.exp(-12 * np.square(dirs - [0.1, -0.9, -0.3]).sum(1))
    verts = dirs * (1.0 + bumps)[:, None] * [1.0, 1.6, 0.7]
    return verts, np.asarray(sphere.faces), dirs


def corrupted(truth: np.ndarray, verts: np.ndarray, neighbours: int, seed: int = 0) -> np.ndarray:
    """Each entry of a map replaced by one of its `neighbours` nearest vertices at random (a noisy seed)."""
    rng = np.random.default_rng(seed)
    _, near = cKDTree(verts).query(verts[truth], k=neighbours)
    return near[np.arange(len(truth)), rng.integers(0, neighbours, len(truth))]


def test_nearest_rows_agree_with_a_kd_tree():
    rng = np.random.default_rng(0)
    points, queries = rng.normal(size=(500, 40)), rng.normal(size=(300, 40))
    np.testing.assert_array_equal(nearest_rows(queries, points, chunk=64), cKDTree(points).query(queries)[1])
    with pytest.raises(ValueError, match="share D"):
        nearest_rows(queries, points[:, :10])


def test_the_identity_map_induces_the_identity_functional_map():
    verts, faces, _ = bumpy_body(3)
    phi = laplace_beltrami_basis(verts, faces, 20).evecs.astype(np.float64)
    np.testing.assert_allclose(functional_map(phi, phi, np.arange(len(verts))), np.eye(20), atol=1e-6)


def test_zoomout_recovers_a_permutation_from_a_noisy_seed():
    verts, faces, _ = bumpy_body(3)  # 642 vertices
    perm = np.random.default_rng(1).permutation(len(verts))
    target_verts = verts[perm]  # target vertex j is source vertex perm[j]
    target_faces = np.argsort(perm)[faces]
    seed = corrupted(perm, verts, neighbours=6)
    assert (seed == perm).mean() < 0.3
    refined = refine_map_spectrally(verts, faces, target_verts, target_faces, seed, k=40, samples=642)
    assert (refined.target_to_source == perm).mean() > 0.95
    assert (refined.source_to_target[perm] == np.arange(len(verts))).mean() > 0.95
    assert set(refined.seconds) == {"basis", "zoomout", "full_resolution"}


def test_zoomout_maps_a_remeshed_copy_closer_than_its_seed():
    src_verts, src_faces, src_dirs = bumpy_body(4)  # 2562 vertices
    tgt_verts, tgt_faces, tgt_dirs = bumpy_body(3)  # 642 vertices, other connectivity
    truth = cKDTree(src_dirs).query(tgt_dirs)[1]  # same point of the body: the same direction
    seed = corrupted(truth, src_verts, neighbours=150)
    edge = np.linalg.norm(src_verts[src_faces[:, 0]] - src_verts[src_faces[:, 1]], axis=1).mean()

    def error(t2s):  # mean distance on the source, in mean source edge lengths
        return np.linalg.norm(src_verts[t2s] - src_verts[truth], axis=1).mean() / edge

    refined = refine_map_spectrally(src_verts, src_faces, tgt_verts, tgt_faces, seed, k=60, samples=800)
    assert error(seed) > 3.0
    assert error(refined.target_to_source) < 1.0
    s2t_truth = cKDTree(tgt_dirs).query(src_dirs)[1]
    assert np.linalg.norm(tgt_verts[refined.source_to_target] - tgt_verts[s2t_truth], axis=1).mean() < 2 * edge


def test_zoomout_checks_its_arguments():
    phi = np.eye(10)
    with pytest.raises(ValueError, match="differ in size"):
        zoomout(phi, phi[:, :5], np.arange(10))
    with pytest.raises(ValueError, match="k_start"):
        zoomout(phi, phi, np.arange(10), k_start=20)
    verts, faces, _ = bumpy_body(2)
    with pytest.raises(ValueError, match="seed map"):
        refine_map_spectrally(verts, faces, verts, faces, np.arange(len(verts)) + 1, k=10)


def test_large_shapes_are_refined_between_their_decimations():
    """A permuted copy of a 2562-vertex body through 600-vertex decimations: the map, refined between the
    decimations and read at full resolution, is far better than its noisy seed and reaches the full vertices."""
    from ud2e.mesh.decimate import decimate_mesh

    verts, faces, _ = bumpy_body(4)
    perm = np.random.default_rng(2).permutation(len(verts))
    target_verts, target_faces = verts[perm], np.argsort(perm)[faces]
    coarse_s = decimate_mesh(verts, faces, target_verts=600)
    coarse_t = decimate_mesh(target_verts, target_faces, target_verts=600)
    seed = corrupted(perm, verts, neighbours=150)
    refined = refine_map_through_decimation(verts, tuple(coarse_s), target_verts, tuple(coarse_t), seed, k=40,
                                            samples=600)
    coarse_edge = np.linalg.norm(coarse_s.verts[coarse_s.faces[:, 0]] - coarse_s.verts[coarse_s.faces[:, 1]],
                                 axis=1).mean()

    def error(t2s):
        return np.linalg.norm(verts[t2s] - verts[perm], axis=1).mean()

    assert error(seed) > 1.5 * coarse_edge
    s2t_error = np.linalg.norm(target_verts[refined.source_to_target] - verts, axis=1).mean()
    print(f"coarse edge {coarse_edge:.4f}: t2s {error(refined.target_to_source):.4f}, s2t {s2t_error:.4f}, "
          f"distinct targets {len(np.unique(refined.source_to_target))} of {len(verts)}")
    # read at full resolution, not carried from the decimation: finer than the decimated vertices' spacing, and
    # reaching most full-resolution vertices (carried back, at most the 600 decimated ones' nearest would be)
    assert error(refined.target_to_source) < 0.3 * coarse_edge and s2t_error < 0.3 * coarse_edge
    assert len(np.unique(refined.source_to_target)) > 0.8 * len(verts)
    assert len(np.unique(refined.target_to_source)) > 0.8 * len(verts)
    assert refined.source_to_target.shape == (len(verts),) and refined.target_to_source.shape == (len(verts),)


def test_zoomout_least_squares_through_one_qr_match_a_fresh_lstsq():
    verts, faces, _ = bumpy_body(2)
    phi = laplace_beltrami_basis(verts, faces, 15).evecs.astype(np.float64)
    seed = corrupted(np.arange(len(verts)), verts, neighbours=4)
    fmap, _ = zoomout(phi, phi, seed, k_start=15)  # one iteration at the full size
    np.testing.assert_allclose(fmap, functional_map(phi, phi, seed), atol=1e-4)


def test_the_anchor_keeps_a_symmetric_shape_on_the_side_of_the_deformation():
    """An ellipsoid is mirror-symmetric, so ZoomOut from a mirrored seed stays mirrored (it is blind to
    symmetry); anchored to the true positions (the deformation's), it recovers the right map."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    verts, faces = np.asarray(sphere.vertices) * [1.0, 1.6, 0.7], np.asarray(sphere.faces)
    perm = np.random.default_rng(3).permutation(len(verts))
    target_verts, target_faces = verts[perm], np.argsort(perm)[faces]
    mirrored = cKDTree(verts).query(target_verts * [-1.0, 1.0, 1.0])[1]
    plain = refine_map_spectrally(verts, faces, target_verts, target_faces, mirrored, k=30, samples=642)
    anchored = refine_map_spectrally(verts, faces, target_verts, target_faces, mirrored, k=30, samples=642,
                                     anchor=verts, anchor_weight=20.0)  # a whole-body mirror needs a strong one
    edge = np.linalg.norm(verts[faces[:, 0]] - verts[faces[:, 1]], axis=1).mean()

    def error(t2s):  # mean distance from each target vertex's source to the true one, in edge lengths
        return np.linalg.norm(verts[t2s] - verts[perm], axis=1).mean() / edge

    assert error(mirrored) > 5.0 and error(plain.target_to_source) > 5.0
    assert error(anchored.target_to_source) < 1.0


def test_bases_of_decimated_copies_read_at_full_resolution_refine_as_well():
    from ud2e.mesh.decimate import decimate_mesh

    verts, faces, _ = bumpy_body(4)  # 2562 vertices
    perm = np.random.default_rng(4).permutation(len(verts))
    target_verts, target_faces = verts[perm], np.argsort(perm)[faces]
    coarse_s, coarse_t = decimate_mesh(verts, faces, 800), decimate_mesh(target_verts, target_faces, 800)
    seed = corrupted(perm, verts, neighbours=40)
    refined = refine_map_spectrally(verts, faces, target_verts, target_faces, seed, k=40, samples=600,
                                    source_coarse=(coarse_s.verts, coarse_s.faces),
                                    target_coarse=(coarse_t.verts, coarse_t.faces), anchor=verts, both_ways=False)
    edge = np.linalg.norm(verts[faces[:, 0]] - verts[faces[:, 1]], axis=1).mean()

    def error(s2t):  # mean distance from each source vertex's image to its true image, in edge lengths
        return np.linalg.norm(target_verts[s2t] - verts, axis=1).mean() / edge

    assert np.linalg.norm(verts[seed] - verts[perm], axis=1).mean() / edge > 2.0  # the seed, target -> source
    assert error(refined.source_to_target) < 0.5
    assert refined.target_to_source is None


def test_the_nearest_row_among_a_guess_neighbours_against_a_naive_search():
    """`_nearest_among`, grouped by guess, against a loop over every query of its candidates (the vertices
    nearest in space to its guessed row's vertex, as many as the function takes) with exact differences."""
    from scipy.spatial import cKDTree

    from ud2e.mesh.zoomout import NEAR_CANDIDATES, _nearest_among

    rng = np.random.default_rng(0)
    row_verts = rng.normal(size=(900, 3))
    rows = np.hstack([rng.normal(size=(900, 12)), row_verts])
    queries = rows[rng.integers(0, 900, size=700)] + 0.3 * rng.normal(size=(700, 15))
    guess = rng.integers(0, 900, size=700) % 97  # few guesses, shared by many queries
    found = _nearest_among(queries, rows, row_verts, guess, num_coarse=100)
    count = max(16, NEAR_CANDIDATES * -(-900 // 100))
    tree = cKDTree(row_verts)
    naive = []
    for query, guessed in zip(queries, guess):
        candidates = tree.query(row_verts[guessed], k=count)[1]
        naive.append(candidates[np.argmin(((rows[candidates] - query) ** 2).sum(axis=1))])
    assert (found == np.array(naive)).all()
