"""Points drawn from a shape as a frame estimator sees it, and the defects of real scans added to them.

`surface_points` draws points uniformly by area from a mesh (or picks points of a point cloud), so that the
estimator sees the same thing whatever the meshing or resolution. `scan_defects` imitates what real inputs
have: sensor noise, holes, and a single view (only the points facing one direction). Both are seeded.

Shapes: verts (V, 3), faces (F, 3) or (0, 3) for a point cloud -> points (P, 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from jaxtyping import Float, Int

__all__ = ["ScanDefects", "estimate_normals", "point_features", "rotate_features", "scan_defects", "surface_points"]

NORMAL_NEIGHBOURS = 12  # points whose spread gives a point cloud's normal


def surface_points(verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"], count: int,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray | None]:
    """`count` points uniform by area on the mesh, with the unit normals of their faces; for a point cloud
    (no faces), `count` of its points drawn with replacement only when it has fewer, and no normals.

    Returns:
        points (count, 3) and normals (count, 3) or None.
    """
    verts = np.asarray(verts, dtype=np.float64)
    if len(faces) == 0:
        rows = rng.choice(len(verts), size=count, replace=len(verts) < count)
        return verts[rows], None
    tri = verts[np.asarray(faces, dtype=np.int64)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cross, axis=1)
    if area.sum() <= 0:
        raise ValueError("the mesh has zero area: every face is degenerate")
    chosen = rng.choice(len(faces), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[chosen]
    points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    normals = cross[chosen] / np.maximum(area[chosen], 1e-20)[:, None]
    return points, normals


@dataclass(frozen=True)
class ScanDefects:
    """How often and how strongly `scan_defects` damages a sample (lengths in metres, a body's units).

    noise: the largest standard deviation of Gaussian noise (each sample draws one in [0, noise]).
    hole_chance, holes, hole_radius: the chance of cutting holes, up to `holes` balls of radius in hole_radius.
    view_chance: the chance of keeping only the points whose normal faces a random horizontal-ish direction
        (one depth-camera view; needs normals).
    """

    noise: float = 0.01
    hole_chance: float = 0.5
    holes: int = 3
    hole_radius: tuple[float, float] = (0.04, 0.15)
    view_chance: float = 0.15


def scan_defects(points: Float[np.ndarray, "P 3"], normals: Float[np.ndarray, "P 3"] | None, count: int,
                 rng: np.random.Generator, defects: ScanDefects = ScanDefects()) -> tuple[np.ndarray, np.ndarray | None]:
    """`count` points of `points` after noise, holes and perhaps a single view (see ScanDefects), with their
    normals (None when none were given; noise leaves them as they were).

    Removed points are replaced by repeating survivors, so the count stays fixed; at least a quarter of the
    points always survive, so that the shape stays recognisable.
    """
    keep = np.ones(len(points), dtype=bool)
    if normals is not None and rng.random() < defects.view_chance:
        view = rng.normal(size=3) * np.array([1.0, 0.3, 1.0])
        keep &= normals @ (view / np.linalg.norm(view)) > 0
    if rng.random() < defects.hole_chance:
        for _ in range(rng.integers(1, defects.holes + 1)):
            center = points[rng.integers(len(points))]
            radius = rng.uniform(*defects.hole_radius)
            keep &= np.linalg.norm(points - center, axis=1) > radius
    if keep.sum() < len(points) // 4:
        keep[:] = True
    survivors = np.flatnonzero(keep)
    rows = survivors[rng.choice(len(survivors), size=count, replace=len(survivors) < count)]
    noisy = points[rows] + rng.normal(size=(count, 3)) * rng.uniform(0.0, defects.noise)
    return noisy, None if normals is None else normals[rows]


def estimate_normals(points: Float[np.ndarray, "P 3"]) -> np.ndarray:
    """Unit normals of a point cloud: the direction of least spread of each point's NORMAL_NEIGHBOURS nearest
    points, turned away from the cloud's centroid (right on a convex-ish body, wrong in some folds)."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    _, rows = cKDTree(points).query(points, k=min(NORMAL_NEIGHBOURS, len(points)))
    near = points[rows] - points[rows].mean(axis=1, keepdims=True)  # (P, k, 3)
    _, vectors = np.linalg.eigh(np.einsum("pki,pkj->pij", near, near))
    normals = vectors[:, :, 0]
    outward = np.sum(normals * (points - points.mean(axis=0)), axis=1) < 0
    normals[outward] = -normals[outward]
    return normals


def point_features(points: Float[np.ndarray, "P 3"], normals: Float[np.ndarray, "P 3"] | None,
                   with_normals: bool) -> np.ndarray:
    """(P, 3) positions, or (P, 6) positions and unit normals (estimated from the points when None)."""
    if not with_normals:
        return np.asarray(points, dtype=np.float64)
    normals = estimate_normals(points) if normals is None else normals
    return np.hstack([points, normals])


def rotate_features(features: Float[np.ndarray, "*b P C"], rotation: Float[np.ndarray, "*b 3 3"]) -> np.ndarray:
    """Features (positions, and normals in columns 3-5 when C = 6) rotated by `rotation` (batches broadcast)."""
    parts = [features[..., i:i + 3] for i in range(0, features.shape[-1], 3)]
    return np.concatenate([np.einsum("...ij,...pj->...pi", rotation, part) for part in parts], axis=-1)
