"""Whether a vertex map keeps the surface's orientation (a left-right mirrored map reverses it).

Every source triangle is carried by the map onto three target vertices; the map keeps the orientation there
when the carried triangle, in the source's vertex order, faces the same way as the target surface (its normal
agrees with the target's vertex normals). The score is the area-weighted mean of +1 (kept), -1 (reversed) and 0
(collapsed triangles). A correct map between consistently wound meshes scores near +1 (0.95 measured for
FAUST_r ground truth), its mirror image near -1; spectral maps, blind to symmetry, can land on either.

Shapes: source (V, 3), source faces (F, 3), target (W, 3), map (V,).
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float, Int

__all__ = ["orientation_score", "vertex_normals"]


def orientation_score(
    source_verts: Float[np.ndarray, "V 3"], source_faces: Int[np.ndarray, "F 3"],
    target_verts: Float[np.ndarray, "W 3"], target_faces: Int[np.ndarray, "G 3"],
    source_to_target: Int[np.ndarray, " V"],
) -> float:
    """Area-weighted share of source triangles whose image keeps the orientation, minus the share reversed.

    Args:
        source_verts, source_faces: the source mesh (consistently wound).
        target_verts, target_faces: the target mesh (consistently wound; at least one face).
        source_to_target: (V,) target vertex of every source vertex.

    Returns:
        A score in [-1, 1].
    """
    source_faces = np.asarray(source_faces, dtype=np.int64).reshape(-1, 3)
    target_faces = np.asarray(target_faces, dtype=np.int64).reshape(-1, 3)
    if len(source_faces) == 0 or len(target_faces) == 0:
        raise ValueError("the orientation score needs faces on both shapes")
    mapped = np.asarray(source_to_target, dtype=np.int64)[source_faces]  # (F, 3) target vertices
    corners = np.asarray(target_verts, dtype=np.float64)[mapped]
    carried_normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    target_normals = vertex_normals(np.asarray(target_verts, dtype=np.float64), target_faces)
    facing = (carried_normal * target_normals[mapped].sum(axis=1)).sum(axis=1)
    src = np.asarray(source_verts, dtype=np.float64)[source_faces]
    area = 0.5 * np.linalg.norm(np.cross(src[:, 1] - src[:, 0], src[:, 2] - src[:, 0]), axis=1)
    if not area.sum() > 0:
        raise ValueError("the source has no area")
    return float((np.sign(facing) * area).sum() / area.sum())


def vertex_normals(verts: Float[np.ndarray, "W 3"], faces: Int[np.ndarray, "G 3"]) -> np.ndarray:
    """Unit vertex normals: the unit normals of the faces around each vertex, weighted by the face's angle at
    it (as trimesh's `vertex_normals`); zero for a vertex with no face of non-zero area."""
    corners = verts[faces]  # (G, 3, 3)
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
    out = np.zeros_like(verts, dtype=np.float64)
    for k in range(3):
        u = corners[:, (k + 1) % 3] - corners[:, k]
        v = corners[:, (k + 2) % 3] - corners[:, k]
        lengths = np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1)
        cosine = np.divide(np.einsum("gd,gd->g", u, v), lengths, out=np.ones(len(u)), where=lengths > 0)
        np.add.at(out, faces[:, k], normals * np.arccos(np.clip(cosine, -1.0, 1.0))[:, None])
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, length, out=np.zeros_like(out), where=length > 0)
