"""Geodesic distances on a triangle mesh between given vertex pairs, for the shape-matching error.

The evaluation needs, per shape pair, only the R distances d(gt_k, pred_k) on the target, never an all-pairs
matrix (6890^2 float32 is 190 MB). `GeodesicSolver.pair_distances` runs one single-source solve per distinct
vertex on the cheaper side of the pairs (pairs with equal ends are 0 and cost nothing) and reads the other
ends off each solution.

Methods:
- "heat": the heat method of potpourri3d (`MeshHeatMethodDistanceSolver`, intrinsic-Delaunay robust
  Laplacian), about 2% from exact on a 6890-vertex body, ~1.7 ms per source after ~45 ms of set-up. Optional:
  `pip install ud2e[geodesic]` (potpourri3d); imported lazily.
- "dijkstra": shortest paths along mesh edges (scipy.sparse.csgraph), about 1 ms per source. An upper bound:
  paths zig-zag along edges, about 3-5% over exact on irregular body meshes, up to 41% on a regular grid in
  directions no edge follows.
- "auto": "heat" when potpourri3d imports, else "dijkstra".

Shapes: verts (V, 3), faces (F, 3), pair ends a (R,) and b (R,) or (M, R) vertex indices.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import scipy.sparse as sp
from jaxtyping import Float, Int
from scipy.sparse.csgraph import dijkstra

GeodesicMethod = Literal["auto", "heat", "dijkstra"]
_METHODS = ("auto", "heat", "dijkstra")
METHOD_NOTES = {
    "heat": "heat method, potpourri3d MeshHeatMethodDistanceSolver (about 2% from exact)",
    "dijkstra": "Dijkstra along mesh edges, scipy.sparse.csgraph (an upper bound, about 3-5% over exact)",
}
_DIJKSTRA_CHUNK = 128  # sources per scipy call: 128 x V float64 rows (7 MB at V = 6890)


def _validate_method(method: str) -> None:
    if method not in _METHODS:
        raise ValueError(f"geodesic method must be one of {_METHODS}, got {method!r}")


def require_potpourri3d():
    """Import potpourri3d, or raise an ImportError that says how to install it.

    Returns:
        The `potpourri3d` module.
    """
    try:
        import potpourri3d
    except ImportError as err:
        raise ImportError(
            "the heat-method geodesic solver needs potpourri3d: pip install 'ud2e[geodesic]' "
            "(or use method='dijkstra')"
        ) from err
    return potpourri3d


def heat_available() -> bool:
    """Whether the "heat" method can run here (potpourri3d imports)."""
    try:
        require_potpourri3d()
    except ImportError:
        return False
    return True


def _check_mesh(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) == 0:
        raise ValueError(f"verts must be (V, 3) with V > 0, got {verts.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"geodesics need a triangle mesh: faces must be (F, 3) with F > 0, got {faces.shape}")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise ValueError(f"faces index vertices {faces.min()}..{faces.max()}, have {len(verts)}")
    return verts, faces


def mesh_area(verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"]) -> float:
    """Total surface area: the sum of the triangle areas.

    Args:
        verts: (V, 3) positions.
        faces: (F, 3) triangles.

    Returns:
        The area, in squared units of `verts`.
    """
    verts, faces = _check_mesh(verts, faces)
    a, b, c = (verts[faces[:, k]] for k in range(3))
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


def edge_graph(verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"]) -> sp.csr_matrix:
    """The mesh's edges as a sparse (V, V) matrix of edge lengths (upper triangle, each edge once).

    Args:
        verts: (V, 3) positions.
        faces: (F, 3) triangles.

    Returns:
        csr matrix with entry (i, j), i < j, the length of edge i-j; use it with `directed=False`.
    """
    verts, faces = _check_mesh(verts, faces)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    edges = edges[edges[:, 0] != edges[:, 1]]
    length = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
    # a zero-length edge would vanish from a sparse matrix (and merge two vertices): keep it tiny instead
    length = np.maximum(length, 1e-12)
    return sp.csr_matrix((length, (edges[:, 0], edges[:, 1])), shape=(len(verts), len(verts)))


class GeodesicSolver:
    """Single-source geodesic distances on one mesh, set up once (per target shape).

    Args:
        verts: (V, 3) positions.
        faces: (F, 3) triangles.
        method: "heat", "dijkstra" or "auto" (heat when potpourri3d imports).

    Attributes:
        method: the method that runs ("heat" or "dijkstra").
    """

    def __init__(self, verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"], method: str = "auto"):
        _validate_method(method)
        self.verts, self.faces = _check_mesh(verts, faces)
        if method == "auto":
            method = "heat" if heat_available() else "dijkstra"
        self.method: str = method
        if method == "heat":
            pp3d = require_potpourri3d()
            self._heat = pp3d.MeshHeatMethodDistanceSolver(self.verts, self.faces)
        else:
            self._graph = edge_graph(self.verts, self.faces)

    @property
    def num_verts(self) -> int:
        return len(self.verts)

    def distances_from(self, sources: Int[np.ndarray, " S"]) -> Float[np.ndarray, "S V"]:
        """Distances from each source vertex to every vertex.

        Args:
            sources: (S,) vertex indices.

        Returns:
            (S, V) float64; inf where a vertex is unreachable (another component, Dijkstra only).
        """
        sources = self._check_index(sources, "sources")
        if self.method == "heat":
            out = np.empty((len(sources), self.num_verts))
            for row, s in enumerate(sources):
                out[row] = self._heat.compute_distance(int(s))
            return out
        return dijkstra(self._graph, directed=False, indices=sources)

    def pair_distances(self, a: Int[np.ndarray, " R"], b: Int[np.ndarray, "*M R"]) -> Float[np.ndarray, "*M R"]:
        """Geodesic distance between vertex a[k] and vertex b[..., k], for every row k.

        One solve per distinct vertex of the cheaper side (the fewer distinct vertices among the pairs whose
        ends differ); pairs with equal ends are exactly 0.

        Args:
            a: (R,) vertex indices (e.g. the ground-truth vertices on the target).
            b: (R,) or (M, R) vertex indices (e.g. the predicted vertices of M maps).

        Returns:
            Distances shaped like `b`, float64.
        """
        a = self._check_index(a, "a")
        b = self._check_index(b, "b")
        if b.shape[-1] != len(a):
            raise ValueError(f"b must be (R,) or (M, R) with R = len(a) = {len(a)}, got {b.shape}")
        ends_a = np.broadcast_to(a, b.shape).ravel()
        ends_b = b.ravel()
        out = np.zeros(len(ends_b))
        differ = np.flatnonzero(ends_a != ends_b)
        src, dst = ends_a[differ], ends_b[differ]
        if len(np.unique(dst)) < len(np.unique(src)):  # geodesic distance is symmetric
            src, dst = dst, src
        sources, row_of = np.unique(src, return_inverse=True)
        for start in range(0, len(sources), _DIJKSTRA_CHUNK):
            stop = min(start + _DIJKSTRA_CHUNK, len(sources))
            dist = self.distances_from(sources[start:stop])
            rows = np.flatnonzero((row_of >= start) & (row_of < stop))
            out[differ[rows]] = dist[row_of[rows] - start, dst[rows]]
        return out.reshape(b.shape)

    def _check_index(self, index: np.ndarray, name: str) -> np.ndarray:
        index = np.asarray(index)
        if not np.issubdtype(index.dtype, np.integer):
            raise ValueError(f"{name} must hold vertex indices (integers), got {index.dtype}")
        index = index.astype(np.int64)
        if index.size and (index.min() < 0 or index.max() >= self.num_verts):
            raise ValueError(f"{name} holds vertex ids {index.min()}..{index.max()}, mesh has {self.num_verts}")
        return index


def normalized_pair_distances(
    verts: Float[np.ndarray, "V 3"],
    faces: Int[np.ndarray, "F 3"],
    a: Int[np.ndarray, " R"],
    b: Int[np.ndarray, "*M R"],
    method: str = "auto",
) -> tuple[Float[np.ndarray, "*M R"], str]:
    """Geodesic distances d(a[k], b[..., k]) divided by sqrt(area) of the mesh (the literature's unit).

    Args:
        verts: (V, 3) positions of the mesh the distances run on (the target).
        faces: (F, 3) triangles.
        a: (R,) vertex indices.
        b: (R,) or (M, R) vertex indices.
        method: "heat", "dijkstra" or "auto".

    Returns:
        `(distances, method)`: distances shaped like `b` (scale-free: x100 gives the usual numbers), and the
        method that ran.
    """
    solver = GeodesicSolver(verts, faces, method)
    return solver.pair_distances(a, b) / np.sqrt(mesh_area(verts, faces)), solver.method
