"""Closest points on a triangle mesh and farthest-point subsampling of point clouds.

Shapes: points (P, 3), verts (V, 3), faces (F, 3), barycentric coordinates (P, 3).
"""

from __future__ import annotations

import numpy as np
import trimesh
from jaxtyping import Float, Int
from scipy.spatial import cKDTree


__all__ = ["closest_points_on_mesh"]


def closest_points_on_mesh(
    points: Float[np.ndarray, "P 3"], verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"], *,
    candidates: int = 16, chunk: int = 65536,
) -> tuple[np.ndarray, np.ndarray]:
    """Closest surface point of every query: (face index (P,), barycentric coordinates (P, 3)).

    Candidate triangles are the `candidates` faces with the nearest centroids; the exact closest point on
    each is computed (trimesh.triangles.closest_point) and the nearest kept.
    """
    triangles = verts[faces]  # (F, 3, 3)
    k = min(candidates, len(faces))
    tree = cKDTree(triangles.mean(axis=1))
    face_index = np.empty(len(points), dtype=np.int64)
    bary = np.empty((len(points), 3))
    for start in range(0, len(points), chunk):
        query = points[start : start + chunk]
        _, cand = tree.query(query, k=k)
        cand = cand.reshape(len(query), k)
        repeated = np.repeat(query, k, axis=0)
        closest = trimesh.triangles.closest_point(triangles[cand.ravel()], repeated)
        distance = ((closest - repeated) ** 2).sum(axis=1).reshape(len(query), k)
        best = distance.argmin(axis=1)
        chosen = cand[np.arange(len(query)), best]
        on_surface = closest.reshape(len(query), k, 3)[np.arange(len(query)), best]
        face_index[start : start + chunk] = chosen
        bary[start : start + chunk] = _barycentric(triangles[chosen], on_surface)
    return face_index, bary


def _barycentric(triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of points on their triangles; a degenerate (zero-area) triangle gives its
    corner nearest to the point weight 1, instead of NaN and a NumPy warning."""
    with np.errstate(divide="ignore", invalid="ignore"):
        bary = trimesh.triangles.points_to_barycentric(triangles, points)
    bad = ~np.isfinite(bary).all(axis=1)
    if bad.any():
        corner = np.linalg.norm(triangles[bad] - points[bad, None], axis=2).argmin(axis=1)
        bary[bad] = np.eye(3)[corner]
    return bary
