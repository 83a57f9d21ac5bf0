"""Laplace-Beltrami eigenbasis of a mesh or point cloud, and well-spread sample points on it.

The operator is the intrinsic-Delaunay cotangent Laplacian with a lumped mass matrix of `robust-laplacian`
(Sharp and Crane 2020), which stays well defined on non-manifold meshes and point clouds. The generalized
problem L phi = lambda M phi is solved by scipy's `eigsh` in shift-invert mode around a small negative shift.
The mesh is scaled to unit total area first, so eigenvalues compare across shapes of any size and units,
and the eigenvectors are M-orthonormal with M summing to 1 (entries of order 1).

Shapes: verts (V, 3), faces (F, 3) -> SpectralBasis(evecs (V, k), evals (k,), mass (V,)); samples (S,).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse.linalg as sla
from jaxtyping import Float, Int
from scipy.spatial import cKDTree

from ud2e.mesh.checks import largest_component
from ud2e.mesh.closest import closest_points_on_mesh

__all__ = ["SpectralBasis", "interpolate_functions", "interpolated_basis", "laplace_beltrami_basis"]

# Shift for shift-invert: just below the zero eigenvalue, so the factorized matrix L - shift M is definite. The
# first non-zero eigenvalue of a unit-area synthetic body measured 5.3-6.3 (3 bodies), so -1e-6 sits next to the
# constant eigenfunction's 0 only, and far below every other eigenvalue.
_SHIFT = -1e-6
POINT_NEIGHBOURS = 4  # coarse points blended for a point cloud in `interpolated_basis`


class SpectralBasis(NamedTuple):
    """The first k Laplace-Beltrami eigenpairs of a shape scaled to unit area.

    Attributes:
        evecs: (V, k) float32 eigenfunctions, M-orthonormal (evecs.T @ diag(mass) @ evecs = I).
        evals: (k,) float32 eigenvalues, ascending, the first one 0 (up to rounding) for a connected shape.
        mass: (V,) float32 lumped vertex areas of the unit-area shape (they sum to 1).
    """

    evecs: np.ndarray
    evals: np.ndarray
    mass: np.ndarray


def _require_robust_laplacian():
    try:
        import robust_laplacian
    except ImportError as err:  # pragma: no cover - a dependency of the package
        raise ImportError("the spectral basis needs robust-laplacian: pip install robust-laplacian") from err
    return robust_laplacian


def laplace_beltrami_basis(
    verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"], k: int = 30
) -> SpectralBasis:
    """The first `k` eigenpairs of the Laplace-Beltrami operator of a mesh (or point cloud: no faces).

    Args:
        verts: (V, 3) positions, any units (the shape is scaled to unit area first).
        faces: (F, 3) triangles; (0, 3) for a point cloud.
        k: number of eigenpairs, 1 <= k < V.

    A mesh of several pieces (a body with loose parts, an extra object, vertices no face uses) takes the basis
    of its largest piece: each other piece would otherwise take an eigenpair of its own (its constant
    function at eigenvalue 0) out of the k. Every vertex off that piece reads the eigenfunctions of its nearest
    vertex on it, with mass 0, so the basis stays M-orthonormal.

    Returns:
        SpectralBasis of the unit-area shape (its largest piece).

    Raises:
        ValueError: too few vertices for k, non-finite positions, or a shape of zero area.
    """
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"verts must be (V, 3), got {verts.shape}")
    if not 1 <= k < len(verts):
        raise ValueError(f"k must be in [1, {len(verts) - 1}] for {len(verts)} vertices, got {k}")
    if not np.isfinite(verts).all():
        raise ValueError("verts hold non-finite values")
    if len(faces):
        main, _ = largest_component(faces, len(verts))
        if len(main) < len(verts):  # loose pieces or unused vertices: the basis of the largest piece
            return _largest_piece_basis(verts, faces, k, main)
    rl = _require_robust_laplacian()
    centred = verts - verts.mean(axis=0)
    lap, mass = rl.mesh_laplacian(centred, faces) if len(faces) else rl.point_cloud_laplacian(centred)
    area = float(mass.diagonal().sum())
    if not area > 0:
        raise ValueError(f"the shape has no area ({area})")
    # Scaling lengths by s scales the mass by s^2 and leaves the cotangent stiffness unchanged.
    mass = mass / area
    # A seeded start vector: ARPACK's default is random, which makes a basis (and the maps built on it) differ
    # from run to run inside repeated eigenvalues.
    start = np.random.default_rng(0).standard_normal(len(verts))
    evals, evecs = sla.eigsh(lap.tocsc(), k=k, M=mass.tocsc(), sigma=_SHIFT, which="LM", v0=start)
    order = np.argsort(evals)
    evals, evecs = np.clip(evals[order], 0.0, None), evecs[:, order]
    return SpectralBasis(evecs.astype(np.float32), evals.astype(np.float32),
                         np.asarray(mass.diagonal(), dtype=np.float32))


def _largest_piece_basis(verts: np.ndarray, faces: np.ndarray, k: int, main: np.ndarray) -> SpectralBasis:
    """`laplace_beltrami_basis` of the piece `main` (its vertex indices), spread to the other vertices."""
    inside = np.zeros(len(verts), dtype=bool)
    inside[main] = True
    renumber = np.full(len(verts), -1, dtype=np.int64)
    renumber[main] = np.arange(len(main))
    piece_faces = renumber[faces[inside[faces].all(axis=1)]]
    if not 1 <= k < len(main):
        raise ValueError(f"k must be in [1, {len(main) - 1}] for the {len(main)} vertices of the largest piece, got {k}")
    piece = laplace_beltrami_basis(verts[main], piece_faces, k)
    nearest = main[cKDTree(verts[main]).query(verts)[1]]  # itself for a vertex of the piece
    mass = np.zeros(len(verts), dtype=np.float32)
    mass[main] = piece.mass
    return SpectralBasis(piece.evecs[renumber[nearest]], piece.evals, mass)


def interpolated_basis(
    verts: Float[np.ndarray, "V 3"], coarse_verts: Float[np.ndarray, "C 3"], coarse_faces: Int[np.ndarray, "G 3"],
    k: int,
) -> Float[np.ndarray, "V k"]:
    """The first `k` eigenfunctions of a coarse copy of a shape (a decimation), read at the full vertices.

    Each vertex takes the barycentric blend of the coarse eigenfunctions at its closest point on the coarse
    mesh; for a point cloud (no faces), the blend of its POINT_NEIGHBOURS nearest coarse points weighted by
    inverse squared distance (a point on a coarse point takes its values), which is smooth where reading the
    nearest coarse point was piecewise constant. Low frequencies are smooth, so a 2757-vertex
    decimation of a 7k-vertex body carries the first 100 of them well at 2.5x less cost.

    Args:
        verts: (V, 3) full-resolution positions.
        coarse_verts, coarse_faces: the coarse shape, in the same frame; (0, 3) faces for a point cloud.
        k: number of eigenfunctions, 1 <= k < C.

    Returns:
        (V, k) float64 eigenfunctions (of the unit-area coarse shape, see `laplace_beltrami_basis`).
    """
    coarse_faces = np.asarray(coarse_faces, dtype=np.int64).reshape(-1, 3)
    evecs = laplace_beltrami_basis(coarse_verts, coarse_faces, k).evecs
    return interpolate_functions(verts, coarse_verts, coarse_faces, evecs)


def interpolate_functions(
    verts: Float[np.ndarray, "V 3"], coarse_verts: Float[np.ndarray, "C 3"], coarse_faces: Int[np.ndarray, "G 3"],
    values: Float[np.ndarray, "C k"],
) -> Float[np.ndarray, "V k"]:
    """Functions on a coarse copy of a shape (one value per coarse vertex and column) read at the full
    vertices, as `interpolated_basis` reads its eigenfunctions."""
    coarse_faces = np.asarray(coarse_faces, dtype=np.int64).reshape(-1, 3)
    evecs = np.asarray(values, dtype=np.float64)
    verts = np.asarray(verts, dtype=np.float64)
    if len(coarse_faces) == 0:  # a point cloud: inverse-square-distance blend of the 4 nearest coarse points
        distance, index = cKDTree(coarse_verts).query(verts, k=min(POINT_NEIGHBOURS, len(coarse_verts)))
        weight = 1.0 / np.maximum(distance, 1e-12) ** 2
        weight /= weight.sum(axis=1, keepdims=True)
        return np.einsum("vn,vnk->vk", weight, evecs[index])
    # 6 candidate triangles (not 16): a slightly farther triangle blends almost the same values, 3x faster.
    face, bary = closest_points_on_mesh(verts, np.asarray(coarse_verts, dtype=np.float64), coarse_faces, candidates=6)
    return np.einsum("vc,vck->vk", bary, evecs[coarse_faces[face]])
