"""ud2e.core.spectrum: one shape's eigenfunctions for the route; a shape with holes takes its closed copy's.
Known answer: the first non-zero eigenvalues of a unit-area sphere, l (l + 1) 4 pi = 8 pi (three of them)."""

import numpy as np
import torch
import trimesh

from ud2e.config import GeometryConfig
from ud2e.core.inference import prepare_shape
from ud2e.core.spectrum import shape_spectrum

SPHERE_FIRST = 8 * np.pi


def _spectrum(verts, faces):
    shape = prepare_shape(verts, faces, GeometryConfig(decimate_to=600), generator=torch.Generator().manual_seed(0))
    return shape, shape_spectrum(shape, 10, 200, point_cloud=False)


def test_a_sphere_cut_in_two_keeps_the_whole_spheres_eigenvalues_and_one_row_per_vertex():
    mesh = trimesh.creation.icosphere(subdivisions=4)
    verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    banded = faces[np.abs(verts[faces].mean(axis=1)[:, 2]) > 0.12]  # a band all around: two pieces
    used = np.unique(banded)
    renumber = np.full(len(verts), -1)
    renumber[used] = np.arange(len(used))
    shape, spectrum = _spectrum(verts[used], renumber[banded])
    np.testing.assert_allclose(spectrum.evals[1:4], SPHERE_FIRST, rtol=0.12)
    assert spectrum.coarse.shape == (len(shape.decimation.verts), 10)
    assert spectrum.full.shape == (len(shape.verts), 10)
    # both halves carry the first eigenfunctions (the largest piece's basis alone gives the smaller half its
    # nearest vertex's values: a constant over it)
    lower = shape.decimation.verts[:, 2] < 0
    assert np.ptp(spectrum.coarse[lower, 1:4], axis=0).min() > 0.5 and np.ptp(spectrum.coarse[~lower, 1:4], axis=0).min() > 0.5
