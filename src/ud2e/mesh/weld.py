"""Merging the duplicate vertices of triangle soups (STL files and the like) into one shared vertex each.

An STL file stores every triangle with its own three corners, so a body of 13,776 triangles arrives as
41,328 loose vertices: no two triangles share a vertex, every triangle is its own connected component, and
a matcher sees dust instead of a surface. Welding corners that sit at exactly the same position restores
the surface.

Order (documented, relied on by correspondence files): the merged vertices are the distinct corner
positions in order of first appearance, reading the file's triangles in order and each triangle's corners
in order (corner 0, 1, 2). Faces keep their order and winding. `-0.0` and `0.0` count as the same
coordinate; nothing else is rounded, so corners that differ in the last bit stay apart.

Shapes: verts (V, 3) file vertices, faces (F, 3), merged verts (U, 3) with U <= V, index (V,).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from jaxtyping import Float, Int

__all__ = ["Welded", "is_triangle_soup", "merge_duplicate_vertices"]


class Welded(NamedTuple):
    """A mesh with its coincident vertices merged.

    Attributes:
        verts: (U, 3) distinct positions, in order of first appearance in the faces.
        faces: (F, 3) the same triangles, indexing `verts`.
        index: (V,) for every input vertex, the merged vertex it became.
    """

    verts: np.ndarray
    faces: np.ndarray
    index: np.ndarray


def is_triangle_soup(faces: Int[np.ndarray, "F 3"], num_verts: int) -> bool:
    """True when every vertex is the corner of exactly one triangle (no triangle shares a vertex)."""
    faces = np.asarray(faces)
    if len(faces) == 0 or num_verts != faces.size:
        return False
    return bool((np.bincount(faces.ravel(), minlength=num_verts) == 1).all())


def merge_duplicate_vertices(verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"]) -> Welded:
    """Merge vertices at exactly the same position (see the module docstring for the order).

    Args:
        verts: (V, 3) positions.
        faces: (F, 3) vertex indices in [0, V).

    Returns:
        The welded mesh. Vertices no face uses come after the used ones, in input order.
    """
    verts = np.asarray(verts, dtype=np.float64) + 0.0  # + 0.0 turns -0.0 into 0.0
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"verts must be (V, 3), got {verts.shape}")
    # Reading order: every corner of every face, then the vertices no face uses.
    unused = np.setdiff1d(np.arange(len(verts)), faces.ravel(), assume_unique=False)
    reading = np.concatenate([faces.ravel(), unused])
    _, first, inverse = np.unique(verts[reading], axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))  # sorted-unique id -> order of appearance
    merged_of_reading = rank[inverse]
    index = np.empty(len(verts), dtype=np.int64)
    index[reading] = merged_of_reading  # a vertex used twice gets the same id both times
    merged = np.empty((len(first), 3))
    merged[merged_of_reading] = verts[reading]
    return Welded(verts=merged, faces=index[faces], index=index)
