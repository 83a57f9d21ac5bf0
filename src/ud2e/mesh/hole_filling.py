"""A closed copy of a mesh with holes, for what needs a whole surface (the Laplace-Beltrami bases of a scan).

A scan with holes has boundary loops, and a hole that runs all around a limb cuts it off as a separate piece.
The eigenfunctions of such a mesh are not those of the whole body: a boundary changes them near it, and a
piece cut off takes no part in the largest piece's basis at all. `fill_holes` closes the mesh without moving
or renumbering any vertex:

1. the boundary loops are traced along the boundary half-edges;
2. pieces are joined: while two pieces not yet joined have loops near each other (centroids within
   BRIDGE_REACH times the sum of the loops' radii: the two rims of a cut-off limb), the nearest such pair is
   bridged by a band of triangles between the two rims, pairs of loops not bridged before first (a piece
   between two holes may need one loop twice: its edges then border three triangles, which the intrinsic
   Laplacian takes);
3. every loop left is capped by a fan around one new vertex at the loop's centroid.

Added vertices come after the input's, so the first V rows of anything computed on the filled copy belong to
the input's vertices. Shapes: verts (V, 3), faces (F, 3) -> filled verts (V + H, 3), faces (F + G, 3).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from jaxtyping import Float, Int

from ud2e.mesh.checks import component_labels

__all__ = ["BRIDGE_REACH", "MAX_LOOPS", "FilledMesh", "boundary_loops", "fill_holes"]

# Two loops of pieces not yet joined are bridged when their centroids lie within this many times the sum of the
# loops' mean radii (the rims of a limb cut off by one hole lie about a hole's width apart: a wrist's 2.6 and 3.6
# cm rims 12 cm apart on a FAUST body); farther pieces (debris, an extra object) stay apart.
BRIDGE_REACH = 2.5
MAX_LOOPS = 500  # more boundary loops than this is a soup or debris, not a scan with holes: not filled


class FilledMesh(NamedTuple):
    """A mesh closed by `fill_holes`.

    Attributes:
        verts: (V + H, 3) the input's vertices, then one added vertex per capped hole.
        faces: (F + G, 3) the input's triangles, then the bridges' and the caps'.
        loops: boundary loops of the input.
        bridged: loop pairs bridged (indices into `loops`).
    """

    verts: Float[np.ndarray, "W 3"]
    faces: Int[np.ndarray, "G 3"]
    loops: list[np.ndarray]
    bridged: list[tuple[int, int]]


def boundary_loops(faces: Int[np.ndarray, "F 3"]) -> list[np.ndarray]:
    """The boundary loops of a triangle mesh, each the vertex indices in the order of its boundary half-edges
    (an edge of one triangle, directed as in that triangle). A vertex where several loops meet starts a new loop
    from each of its boundary half-edges; chains that do not close and loops of fewer than 3 vertices are left
    out."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return []
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    undirected = np.sort(half, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    boundary = half[counts[inverse.reshape(-1)] == 1]
    following: dict[int, list[int]] = {}
    for a, b in boundary:
        following.setdefault(int(a), []).append(int(b))
    loops = []
    for start in list(following):
        while following.get(start):
            loop, current = [start], following[start].pop()
            while current != start and following.get(current) and len(loop) <= len(boundary):
                loop.append(current)
                current = following[current].pop()
            if current == start and len(loop) >= 3:
                loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def fill_holes(verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"]) -> FilledMesh:
    """The mesh closed: pieces cut apart by a hole bridged, every other hole capped (the module docstring).

    Args:
        verts: (V, 3) positions.
        faces: (F, 3) triangles.

    Returns:
        FilledMesh; the input itself (nothing added) when it has no boundary or more than MAX_LOOPS loops.
    """
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"verts must be (V, 3), got {verts.shape}")
    loops = boundary_loops(faces)
    if not loops:
        return FilledMesh(verts, faces, [], [])
    if len(loops) > MAX_LOOPS:  # a soup or debris, not a scan with holes: left as it is
        return FilledMesh(verts, faces, loops, [])
    labels, used_verts = component_labels(faces, len(verts))
    piece = np.full(len(verts), -1, dtype=np.int64)
    piece[used_verts] = labels
    group = np.array([piece[loop[0]] for loop in loops])  # each loop's piece, then the joined pieces' label
    centroids = np.array([verts[loop].mean(axis=0) for loop in loops])
    radii = np.array([np.linalg.norm(verts[loop] - c, axis=1).mean() for loop, c in zip(loops, centroids)])
    gaps = np.linalg.norm(centroids[:, None] - centroids[None], axis=2)  # (L, L)
    near = np.triu(gaps <= BRIDGE_REACH * (radii[:, None] + radii[None]), k=1)
    new_faces, bridged, used = [faces], [], np.zeros(len(loops), dtype=bool)
    while True:  # the nearest pair of loops of two groups, loops not bridged before first
        i, j = np.nonzero(near & (group[:, None] != group[None]))
        if len(i) == 0:
            break
        best = np.lexsort((gaps[i, j], used[i].astype(int) + used[j]))[0]
        i, j = int(i[best]), int(j[best])
        new_faces.append(_bridge(verts, loops[i], loops[j]))
        used[[i, j]] = True
        bridged.append((i, j))
        group[group == group[i]] = group[j]
    new_verts = [verts]
    for i in np.flatnonzero(~used):
        centre = len(verts) + len(new_verts) - 1
        new_verts.append(centroids[i][None])
        loop = loops[i]
        new_faces.append(np.stack([np.roll(loop, -1), loop, np.full(len(loop), centre)], axis=1))
    return FilledMesh(np.concatenate(new_verts), np.concatenate(new_faces), loops, bridged)


def _bridge(verts: np.ndarray, first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """(n + m, 3) triangles joining two boundary loops: the second loop taken in the direction and from the
    start that lie nearest the first's, then both rims walked by arc length, each triangle advancing along the
    rim whose next vertex comes sooner."""
    param_a = _arc_parameter(verts, first)
    best = None
    at = np.minimum((param_a * len(second)).astype(np.int64), len(second) - 1)  # roughly aligned points
    for candidate in (second, second[::-1]):
        for shift in range(len(candidate)):
            rolled = np.roll(candidate, -shift)
            cost = np.linalg.norm(verts[first] - verts[rolled[at]], axis=1).sum()
            if best is None or cost < best[0]:
                best = (cost, rolled)
    ring = best[1]
    param_b = _arc_parameter(verts, ring)
    n, m = len(first), len(ring)
    triangles, i, j = [], 0, 0
    while i < n or j < m:
        next_a = param_a[i + 1] if i + 1 < n else 1.0
        next_b = param_b[j + 1] if j + 1 < m else 1.0
        if j >= m or (i < n and next_a <= next_b):
            triangles.append((first[(i + 1) % n], first[i], ring[j % m]))
            i += 1
        else:
            triangles.append((ring[j % m], ring[(j + 1) % m], first[i % n]))
            j += 1
    return np.asarray(triangles, dtype=np.int64)


def _arc_parameter(verts: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """(n,) each loop vertex's arc length from the first, as a share of the loop's length, in [0, 1)."""
    steps = np.linalg.norm(verts[np.roll(loop, -1)] - verts[loop], axis=1)
    total = steps.sum()
    return np.concatenate([[0.0], np.cumsum(steps)[:-1]]) / total if total > 0 else np.linspace(0, 1, len(loop), endpoint=False)
