"""Farthest-point sampling: well-spread vertices of a shape, and a point cloud's decimation by it.

Shapes: verts (V, 3) -> sample indices (S,); a point cloud (P, 3) -> `Decimation` of S points.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float, Int
from scipy.spatial import cKDTree

from ud2e.mesh.decimate import Decimation

__all__ = ["farthest_point_samples", "farthest_point_subsample"]


def farthest_point_samples(verts: Float[np.ndarray, "V 3"], count: int, start: int = 0) -> Int[np.ndarray, " S"]:
    """Indices of `count` vertices spread over the shape by greedy farthest-point sampling (deterministic).

    Args:
        verts: (V, 3) positions.
        count: how many samples; all vertices (in FPS order) when count >= V.
        start: the first sample.

    Returns:
        (min(count, V),) int64 distinct vertex indices.
    """
    verts = np.asarray(verts, dtype=np.float64)
    count = min(int(count), len(verts))
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = start
    nearest = np.square(verts - verts[start]).sum(axis=1)
    # One contiguous array per coordinate and in-place operations: the same sums in the same order as the
    # (V, 3) form (so the same samples), about 10x faster than reducing its short rows
    x, y, z = (np.ascontiguousarray(verts[:, k]) for k in range(3))
    distance, square = np.empty_like(x), np.empty_like(x)
    for i in range(1, count):
        c = int(np.argmax(nearest))
        chosen[i] = c
        np.subtract(x, x[c], out=distance)
        np.multiply(distance, distance, out=distance)
        for axis in (y, z):
            np.subtract(axis, axis[c], out=square)
            np.multiply(square, square, out=square)
            np.add(distance, square, out=distance)
        np.minimum(nearest, distance, out=nearest)
    return chosen


def farthest_point_subsample(points: Float[np.ndarray, "P 3"], count: int, seed: int) -> Decimation:
    """`count` farthest-point samples of a point cloud from a seeded random start; every point maps to its
    nearest sample (the decimation of a point cloud, which has no faces to collapse)."""
    start = int(np.random.default_rng(seed).integers(len(points)))
    samples = np.asarray(points)[farthest_point_samples(points, count, start=start)]
    vertex_map = cKDTree(samples).query(points)[1].astype(np.int64)
    return Decimation(verts=samples, faces=np.zeros((0, 3), dtype=np.int64), vertex_map=vertex_map)
