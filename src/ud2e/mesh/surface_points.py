"""Closest points on a triangle mesh, each searched only near a vertex given for it.

A vertex map (source vertex -> target vertex) says where on the target each source vertex belongs; its
deformed position says where exactly. The closest surface point to that position over the whole mesh can lie
on another part that happens to pass close in space (a hand resting on a hip, the inner thighs), so here each
query is projected only onto the triangles within `rings` rings of its own vertex: the triangles around the
vertex (rings=1), those around its neighbours as well (rings=2), and so on. The point then lies within `rings`
edges of the mapped vertex, whatever the deformation did, on the part the map chose.

The exact closest point of each candidate triangle comes from `ud2e.mesh.closest.closest_on_triangles`.

Shapes: points (P, 3), near (P,), verts (V, 3), faces (F, 3), barycentric coordinates (P, 3).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from jaxtyping import Float, Int

from ud2e.mesh.closest import closest_on_triangles, closest_points_on_mesh

__all__ = ["SurfacePoints", "closest_points_near_vertices", "nearest_vertices_near", "ring_faces", "ring_vertices"]

PAIRS_PER_CHUNK = 1 << 20  # query-triangle pairs solved at once (about 100 MB of float64 arrays)
QUERIES_PER_CHUNK = 1 << 20  # query-vertex pairs of `nearest_vertices_near` at once (about 25 MB of float64)


class SurfacePoints(NamedTuple):
    """Points on a triangle mesh, one per query.

    Attributes:
        face: (P,) int64 index of the triangle each point lies on.
        barycentric: (P, 3) float64 weights of that triangle's corners (`faces[face]`), non-negative, summing to 1.
        points: (P, 3) float64 positions: `barycentric` applied to the corners.
    """

    face: Int[np.ndarray, "P"]
    barycentric: Float[np.ndarray, "P 3"]
    points: Float[np.ndarray, "P 3"]


def ring_faces(faces: Int[np.ndarray, "F 3"], num_verts: int, seeds: Int[np.ndarray, "S"], rings: int) -> sp.csr_matrix:
    """The triangles within `rings` rings of each seed vertex, as an (S, F) sparse 0/1 matrix.

    Ring 1 is the triangles that hold the seed; ring r adds the triangles that hold any vertex of ring r - 1.
    A seed that no triangle holds (an unreferenced vertex) has an empty row.
    """
    if rings < 1:
        raise ValueError(f"rings must be >= 1, got {rings}")
    num_faces = len(faces)
    incidence = sp.csr_matrix(
        (np.ones(3 * num_faces), (faces.ravel(), np.repeat(np.arange(num_faces), 3))), shape=(num_verts, num_faces)
    )  # (V, F)
    reached = sp.csr_matrix((np.ones(len(seeds)), (np.arange(len(seeds)), seeds)), shape=(len(seeds), num_verts))
    for ring in range(rings):
        near = _binary(reached @ incidence)  # (S, F): triangles holding a reached vertex
        if ring + 1 < rings:
            reached = _binary(near @ incidence.T)  # (S, V): their corners
    return near


def closest_points_near_vertices(
    points: Float[np.ndarray, "P 3"], near: Int[np.ndarray, "P"], verts: Float[np.ndarray, "V 3"],
    faces: Int[np.ndarray, "F 3"], *, rings: int = 2,
) -> SurfacePoints:
    """For every query, the closest point of the triangles within `rings` rings of its vertex `near[i]`.

    Args:
        points: the queries (a source deformed onto the mesh, say).
        near: for each query, the vertex of the mesh around which it is searched (the map's target vertex).
        verts: the mesh's vertices.
        faces: the mesh's triangles (a point cloud, with none, has no surface).
        rings: how far around `near[i]` to search (see `ring_faces`); 1 keeps the point on a triangle holding
            that vertex.

    Returns:
        `SurfacePoints`. A query whose vertex no triangle holds (an unreferenced vertex) gets the closest point
        of the whole mesh instead.

    Raises:
        ValueError: malformed shapes, indices outside the mesh, no triangles, or rings < 1.
    """
    points, verts, near, faces = _checked(points, near, verts, faces, rings)
    seeds, which = np.unique(near, return_inverse=True)
    candidates = ring_faces(faces, len(verts), seeds, rings)  # (S, F), row which[i] for query i
    counts = np.diff(candidates.indptr)[which]  # (P,) candidate triangles of each query
    triangles = verts[faces]  # (F, 3, 3)
    face = np.empty(len(points), dtype=np.int64)
    bary = np.empty((len(points), 3))
    for chunk in _chunks(counts):
        owner, cand = _pairs(candidates, which, counts, chunk)
        query = points[chunk][owner]
        weights = closest_on_triangles(triangles[cand], query)  # (Q, 3)
        distance = ((np.einsum("qk,qkd->qd", weights, triangles[cand]) - query) ** 2).sum(axis=1)
        order = np.lexsort((distance, owner))  # each query's pairs, nearest first
        best = order[np.searchsorted(owner[order], np.arange(len(chunk)))]  # (len(chunk),) nearest pair of each
        face[chunk], bary[chunk] = cand[best], weights[best]
    lonely = np.flatnonzero(counts == 0)
    if len(lonely):
        face[lonely], bary[lonely] = closest_points_on_mesh(points[lonely], verts, faces)
    return SurfacePoints(face, bary, np.einsum("pk,pkd->pd", bary, triangles[face]))


def ring_vertices(faces: Int[np.ndarray, "F 3"], num_verts: int, seeds: Int[np.ndarray, "S"], rings: int
                  ) -> sp.csr_matrix:
    """The vertices within `rings` edges of each seed vertex (itself included), as an (S, V) sparse 0/1 matrix:
    the corners of its `ring_faces` (a seed no triangle holds reaches only itself)."""
    if rings < 1:
        raise ValueError(f"rings must be >= 1, got {rings}")
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adjacency = sp.csr_matrix((np.ones(2 * len(edges)), (np.concatenate([edges[:, 0], edges[:, 1]]),
                                                         np.concatenate([edges[:, 1], edges[:, 0]]))),
                              shape=(num_verts, num_verts))
    adjacency = adjacency + sp.identity(num_verts, format="csr")
    reached = sp.csr_matrix((np.ones(len(seeds)), (np.arange(len(seeds)), seeds)), shape=(len(seeds), num_verts))
    for _ in range(rings):
        reached = _binary(reached @ adjacency)
    return reached


def nearest_vertices_near(
    points: Float[np.ndarray, "P 3"], near: Int[np.ndarray, "P"], verts: Float[np.ndarray, "V 3"],
    faces: Int[np.ndarray, "F 3"], *, rings: int = 2,
) -> Int[np.ndarray, "P"]:
    """For every query, the nearest mesh vertex among those within `rings` edges of its vertex `near[i]`: the
    vertex counterpart of `closest_points_near_vertices` (the same reach, and about the corner its closest
    point lies nearest to), at a fraction of its cost.

    Raises:
        ValueError: malformed shapes, indices outside the mesh, no triangles, or rings < 1.
    """
    points, verts, near, faces = _checked(points, near, verts, faces, rings)
    seeds, which = np.unique(near, return_inverse=True)
    candidates = ring_vertices(faces, len(verts), seeds, rings)  # (S, V), row which[i] for query i
    # each seed's candidates as one padded row (-1 beyond its count), so that a chunk of queries is one array
    lengths = np.diff(candidates.indptr)  # every row holds at least its seed
    row = np.repeat(np.arange(len(seeds)), lengths)
    padded = np.full((len(seeds), lengths.max()), -1, dtype=np.int64)
    padded[row, np.arange(len(row)) - candidates.indptr[row]] = candidates.indices
    out = np.empty(len(points), dtype=np.int64)
    step = max(1, QUERIES_PER_CHUNK // padded.shape[1])
    for start in range(0, len(points), step):
        cand = padded[which[start:start + step]]  # (Q, C)
        distance = ((verts[cand] - points[start:start + step, None]) ** 2).sum(axis=2)
        distance[cand < 0] = np.inf
        out[start:start + step] = cand[np.arange(len(cand)), distance.argmin(axis=1)]
    return out


def _checked(points, near, verts, faces, rings: int) -> tuple[np.ndarray, ...]:
    """The inputs as float64 / int64 arrays, validated."""
    points, verts = np.asarray(points, dtype=np.float64), np.asarray(verts, dtype=np.float64)
    near, faces = np.asarray(near, dtype=np.int64), np.asarray(faces, dtype=np.int64)
    _validate(points, near, verts, faces, rings)
    return points, verts, near, faces


def _pairs(candidates: sp.csr_matrix, which: np.ndarray, counts: np.ndarray, chunk: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """The (query, candidate) pairs of a chunk of queries: (Q,) each pair's position in the chunk and (Q,) its
    candidate, the column of the query's row `which[query]` of `candidates`."""
    owner = np.repeat(np.arange(len(chunk)), counts[chunk])
    first = np.repeat(candidates.indptr[which[chunk]] - np.cumsum(counts[chunk]) + counts[chunk], counts[chunk])
    return owner, candidates.indices[first + np.arange(len(owner))]


def _binary(matrix: sp.spmatrix) -> sp.csr_matrix:
    """`matrix` with every stored entry set to 1 (the sums of the ring products count paths, not reach)."""
    matrix = sp.csr_matrix(matrix)
    matrix.data[:] = 1.0
    matrix.sort_indices()
    return matrix


def _chunks(counts: np.ndarray) -> list[np.ndarray]:
    """Consecutive runs of the queries with candidates, each holding about PAIRS_PER_CHUNK query-triangle pairs."""
    busy = np.flatnonzero(counts > 0)
    if len(busy) == 0:
        return []
    ends = np.cumsum(counts[busy])
    cuts = np.searchsorted(ends, np.arange(PAIRS_PER_CHUNK, ends[-1], PAIRS_PER_CHUNK), side="right")
    return [part for part in np.split(busy, cuts) if len(part)]


def _validate(points: np.ndarray, near: np.ndarray, verts: np.ndarray, faces: np.ndarray, rings: int) -> None:
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (P, 3), got {points.shape}")
    if near.shape != (len(points),):
        raise ValueError(f"near must be ({len(points)},), one vertex per point, got {near.shape}")
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"verts must be (V, 3), got {verts.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (F, 3), got {faces.shape}")
    if len(faces) == 0:
        raise ValueError("the mesh has no faces (a point cloud): there is no surface to put points on")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise ValueError(f"faces must index the {len(verts)} vertices; got values in [{faces.min()}, {faces.max()}]")
    if len(near) and (near.min() < 0 or near.max() >= len(verts)):
        raise ValueError(f"near must index the {len(verts)} vertices; got values in [{near.min()}, {near.max()}]")
    if rings < 1:
        raise ValueError(f"rings must be >= 1, got {rings}")
