"""Tests for ud2e.mesh.spectral: Laplace-Beltrami eigenbasis and farthest-point samples."""

import inspect
import math

import numpy as np
import pytest
import trimesh

from ud2e.mesh.sampling import farthest_point_samples
from ud2e.mesh.spectral import laplace_beltrami_basis


@pytest.fixture(scope="module")
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_unit_area_sphere_has_the_analytic_spectrum(sphere):
    # Area 1: radius^2 = 1 / (4 pi); eigenvalues l (l + 1) / r^2 = 4 pi l (l + 1), multiplicity 2 l + 1.
    basis = laplace_beltrami_basis(*sphere, k=9)
    expected = [0.0] + [8 * math.pi] * 3 + [24 * math.pi] * 5
    assert basis.evals[0] == pytest.approx(0.0, abs=1e-3)
    np.testing.assert_allclose(basis.evals[1:], expected[1:], rtol=0.03)
    assert basis.evecs.shape == (len(sphere[0]), 9) and basis.evecs.dtype == np.float32


def test_basis_is_mass_orthonormal_and_starts_constant(sphere):
    basis = laplace_beltrami_basis(*sphere, k=12)
    assert basis.mass.sum() == pytest.approx(1.0, rel=1e-5)
    gram = basis.evecs.T.astype(np.float64) @ (basis.mass[:, None] * basis.evecs)
    np.testing.assert_allclose(gram, np.eye(12), atol=1e-4)
    assert np.ptp(basis.evecs[:, 0]) < 1e-3 * np.abs(basis.evecs[:, 0]).mean()


def test_scale_and_position_do_not_change_the_spectrum(sphere):
    verts, faces = sphere
    a = laplace_beltrami_basis(verts, faces, k=6)
    b = laplace_beltrami_basis(1000.0 * verts + 5.0, faces, k=6)
    np.testing.assert_allclose(a.evals[1:], b.evals[1:], rtol=1e-4)


def test_point_cloud_gets_a_basis_too(sphere):
    basis = laplace_beltrami_basis(sphere[0], np.zeros((0, 3), dtype=np.int64), k=4)
    assert basis.evals[0] == pytest.approx(0.0, abs=1e-2)
    np.testing.assert_allclose(basis.evals[1:4], 8 * math.pi, rtol=0.1)


def test_bad_inputs(sphere):
    verts, faces = sphere
    with pytest.raises(ValueError, match=r"k must be in \[1, 641\] for 642 vertices, got 642"):
        laplace_beltrami_basis(verts, faces, k=642)
    bad = verts.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        laplace_beltrami_basis(bad, faces, k=4)
    with pytest.raises(ValueError, match=r"verts must be \(V, 3\)"):
        inspect.unwrap(laplace_beltrami_basis)(verts[:, :2], faces, k=4)


def test_farthest_point_samples_are_distinct_spread_and_deterministic(sphere):
    verts = sphere[0]
    samples = farthest_point_samples(verts, 50)
    assert len(set(samples.tolist())) == 50 and samples[0] == 0
    np.testing.assert_array_equal(samples, farthest_point_samples(verts, 50))
    # Naive reference: greedy farthest point by loops.
    chosen = [0]
    for _ in range(49):
        dist = [min(np.linalg.norm(verts[i] - verts[j]) for j in chosen) for i in range(len(verts))]
        chosen.append(int(np.argmax(dist)))
    np.testing.assert_array_equal(samples, chosen)
    gaps = np.linalg.norm(verts[samples][:, None] - verts[samples][None], axis=2) + 10 * np.eye(50)
    assert gaps.min() > 0.2  # about the spacing of 50 points on a unit sphere
    assert len(farthest_point_samples(verts, 10_000)) == len(verts)
    with pytest.raises(ValueError, match="count must be >= 1"):
        farthest_point_samples(verts, 0)


def test_a_basis_interpolated_from_a_decimation_matches_the_full_one():
    """The first eigenfunctions of a 600-vertex decimation, read at the 2562 full vertices, agree with the
    full mesh's own (up to sign; eigenvalues 1-4 are distinct on this body)."""
    from ud2e.mesh.decimate import decimate_mesh
    from ud2e.mesh.spectral import interpolated_basis
    from tests.mesh.test_zoomout import bumpy_body

    verts, faces, _ = bumpy_body(4)
    full = laplace_beltrami_basis(verts, faces, 6)
    coarse = decimate_mesh(verts, faces, 600)
    read = interpolated_basis(verts, coarse.verts, coarse.faces, 6)
    assert read.shape == (len(verts), 6)
    mass = full.mass.astype(np.float64)
    for i in range(1, 5):
        a, b = full.evecs[:, i].astype(np.float64), read[:, i]
        cosine = abs((mass * a * b).sum()) / np.sqrt((mass * a * a).sum() * (mass * b * b).sum())
        assert cosine > 0.98, (i, cosine)
    same = interpolated_basis(verts, verts, faces, 6)  # a mesh read on itself: its own basis
    np.testing.assert_allclose(np.abs(same), np.abs(full.evecs), atol=1e-4)


def test_loose_pieces_take_no_eigenpair_and_read_the_main_piece(sphere):
    """A body with three small spheres beside it: the basis is the body's own (the pieces would each take a
    constant eigenfunction at eigenvalue 0), and a piece's vertices read their nearest body vertex."""
    import trimesh

    verts, faces = sphere
    alone = laplace_beltrami_basis(verts, faces, 12)
    ball = trimesh.creation.icosphere(subdivisions=1, radius=0.05)
    scene_v, scene_f = [verts], [faces]
    for k, offset in enumerate(([2.0, 0, 0], [0, 2.0, 0], [0, 0, 2.0])):
        scene_v.append(np.asarray(ball.vertices) + offset)
        scene_f.append(np.asarray(ball.faces) + sum(len(v) for v in scene_v[:-1]))
    scene = laplace_beltrami_basis(np.concatenate(scene_v), np.concatenate(scene_f), 12)
    np.testing.assert_allclose(scene.evals, alone.evals, rtol=1e-4, atol=1e-4)
    assert (scene.evals[1:] > 1e-3).all()  # one zero eigenvalue: the body's constant, none for the pieces
    n = len(verts)
    np.testing.assert_allclose(np.abs(scene.evecs[:n]), np.abs(alone.evecs), atol=2e-3)
    assert np.all(scene.mass[n:] == 0.0) and scene.mass.sum() == pytest.approx(1.0, rel=1e-5)
    nearest = np.argmin(np.linalg.norm(verts[None] - scene_v[1][:, None], axis=2), axis=1)
    np.testing.assert_array_equal(scene.evecs[n:n + len(scene_v[1])], scene.evecs[nearest])


def test_farthest_point_samples_agree_with_a_naive_search():
    """Each sample is the point farthest from all samples before it (a naive O(S^2 V) reference)."""
    points = np.random.default_rng(4).normal(size=(400, 3))
    chosen = [7]
    for _ in range(39):
        gaps = np.min(np.linalg.norm(points[:, None] - points[chosen][None], axis=2), axis=1)
        chosen.append(int(np.argmax(gaps)))
    assert farthest_point_samples(points, 40, start=7).tolist() == chosen
