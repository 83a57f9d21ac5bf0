"""Whether a vertex map keeps the surface's orientation (a left-right mirrored map reverses it).

`orientation_score` reads the map on a coarse, well-shaped version of the source, so that neither skinny
triangles (QEM, marching cubes) nor noise at the scale of one triangle decide it:

1. patches: S farthest-point samples of the source, each vertex given to its nearest sample along the mesh's
   edges (a geodesic Voronoi cell, which never jumps the gap between two legs);
2. coarse triangles: a source face whose three corners lie in three cells joins those cells (the cells' dual
   triangulation: neighbours on the surface, at the sample spacing);
3. each patch has a centre (geometric median of its vertices), a normal (its vertices' unit normals weighted
   by vertex area), and an image: the geometric median of its vertices' images and the area-weighted sum of
   the target's unit normals there, so that a minority of stray vertices moves neither;
4. a coarse triangle (i, j, k) turns one way around the summed normal of its patches on the source and one
   way around the summed normal of their images on the target; the map keeps it (+1), reverses it (-1) or
   collapses it (0).

The score is the mean of those, weighted by the source triangle's area seen along its normal times its shape
quality (slivers and triangles standing on edge count little). A correct map scores near +1, its mirror image
near -1; spectral maps, blind to symmetry, can land on either. A target without faces (a point cloud) gets
normals of its own: the direction of least spread of its nearest points, oriented consistently along a
spanning tree and outwards on the whole. Those are less sure than a mesh's: on FAUST_r's vertices read as clouds,
whole regions (5-30% of the points) come out reversed, and right maps score 0.96 on average, 0.75 at worst.

`triangle_orientation_score` is the former score, per source triangle: exact on clean meshes and clean maps
(+1 and -1), but skinny triangles and one-triangle noise fold many triangles of a right map.

Shapes: source (V, 3), source faces (F, 3), target (W, 3), target faces (G, 3) (G may be 0), map (V,).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from jaxtyping import Float, Int
from scipy.sparse.csgraph import breadth_first_order, connected_components, dijkstra, minimum_spanning_tree
from scipy.spatial import cKDTree

from ud2e.mesh.sampling import farthest_point_samples

__all__ = ["ORIENTATION_SAMPLES", "SourceReading", "orientation_score", "source_reading", "target_normals",
           "triangle_orientation_score", "vertex_normals"]

# Patches of the patch score: about 30 vertices each on a 6k-vertex body (the sample spacing, about 10 cm on an
# adult, is several map-noise lengths and resolves the limbs); at most one per MIN_PATCH_VERTS vertices, so that
# a small mesh's patches still average a few vertices (measured on FAUST_r: benchmarks/orientation_score.py).
ORIENTATION_SAMPLES = 200
MIN_PATCH_VERTS = 10
FPS_CANDIDATES = 2000  # vertices the farthest-point samples are drawn from
MEDIAN_STEPS = 6  # Weiszfeld steps from the mean towards a patch's geometric median
CLOUD_NEIGHBOURS = 10  # nearest points that give a point-cloud target its normals


class SourceReading(NamedTuple):
    """What the score reads of the source alone (`source_reading`): reusable for every map of that source.

    Attributes:
        cell: (V,) every vertex's patch (vertices of no patch: 0, with weight 0).
        weight: (V,) vertex areas (0 off the patches).
        count: the number of patches.
        triangles: (T, 3) the coarse triangles between patches.
        turn: (T,) how each turns about its patches' summed normal on the source.
        quality: (T,) its weight in the score (area seen along the normal times shape quality).
        num_verts: V.
    """

    cell: np.ndarray
    weight: np.ndarray
    count: int
    triangles: np.ndarray
    turn: np.ndarray
    quality: np.ndarray
    num_verts: int


def source_reading(source_verts: Float[np.ndarray, "V 3"], source_faces: Int[np.ndarray, "F 3"], *,
                   samples: int = ORIENTATION_SAMPLES, seed: int = 0) -> SourceReading:
    """The source's patches, coarse triangles and their turns (steps 1-3 of the module), for `orientation_score`.

    Raises:
        ValueError: malformed input, a source without area, or patches that form no triangle.
    """
    source, source_faces, _, _, _ = _validate_inputs(source_verts, source_faces, source_verts, source_faces,
                                                     np.arange(len(source_verts)), samples)
    area, normals = _area_and_unit_normals(source, source_faces)
    if not area.sum() > 0:
        raise ValueError("the source has no area")
    _, cell, triangles = _source_patches(source, source_faces, area, samples, seed)
    if len(triangles) == 0:
        raise ValueError("the source's patches form no triangle (too few vertices or faces)")
    count = int(cell.max()) + 1
    weight = np.where(cell >= 0, area, 0.0)
    cell = np.maximum(cell, 0)  # vertices of no patch keep weight 0
    centre = _patch_medians(source, cell, weight, count)
    normal = _patch_sums(normals, cell, weight, count)
    source_turn, source_size = _turns(centre, normal, triangles)
    # area seen along the patches' normal, times shape quality 2 sqrt(3) |cross| / (sum of squared edges)
    quality = np.divide(2.0 * np.sqrt(3.0) * source_size[:, 0], source_size[:, 1],
                        out=np.zeros(len(triangles)), where=source_size[:, 1] > 0)
    w = np.abs(source_turn) * quality
    if not w.sum() > 0:
        raise ValueError("the source's coarse triangles have no area")
    return SourceReading(cell, weight, count, triangles, source_turn, w, len(source))


def target_normals(target_verts: Float[np.ndarray, "W 3"], target_faces: Int[np.ndarray, "G 3"]) -> np.ndarray:
    """(W, 3) the unit normals the score reads on the target: area-weighted vertex normals of a mesh, or those a
    point cloud (no faces) gets from its points (see the module)."""
    target = np.asarray(target_verts, dtype=np.float64)
    faces = np.asarray(target_faces, dtype=np.int64).reshape(-1, 3)
    return _area_and_unit_normals(target, faces)[1] if len(faces) else _cloud_normals(target)


def orientation_score(
    source_verts: Float[np.ndarray, "V 3"], source_faces: Int[np.ndarray, "F 3"],
    target_verts: Float[np.ndarray, "W 3"], target_faces: Int[np.ndarray, "G 3"],
    source_to_target: Int[np.ndarray, " V"], *, samples: int = ORIENTATION_SAMPLES, seed: int = 0,
    reading: SourceReading | None = None, normals: np.ndarray | None = None,
) -> float:
    """Weighted share of coarse source triangles (between geodesic patches) whose image keeps the orientation,
    minus the share reversed.

    Args:
        source_verts, source_faces: the source mesh (consistently wound; at least one face).
        target_verts, target_faces: the target (consistently wound), or a point cloud when target_faces is
            (0, 3): its normals are then estimated from its points.
        source_to_target: (V,) target vertex of every source vertex.
        samples: patches; at most one per MIN_PATCH_VERTS source vertices (and at least 4).
        seed: picks the first farthest-point sample (the score hardly depends on it).
        reading: `source_reading` of this source with these samples and seed, made before (several maps of one
            source); normals: `target_normals` of this target, likewise.

    Returns:
        A score in [-1, 1]: +1 when every coarse triangle keeps its orientation, -1 when every one is reversed.

    Raises:
        ValueError: malformed input, or a source without area.
    """
    _, _, target, target_faces, mapped = _validate_inputs(
        source_verts, source_faces, target_verts, target_faces, source_to_target, samples)
    if reading is None:
        reading = source_reading(source_verts, source_faces, samples=samples, seed=seed)
    elif reading.num_verts != len(mapped):
        raise ValueError(f"the source reading is of {reading.num_verts} vertices, the map of {len(mapped)}")
    if normals is None:
        normals = target_normals(target, target_faces)
    elif normals.shape != target.shape:
        raise ValueError(f"target normals must be {target.shape}, got {normals.shape}")
    cell, weight, count, triangles = reading.cell, reading.weight, reading.count, reading.triangles
    image = _patch_medians(target[mapped], cell, weight, count)
    image_normal = _patch_sums(normals[mapped], cell, weight, count)
    image_turn, image_size = _turns(image, image_normal, triangles)
    # collapsed: no area next to its squared edges, or next to the target's squared size (images that all met)
    extent = np.square(target - target.mean(axis=0)).sum(axis=1).mean()
    collapsed = np.abs(image_turn) <= 1e-9 * (image_size[:, 1] + extent)
    agree = np.where(collapsed, 0.0, np.sign(reading.turn) * np.sign(image_turn))
    return float(np.clip((reading.quality * agree).sum() / reading.quality.sum(), -1.0, 1.0))


def triangle_orientation_score(
    source_verts: Float[np.ndarray, "V 3"], source_faces: Int[np.ndarray, "F 3"],
    target_verts: Float[np.ndarray, "W 3"], target_faces: Int[np.ndarray, "G 3"],
    source_to_target: Int[np.ndarray, " V"],
) -> float:
    """The former score: area-weighted share of source triangles whose image (in the source's vertex order)
    faces the way of the target's vertex normals, minus the share reversed; 0 for collapsed triangles.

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


def _validate_inputs(source: np.ndarray, source_faces: np.ndarray, target: np.ndarray, target_faces: np.ndarray,
                     mapped: np.ndarray, samples: int) -> tuple[np.ndarray, ...]:
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    source_faces, target_faces = np.asarray(source_faces), np.asarray(target_faces)
    mapped = np.asarray(mapped)
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 4:
        raise ValueError(f"samples must be an int >= 4, got {samples!r}")
    for name, verts in (("source_verts", source), ("target_verts", target)):
        if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) == 0:
            raise ValueError(f"{name} must be (V, 3) with V >= 1, got {verts.shape}")
        if not np.isfinite(verts).all():
            raise ValueError(f"{name} holds {int((~np.isfinite(verts)).any(axis=1).sum())} non-finite rows")
    if source_faces.size == 0:
        raise ValueError("the orientation score needs faces on the source (its patches are built along them)")
    for name, faces, num in (("source_faces", source_faces, len(source)), ("target_faces", target_faces, len(target))):
        if faces.size == 0:
            continue
        if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
            raise ValueError(f"{name} must be (F, 3) integers, got {faces.shape} {faces.dtype}")
        if faces.min() < 0 or faces.max() >= num:
            raise ValueError(f"{name} index vertices {faces.min()}..{faces.max()}, have {num}")
    if len(target_faces) == 0 and len(target) < CLOUD_NEIGHBOURS:
        raise ValueError(f"a point-cloud target needs >= {CLOUD_NEIGHBOURS} points for its normals, got {len(target)}")
    if mapped.shape != (len(source),) or not np.issubdtype(mapped.dtype, np.integer):
        raise ValueError(f"source_to_target must be ({len(source)},) integers, got {mapped.shape} {mapped.dtype}")
    if mapped.min() < 0 or mapped.max() >= len(target):
        raise ValueError(f"source_to_target holds target vertices {mapped.min()}..{mapped.max()}, "
                         f"the target has {len(target)}")
    return (source, source_faces.astype(np.int64), target, target_faces.reshape(-1, 3).astype(np.int64),
            mapped.astype(np.int64))


