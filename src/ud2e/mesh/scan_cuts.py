"""Cuts that make a whole mesh look like a scan: the part one camera sees, and holes.

- `single_view`: what a depth camera far away along `direction` sees (an orthographic view): a triangle is kept
  when it faces the camera (not grazing it) and its three corners are seen, a corner being seen when nothing in
  front of it along the view covers its pixel of a depth buffer. The buffer is filled with points drawn by area
  over the whole surface (several per pixel) and the vertices themselves, so a surface hides what lies behind
  it whatever the triangles' sizes.
- `cut_holes`: patches removed around seeded surface points, each the triangles nearest its centre (by
  centroid) until its share of the area is gone.

Both return the cut mesh and, per kept vertex, its index in the input (`kept`), through which any ground truth
of the input carries over to the cut. Shapes: verts (V, 3), faces (F, 3); a cut's verts (W, 3), kept (W,).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from jaxtyping import Float, Int

__all__ = ["Cut", "area_weighted_normals", "camera_direction", "cut_holes", "single_view", "view_direction"]

PIXELS_ACROSS = 400  # depth-buffer pixels along the mesh's bounding-box diagonal (about 5 mm on a body)
SAMPLES_PER_PIXEL = 4  # points drawn by area per pixel of the mesh's area, to cover every seen pixel
DEPTH_TOLERANCE = 2.0  # in pixels: a corner this far behind its pixel's nearest point is still seen, plus its
MAX_SLOPE = 4.0  # surface's slope across a pixel diagonal, counted up to this (about 76 degrees from the view)
GRAZING = 0.1  # a triangle whose normal is within this cosine of perpendicular to the view is not seen


class Cut(NamedTuple):
    """A mesh cut down to a part of itself.

    Attributes:
        verts: (W, 3) the kept vertices, in the input's order.
        faces: (G, 3) the kept triangles, indexing `verts`.
        kept: (W,) int64 index in the input of every kept vertex.
    """

    verts: Float[np.ndarray, "W 3"]
    faces: Int[np.ndarray, "G 3"]
    kept: Int[np.ndarray, "W"]


def view_direction(azimuth_degrees: float | int, elevation_degrees: float | int = 0.0) -> np.ndarray:
    """(3,) unit vector towards a camera at `azimuth_degrees` about +Y from +Z (the network's frame: Y up, a body
    facing +Z; 0 sees the front, 180 the back, 90 the body's left side at +X) and `elevation_degrees` above."""
    a, e = np.radians(azimuth_degrees), np.radians(elevation_degrees)
    return np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])


