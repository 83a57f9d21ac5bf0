"""Quadric-error decimation with a map from every original vertex to a decimated vertex.

The decimation itself is fast-simplification's QEM edge collapse. Its collapse history
(`collapses[i] = [keep, gone]`, vertex `gone` collapsed into `keep`) is a forest whose roots are the
surviving vertices; following it gives each original vertex the decimated vertex it collapsed into.
fast-simplification compacts its output in original index order (surviving vertices referenced by
surviving triangles, in increasing index), which is checked against the returned faces on every call.

Shapes: verts (V, 3) float64, faces (F, 3) int64 -> Decimation(verts (V', 3), faces (F', 3),
vertex_map (V,)).
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import fast_simplification
import numpy as np
from jaxtyping import Float, Int
from scipy.spatial import cKDTree

__all__ = ["Decimation", "decimate_mesh", "is_edge_manifold"]

# fast-simplification's `agg` (aggressiveness): 3-5 gave clean output here, 6-8 (its default 7)
# occasionally a non-manifold edge or a flipped triangle (docs: shared/notes/geometry-libraries.md).
_AGG_TRIES = (5.0, 4.0, 3.0)
# Each try may re-run the simplification to correct the vertex count by this many extra attempts.
_COUNT_RETRIES = 2


class Decimation(NamedTuple):
    """A decimated mesh and the correspondence from the original vertices.

    Attributes:
        verts: (V', 3) float64 decimated vertex positions (QEM-optimised, not a subset of the input).
        faces: (F', 3) int64 triangles indexing `verts`.
        vertex_map: (V,) int64, for each original vertex the decimated vertex it collapsed into
            (unreferenced or dropped input vertices get the nearest decimated vertex).
    """

    verts: np.ndarray
    faces: np.ndarray
    vertex_map: np.ndarray


def is_edge_manifold(faces: Int[np.ndarray, "F 3"]) -> bool:
    """Whether a triangle list is an oriented edge-manifold.

    True when no face is degenerate, every undirected edge lies in at most two faces and the two
    faces sharing an edge traverse it in opposite directions (consistent winding). Isolated
    "bow-tie" vertices are allowed.

    Args:
        faces: (F, 3) vertex indices.

    Returns:
        True for a manifold, consistently oriented triangle list (also for F = 0).
    """
    faces = np.asarray(faces, dtype=np.int64)
    if faces.shape[0] == 0:
        return True
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    if np.any((a == b) | (b == c) | (a == c)):
        return False
    src = np.concatenate([a, b, c])
    dst = np.concatenate([b, c, a])
    n = int(faces.max()) + 1
    undirected = np.sort(np.minimum(src, dst) * n + np.maximum(src, dst))
    # An undirected edge in three or more faces shows up three times in a row once sorted.
    if undirected.size >= 3 and np.any(undirected[2:] == undirected[:-2]):
        return False
    # Two faces with the same winding over a shared edge repeat the directed half-edge.
    directed = np.sort(src * n + dst)
    return not np.any(directed[1:] == directed[:-1])


def decimate_mesh(
    verts: Float[np.ndarray, "V 3"],
    faces: Int[np.ndarray, "F 3"],
    target_verts: int = 2757,
) -> Decimation:
    """Decimate a triangle mesh to a vertex count with quadric-error edge collapses.

    The triangle budget passed to the QEM is chosen from the vertex target (each collapse on a
    closed surface removes one vertex and two faces) and corrected after measuring the result. When
    the output is not an oriented edge-manifold although the input was, it is re-run with a less
    aggressive setting. A mesh with at most `target_verts` vertices is returned unchanged.

    Args:
        verts: (V, 3) vertex positions.
        faces: (F, 3) triangles; vertices that no face references are allowed.
        target_verts: wanted number of decimated vertices (>= 4).

    Returns:
        `Decimation(verts, faces, vertex_map)`; `vertex_map[i]` is the decimated vertex that original
        vertex `i` collapsed into.

    Raises:
        ValueError: malformed input, a point cloud above the target, or a target below 4.
    """
    verts, faces = _validate_mesh(verts, faces)
    if isinstance(target_verts, bool) or target_verts < 4:
        raise ValueError(f"target_verts must be an int >= 4, got {target_verts!r}")
    num_verts = verts.shape[0]
    if num_verts <= target_verts:
        return Decimation(verts.copy(), faces.copy(), np.arange(num_verts, dtype=np.int64))
    if faces.shape[0] == 0:
        raise ValueError(f"cannot decimate a point cloud ({num_verts} vertices, no faces)")

    require_manifold = is_edge_manifold(faces)
    best: Decimation | None = None
    for agg in _AGG_TRIES:
        result = _decimate_to_count(verts, faces, int(target_verts), agg)
        if best is None or _count_error(result, target_verts) < _count_error(best, target_verts):
            best = result
        if not require_manifold or is_edge_manifold(result.faces):
            return result
    warnings.warn(
        f"decimation of a {num_verts}-vertex manifold mesh to {target_verts} vertices left a "
        f"non-manifold edge for every agg in {_AGG_TRIES}; returning it anyway",
        RuntimeWarning,
        stacklevel=2,
    )
    assert best is not None
    return best


def _validate_mesh(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    verts = np.asarray(verts)
    faces = np.asarray(faces)
    if verts.ndim != 2 or verts.shape[1] != 3 or verts.shape[0] == 0:
        raise ValueError(f"verts must be (V, 3) with V > 0, got {verts.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (F, 3), got {faces.shape}")
    if not np.all(np.isfinite(verts)):
        raise ValueError("verts contain non-finite values")
    if faces.size and (faces.min() < 0 or faces.max() >= verts.shape[0]):
        raise ValueError(
            f"faces index vertices in [{faces.min()}, {faces.max()}], but there are {verts.shape[0]} vertices"
        )
    return np.ascontiguousarray(verts, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64)


def _count_error(result: Decimation, target_verts: int) -> int:
    return abs(result.verts.shape[0] - target_verts)


def _decimate_to_count(verts: np.ndarray, faces: np.ndarray, target_verts: int, agg: float) -> Decimation:
    """QEM at one aggressiveness, re-run with a corrected triangle budget until the count is hit."""
    num_faces = faces.shape[0]
    num_referenced = np.unique(faces).size
    # Closed genus-g surface: F = 2V - 4 + 4g, so removing one vertex removes two faces.
    target_faces = num_faces - 2 * (num_referenced - target_verts)
    best: Decimation | None = None
    tried: set[int] = set()
    for _ in range(1 + _COUNT_RETRIES):
        target_faces = int(np.clip(target_faces, 1, num_faces))
        if target_faces in tried:
            break
        tried.add(target_faces)
        result = _simplify(verts, faces, target_faces, agg)
        if best is None or _count_error(result, target_verts) < _count_error(best, target_verts):
            best = result
        error = target_verts - result.verts.shape[0]
        if error == 0:
            break
        # A boundary collapse removes one face, not two: halve the step when it would repeat a try.
        target_faces += 2 * error if target_faces + 2 * error not in tried else error
    assert best is not None
    return best


def _simplify(verts: np.ndarray, faces: np.ndarray, target_faces: int, agg: float) -> Decimation:
    out_verts, out_faces, collapses = fast_simplification.simplify(
        verts, faces, target_count=target_faces, agg=agg, return_collapses=True
    )
    out_faces = np.asarray(out_faces, dtype=np.int64).reshape(-1, 3)
    root = _collapse_roots(verts.shape[0], np.asarray(collapses, dtype=np.int64).reshape(-1, 2))

    # Surviving triangles are the original ones that did not become degenerate; the output keeps the
    # vertices they reference, in increasing original index.
    collapsed = root[faces]
    alive = (
        (collapsed[:, 0] != collapsed[:, 1])
        & (collapsed[:, 1] != collapsed[:, 2])
        & (collapsed[:, 0] != collapsed[:, 2])
    )
    survivors = np.unique(collapsed[alive])
    new_index = np.full(verts.shape[0], -1, dtype=np.int64)
    new_index[survivors] = np.arange(survivors.size)
    if survivors.size != out_verts.shape[0] or not np.array_equal(new_index[collapsed[alive]], out_faces):
        raise RuntimeError(
            "fast-simplification's collapse history does not reproduce its output "
            f"({survivors.size} survivors vs {out_verts.shape[0]} vertices); its ordering may have changed"
        )

    vertex_map = new_index[root]
    lost = np.flatnonzero(vertex_map < 0)
    if lost.size:
        # Unreferenced input vertices, and collapse trees whose root lost all its triangles.
        _, nearest = cKDTree(out_verts).query(verts[lost])
        vertex_map[lost] = nearest
    return Decimation(np.asarray(out_verts, dtype=np.float64), out_faces, vertex_map)


def _collapse_roots(num_verts: int, collapses: np.ndarray) -> np.ndarray:
    """For each vertex, the surviving vertex at the root of its collapse tree (pointer jumping)."""
    parent = np.arange(num_verts, dtype=np.int64)
    parent[collapses[:, 1]] = collapses[:, 0]
    while True:
        grand = parent[parent]
        if np.array_equal(grand, parent):
            return parent
        parent = grand
