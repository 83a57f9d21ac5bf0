"""Closest points on a triangle mesh, as barycentric coordinates of the triangles they lie on.

The closest point of a triangle to a query is found by the Voronoi regions of its corners and edges
(Ericson, Real-Time Collision Detection, section 5.1.5), vectorized over all pairs: NumPy alone.

Shapes: points (P, 3), verts (V, 3), faces (F, 3), barycentric coordinates (P, 3).
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float, Int
from scipy.spatial import cKDTree


__all__ = ["closest_points_on_mesh"]


def closest_points_on_mesh(
    points: Float[np.ndarray, "P 3"], verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"], *,
    candidates: int = 16, chunk: int = 65536,
) -> tuple[np.ndarray, np.ndarray]:
    """Closest surface point of every query: (face index (P,), barycentric coordinates (P, 3)).

    Candidate triangles are the `candidates` faces with the nearest centroids; the exact closest point on
    each is computed (`closest_on_triangles`) and the nearest kept.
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
        weights = closest_on_triangles(triangles[cand.ravel()], repeated)
        closest = np.einsum("pk,pkd->pd", weights, triangles[cand.ravel()])
        distance = ((closest - repeated) ** 2).sum(axis=1).reshape(len(query), k)
        best = distance.argmin(axis=1)
        rows = np.arange(len(query))
        face_index[start : start + chunk] = cand[rows, best]
        bary[start : start + chunk] = weights.reshape(len(query), k, 3)[rows, best]
    return face_index, bary


def closest_on_triangles(triangles: Float[np.ndarray, "P 3 3"], points: Float[np.ndarray, "P 3"]) -> np.ndarray:
    """Barycentric coordinates (P, 3) of the point of each triangle closest to its query point. A degenerate
    (zero-area) triangle whose query falls in its face region gives its corner nearest to the query weight 1."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    ab, ac = b - a, c - a

    def dot(u, v):
        return np.einsum("pd,pd->p", u, v)

    ap, bp, cp = points - a, points - b, points - c
    d1, d2, d3, d4, d5, d6 = dot(ab, ap), dot(ac, ap), dot(ab, bp), dot(ac, bp), dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v, w = vb / denom, vc / denom  # inside the face
        bary = np.stack([1.0 - v - w, v, w], axis=1)
        # the regions of edges and corners, applied so that Ericson's earlier tests win: BC, AC, C, AB, B, A
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        edge_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
        bary[edge_bc] = np.stack([np.zeros_like(t), 1.0 - t, t], axis=1)[edge_bc]
        t = d2 / (d2 - d6)
        edge_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        bary[edge_ac] = np.stack([1.0 - t, np.zeros_like(t), t], axis=1)[edge_ac]
        bary[(d6 >= 0) & (d5 <= d6)] = (0.0, 0.0, 1.0)
        t = d1 / (d1 - d3)
        edge_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        bary[edge_ab] = np.stack([1.0 - t, t, np.zeros_like(t)], axis=1)[edge_ab]
        bary[(d3 >= 0) & (d4 <= d3)] = (0.0, 1.0, 0.0)
        bary[(d1 <= 0) & (d2 <= 0)] = (1.0, 0.0, 0.0)
    bad = ~np.isfinite(bary).all(axis=1)
    if bad.any():  # zero-area triangles
        corner = np.linalg.norm(triangles[bad] - points[bad, None], axis=2).argmin(axis=1)
        bary[bad] = np.eye(3)[corner]
    return bary