def single_view(verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"], direction: np.ndarray, *,
                seed: int = 0) -> Cut:
    """The part of a mesh that a camera far away along `direction` (from the mesh towards the camera) sees.

    Args:
        verts, faces: a triangle mesh.
        direction: (3,) towards the camera (normalized here); `view_direction` names the usual ones.
        seed: of the points drawn by area into the depth buffer.

    Raises:
        ValueError: malformed shapes, a mesh without faces, or a zero direction.
    """
    verts, faces = _validate(verts, faces)
    direction = np.asarray(direction, dtype=np.float64)
    if direction.shape != (3,) or not np.linalg.norm(direction) > 0:
        raise ValueError(f"direction must be a non-zero (3,) vector, got {direction!r}")
    view = direction / np.linalg.norm(direction)
    side = np.cross(view, [0.0, 1.0, 0.0] if abs(view[1]) < 0.9 else [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    screen = np.stack([side, np.cross(view, side)])  # (2, 3): image axes
    pixel = np.linalg.norm(np.ptp(verts, axis=0)) / PIXELS_ACROSS
    triangles = verts[faces]
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    areas = 0.5 * np.linalg.norm(normals, axis=1)
    points = np.concatenate([verts, _area_samples(triangles, areas, pixel, seed)])
    origin = points @ screen.T
    corner = origin.min(axis=0)
    cells = np.floor((origin - corner) / pixel).astype(np.int64)  # (P, 2)
    width = int(cells[:, 0].max()) + 1
    flat = cells[:, 1] * width + cells[:, 0]
    depth = points @ view  # larger: nearer the camera
    nearest = np.full(int(flat.max()) + 1, -np.inf)
    np.maximum.at(nearest, flat, depth)
    # a corner's own surface slopes across its pixel: the steeper (the nearer grazing), the further behind the
    # pixel's nearest point it may lie and still be seen
    vertex_normals = area_weighted_normals(verts, faces)
    cosine = np.abs(vertex_normals @ view) / np.maximum(np.linalg.norm(vertex_normals, axis=1), 1e-300)
    slope = np.minimum(np.sqrt(np.maximum(1.0 - cosine ** 2, 0.0)) / np.maximum(cosine, 1e-12), MAX_SLOPE)
    tolerance = (DEPTH_TOLERANCE + np.sqrt(2.0) * slope) * pixel
    seen = depth[:len(verts)] >= nearest[flat[:len(verts)]] - tolerance  # (V,)
    facing = (normals @ view) > GRAZING * np.maximum(2.0 * areas, 1e-300)
    return _keep_faces(verts, faces, facing & seen[faces].all(axis=1))


def cut_holes(verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"], *, share: float = 0.1,
              patches: int = 8, seed: int = 0) -> Cut:
    """The mesh with `patches` holes that remove `share` of its area in all: each patch, centred on a point
    drawn by area, takes the triangles nearest its centre (by centroid) until share / patches of the area is
    gone (patches may overlap and then remove a little less).

    Raises:
        ValueError: malformed shapes, a mesh without faces, share outside (0, 1) or patches < 1.
    """
    verts, faces = _validate(verts, faces)
    if not 0.0 < share < 1.0:
        raise ValueError(f"share must lie in (0, 1), got {share}")
    if patches < 1:
        raise ValueError(f"patches must be >= 1, got {patches}")
    triangles = verts[faces]
    areas = 0.5 * np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]),
                                 axis=1)
    centroids = triangles.mean(axis=1)
    rng = np.random.default_rng(seed)
    removed = np.zeros(len(faces), dtype=bool)
    for centre in rng.choice(len(faces), size=patches, p=areas / areas.sum()):
        order = np.argsort(np.linalg.norm(centroids - centroids[centre], axis=1))
        taken = np.cumsum(areas[order]) <= share / patches * areas.sum()
        removed[order[:max(int(taken.sum()), 1)]] = True
    return _keep_faces(verts, faces, ~removed)


def camera_direction(verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"]) -> tuple[np.ndarray, float]:
    """Where a single view was seen from: the unit sum of its triangles' area-weighted normals, and that sum's
    length over the area (how one-sided the surface is: 0 for a closed surface, 0.6-0.7 for one view of a FAUST
    body, 1 for a flat patch). A zero vector and 0 where the normals cancel out."""
    triangles = np.asarray(verts, dtype=np.float64)[np.asarray(faces)]
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    total = normals.sum(axis=0)
    area = np.linalg.norm(normals, axis=1).sum()
    length = float(np.linalg.norm(total))
    if not (area > 0 and length > 1e-12 * area):
        return np.zeros(3), 0.0
    return total / length, length / area


def area_weighted_normals(verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"]) -> np.ndarray:
    """(V, 3) each vertex's sum of its triangles' normals scaled by twice their areas (not normalized: for the
    directions, or cosines after dividing by the length); zero for a vertex no triangle holds."""
    triangles = verts[faces]
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    out = np.zeros_like(verts, dtype=np.float64)
    for corner in range(3):
        np.add.at(out, faces[:, corner], normals)
    return out


def _area_samples(triangles: np.ndarray, areas: np.ndarray, pixel: float, seed: int) -> np.ndarray:
    """Points drawn uniformly by area, SAMPLES_PER_PIXEL per pixel-sized piece of the surface."""
    count = int(np.ceil(SAMPLES_PER_PIXEL * areas.sum() / pixel ** 2))
    rng = np.random.default_rng(seed)
    which = rng.choice(len(triangles), size=count, p=areas / areas.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = triangles[which]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def _keep_faces(verts: np.ndarray, faces: np.ndarray, keep: np.ndarray) -> Cut:
    """The triangles where `keep`, and the vertices they use (in the input's order)."""
    faces = faces[keep]
    kept = np.unique(faces)
    renumber = np.full(len(verts), -1, dtype=np.int64)
    renumber[kept] = np.arange(len(kept))
    return Cut(verts[kept], renumber[faces], kept.astype(np.int64))


def _validate(verts, faces) -> tuple[np.ndarray, np.ndarray]:
    verts, faces = np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"verts must be (V, 3), got {verts.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"faces must be (F, 3) with F > 0 (a cut needs triangles), got {faces.shape}")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise ValueError(f"faces must index the {len(verts)} vertices; got values in [{faces.min()}, {faces.max()}]")
    return verts, faces
