"""What the default route reads of one shape alone: its Laplace-Beltrami eigenfunctions and its samples.

Both are intrinsic (the same in any rotation of the shape) and depend on no other shape, so a match computes
them once per input and every try, candidate and screen of the pair reuses them (`ud2e.match.candidates`).
The eigenfunctions are those of the shape's decimation (`PreparedShape.decimation`), read at full resolution
by barycentric blending (`ud2e.mesh.spectral.interpolated_basis`: the same values); a decimation with holes
takes those of its closed copy (`ud2e.mesh.hole_filling`: holes capped, pieces cut apart bridged); the samples are
farthest-point samples of the decimation, whose first n are the n-sample set (greedy farthest-point sampling
from a fixed start), moved to their nearest full-resolution vertices for the full route.

Shapes: decimated (V_d, K), full (V, K); samples (S,).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from ud2e.core.inference import PreparedShape
from ud2e.mesh.checks import largest_component_share
from ud2e.mesh.hole_filling import fill_holes
from ud2e.mesh.map_orientation import SourceReading, source_reading, target_normals
from ud2e.mesh.sampling import farthest_point_samples
from ud2e.mesh.spectral import interpolate_functions, laplace_beltrami_basis

__all__ = ["SPECTRAL_CONNECTED", "SPECTRAL_FULL_RESOLUTION", "ShapeSpectrum", "shape_spectrum"]

SPECTRAL_FULL_RESOLUTION = 20_000  # above this many vertices, the spectral refinement runs on the decimations
SPECTRAL_CONNECTED = 0.5  # the refinement needs one piece holding this share of the decimated vertices (not a soup)


class ShapeSpectrum(NamedTuple):
    """One shape's eigenfunctions and samples (see the module).

    Attributes:
        coarse: (V_d, K) float64 eigenfunctions of the decimation (unit area).
        full: (V, K) float64 the same read at every full-resolution vertex; None above SPECTRAL_FULL_RESOLUTION
            vertices (the route then works between decimations).
        coarse_order: (S_max,) decimated vertices in farthest-point order: any prefix is a sample set.
        samples: (S,) the full-resolution vertices nearest to the first `count` of them (unique, sorted): the
            full route's ZoomOut samples.
        point_cloud: whether the bases are the point-cloud Laplacian's (faces left out).
        evals: (K,) the eigenvalues of the unit-area decimation.
        reading: the orientation score's reading of the decimation as a source (`ud2e.mesh.map_orientation`;
            None for a point cloud).
        verts: (V_d, 3) the decimation's vertices in the frame it was prepared in, and
        normals: (V_d, 3) its unit normals there, for the score of maps onto it (the score does not change when
            the target turns; None for a point cloud).
    """

    coarse: np.ndarray
    full: np.ndarray | None
    coarse_order: np.ndarray
    samples: np.ndarray
    point_cloud: bool
    evals: np.ndarray
    reading: SourceReading | None
    verts: np.ndarray
    normals: np.ndarray | None


def shape_spectrum(shape: PreparedShape, k: int, count: int, *, point_cloud: bool, role: str = "shape"
                   ) -> ShapeSpectrum:
    """The eigenfunctions (k of them, fewer for a tiny decimation) and `count` samples of a prepared shape.

    Args:
        shape: the prepared shape (its decimation is read).
        k: eigenfunctions.
        count: the full route's samples.
        point_cloud: take the point-cloud Laplacian (as both shapes do when either is a point cloud).
        role: "source" or "target", for the error message.

    Raises:
        ValueError: the decimation is not one connected surface, or has no usable eigenbasis.
    """
    dec = shape.decimation
    faces = np.zeros((0, 3), dtype=np.int64) if point_cloud else np.asarray(dec.faces, dtype=np.int64)
    share = largest_component_share(dec.faces, len(dec.verts))
    if share < SPECTRAL_CONNECTED:
        raise ValueError(f"spectral refinement failed: the {role} is not one connected surface (its largest "
                         f"piece holds {100 * share:.1f}% of the decimated vertices)")
    # A decimation with holes takes the eigenfunctions of its closed copy, whose added vertices come last: on 40
    # FAUST pairs with 10% of the target's area removed in 8 holes (+ 3 mm noise) the route's error went from
    # 6.26 to 3.08 cm (with the frame estimated on the closed copy too, `Matcher._estimate_frame`).
    basis_verts, basis_faces = (dec.verts, faces)
    if len(faces):
        basis_verts, basis_faces = fill_holes(dec.verts, faces)[:2]
    k = int(min(k, len(dec.verts) - 1, len(shape.verts) - 1))
    if k < 2:
        raise ValueError(f"spectral refinement failed: the {role} has too few vertices ({len(dec.verts)})")
    try:
        basis = laplace_beltrami_basis(basis_verts, basis_faces, k)
    except (ValueError, RuntimeError) as err:  # eigsh on a degenerate shape
        raise ValueError(f"spectral refinement failed: {str(err).splitlines()[0]}") from None
    coarse = basis.evecs[:len(dec.verts)].astype(np.float64)  # the filled holes' vertices come last
    full = None
    if len(shape.verts) <= SPECTRAL_FULL_RESOLUTION:
        full = interpolate_functions(shape.verts, dec.verts, faces, coarse)
    order = farthest_point_samples(dec.verts, count)
    samples = np.unique(cKDTree(shape.verts).query(np.asarray(dec.verts)[order])[1])
    reading = normals = None
    if len(dec.faces):
        try:
            reading, normals = source_reading(dec.verts, dec.faces), target_normals(dec.verts, dec.faces)
        except ValueError:  # too few patches to read an orientation on: the screen goes without it
            reading = normals = None
    return ShapeSpectrum(coarse, full, order, samples.astype(np.int64), point_cloud,
                         basis.evals.astype(np.float64), reading, np.asarray(dec.verts, dtype=np.float64), normals)