def _area_and_unit_normals(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertex areas (a third of the faces around each vertex) and unit area-weighted vertex normals (zero where
    a vertex has no area)."""
    corners = verts[faces]  # (F, 3, 3)
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    corner_faces = faces.ravel()  # face f's corners, then face f + 1's
    face_area = np.repeat(0.5 * np.linalg.norm(cross, axis=1), 3)
    area = np.bincount(corner_faces, face_area, minlength=len(verts)) / 3.0
    normal = np.stack([np.bincount(corner_faces, np.repeat(cross[:, d], 3), minlength=len(verts))
                       for d in range(3)], axis=1)
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    return area, np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)


class Patches(NamedTuple):
    """Geodesic Voronoi cells of farthest-point samples of a mesh.

    Attributes:
        samples: (S,) the sample vertices.
        cell: (V,) the sample (0..S-1) nearest every vertex along the mesh's edges; -1 where none is reachable.
        triangles: (T, 3) triples of cells that one face touches, each triple once (in that face's order).
    """

    samples: np.ndarray
    cell: np.ndarray
    triangles: np.ndarray


def _source_patches(verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"], area: Float[np.ndarray, " V"],
                   samples: int = ORIENTATION_SAMPLES, seed: int = 0) -> Patches:
    """The patches of the orientation score: max(4, min(samples, vertices with area // MIN_PATCH_VERTS))
    farthest-point samples among (at most FPS_CANDIDATES seeded) vertices with area, each vertex given to the
    sample nearest along the edges (multi-source Dijkstra), and the triangles between the cells."""
    used = np.flatnonzero(area > 0)
    count = max(4, min(int(samples), len(used) // MIN_PATCH_VERTS))
    rng = np.random.default_rng(seed)
    if len(used) > FPS_CANDIDATES:  # well spread all the same, at a fraction of the cost
        used = np.sort(rng.choice(used, FPS_CANDIDATES, replace=False))
    chosen = used[farthest_point_samples(verts[used], count, start=int(rng.integers(len(used))))]
    num = len(verts)
    # every half-edge once: both directions of an edge between consistently wound faces, which dijkstra's
    # undirected mode joins (an edge wound the same way twice is summed: twice as long, a small distortion)
    a, b = faces.ravel(), faces[:, [1, 2, 0]].ravel()
    length = np.maximum(np.sqrt(np.square(verts[a] - verts[b]).sum(axis=1)), 1e-300)  # 0 would drop the edge
    graph = sp.coo_matrix((length, (a, b)), shape=(num, num)).tocsr()
    _, _, nearest = dijkstra(graph, directed=False, indices=chosen, min_only=True, return_predecessors=True)
    index_of = np.full(num, -1, dtype=np.int64)
    index_of[chosen] = np.arange(len(chosen))
    cell = np.where(nearest >= 0, index_of[np.maximum(nearest, 0)], -1)
    corner_cells = cell[faces]  # (F, 3)
    c0, c1, c2 = corner_cells.T
    spans = (c0 != c1) & (c1 != c2) & (c0 != c2) & (corner_cells.min(axis=1) >= 0)
    triangles = corner_cells[spans]
    ordered = np.sort(triangles, axis=1)
    _, first = np.unique((ordered[:, 0] * count + ordered[:, 1]) * count + ordered[:, 2], return_index=True)
    return Patches(chosen, cell, triangles[np.sort(first)])


def _patch_sums(values: np.ndarray, cell: np.ndarray, weight: np.ndarray, count: int) -> np.ndarray:
    """(count, 3) weighted sums of (V, 3) values over each cell."""
    return np.stack([np.bincount(cell, weight * values[:, d], minlength=count) for d in range(3)], axis=1)


def _patch_medians(points: np.ndarray, cell: np.ndarray, weight: np.ndarray, count: int) -> np.ndarray:
    """(count, 3) weighted geometric medians of each cell's points: the weighted mean, then MEDIAN_STEPS Weiszfeld
    steps (each point weighted by weight / distance), so a minority of far points barely moves it."""
    total = np.bincount(cell, weight, minlength=count)
    safe = np.where(total > 0, total, 1.0)[:, None]
    centre = _patch_sums(points, cell, weight, count) / safe
    spread = np.sqrt(_patch_sums(np.square(points - centre[cell]), cell, weight, count).sum(axis=1) / safe[:, 0])
    # keeps 1 / distance finite, relative to each cell's own size (a cell of one point stays its mean)
    floor = np.where(spread > 0, 1e-3 * spread, 1.0)[cell]
    for _ in range(MEDIAN_STEPS):
        offset = points - centre[cell]
        step = weight / np.maximum(np.sqrt(np.einsum("vd,vd->v", offset, offset)), floor)
        norm = np.bincount(cell, step, minlength=count)
        centre = _patch_sums(points, cell, step, count) / np.where(norm > 0, norm, 1.0)[:, None]
    return centre


def _turns(points: np.ndarray, normals: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How each triangle of `points` turns about the unit sum of its corners' `normals`: the signed area vector's
    component along it ((T,), twice the area seen along the normal), and (T, 2) |cross| and the sum of squared
    edge lengths (its size, for tolerances and shape quality)."""
    p0, p1, p2 = (points[triangles[:, k]] for k in range(3))
    cross = np.cross(p1 - p0, p2 - p0)
    axis = normals[triangles].sum(axis=1)
    length = np.linalg.norm(axis, axis=1, keepdims=True)
    axis = np.divide(axis, length, out=np.zeros_like(axis), where=length > 0)
    edges = (np.square(p1 - p0).sum(1) + np.square(p2 - p1).sum(1) + np.square(p0 - p2).sum(1))
    return np.einsum("td,td->t", cross, axis), np.stack([np.linalg.norm(cross, axis=1), edges], axis=1)


def _cloud_normals(points: np.ndarray) -> np.ndarray:
    """Unit normals of a point cloud: the direction of least spread of each point's CLOUD_NEIGHBOURS nearest
    points, made consistent along a minimum spanning tree of the neighbour graph (weights 1 - |n_i . n_j|, as
    Hoppe et al. 1992), then turned outwards per connected piece (most normals point away from its centroid)."""
    _, near = cKDTree(points).query(points, k=CLOUD_NEIGHBOURS)
    centred = points[near] - points[near].mean(axis=1, keepdims=True)  # (W, k, 3)
    _, vectors = np.linalg.eigh(np.einsum("wki,wkj->wij", centred, centred))
    normals = vectors[:, :, 0]
    rows = np.repeat(np.arange(len(points)), CLOUD_NEIGHBOURS - 1)
    cols = near[:, 1:].ravel()
    cost = 1.0 + 1e-6 - np.abs(np.einsum("ed,ed->e", normals[rows], normals[cols]))
    tree = minimum_spanning_tree(sp.csr_matrix((cost, (rows, cols)), shape=(len(points), len(points))))
    pieces, label = connected_components(tree, directed=False)
    # one breadth-first tree over all pieces: an extra vertex joined to the first point of every piece
    heads = np.unique(label, return_index=True)[1]
    tree = tree.tocoo()
    num = len(points)
    joined = sp.csr_matrix((np.concatenate([tree.data, np.ones(pieces)]),
                            (np.concatenate([tree.row, np.full(pieces, num)]), np.concatenate([tree.col, heads]))),
                           shape=(num + 1, num + 1))
    _, parent = breadth_first_order(joined, num, directed=False, return_predecessors=True)
    parent = parent[:-1]
    parent = np.where(parent == num, np.arange(num), parent)  # pieces' first points: roots
    # each point agrees with its parent: flip by the parity of disagreements on its path to the root, summed
    # by pointer jumping (log2(depth) vectorised steps, no loop over points)
    flip = np.einsum("wd,wd->w", normals, normals[parent]) < 0
    while True:
        flip = flip ^ flip[parent]
        grand = parent[parent]
        if np.array_equal(grand, parent):
            break
        parent = grand
    normals[flip] = -normals[flip]
    centroid = np.stack([np.bincount(label, points[:, d]) for d in range(3)], axis=1) / np.bincount(label)[:, None]
    outward = np.sign(np.einsum("wd,wd->w", normals, points - centroid[label]))
    inward = np.bincount(label, outward, minlength=pieces) < 0  # most normals of the piece point to its centroid
    normals[inward[label]] = -normals[inward[label]]
    return normals
