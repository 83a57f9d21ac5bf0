"""A pair curriculum (beyond the paper): pairs of similar shapes first, widening to all pairs.

With wide articulations, Chamfer-driven training falls into fits that put a limb on the wrong limb; pairs of
similar poses do not have that trap, and what the network learns on them carries over to wider pairs.
CycleConsistentDeformation draws each pair among a shape's 20 nearest neighbours and needed a third of the
epochs for it (shared/notes/learning-signal.md). Here the neighbours are found without labels: every shape is
described by a coarse distance field (the distance from a fixed grid of probe points to its nearest vertex,
shapes centred, metres), whose L2 distance follows the Chamfer distance between the shapes. A training pair
takes its target among the source's k nearest shapes, k growing geometrically from `start` to `neighbours`
over the first `until` pairs, then uniformly among all shapes as in the paper.

Shapes: verts (V, 3) -> descriptor (P,); descriptors (n, P) -> neighbours (n, K).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from jaxtyping import Float, Int
from scipy.spatial import cKDTree

__all__ = ["PairCurriculum", "distance_field_descriptor", "nearest_shapes"]

# Probe grid over a standing adult in metres, centred: 6 x 12 x 6 points.
_PROBES = np.stack(
    np.meshgrid(np.linspace(-0.5, 0.5, 6), np.linspace(-0.95, 0.95, 12), np.linspace(-0.4, 0.4, 6), indexing="ij"),
    axis=-1,
).reshape(-1, 3)


def distance_field_descriptor(verts: Float[np.ndarray, "V 3"]) -> Float[np.ndarray, " P"]:
    """Distances from a fixed probe grid to the nearest vertex of the centred shape (metres).

    Args:
        verts: (V, 3) vertex positions in metres (centred here).

    Returns:
        (P,) float32 descriptor; L2 distances between descriptors rank shapes by similarity.
    """
    verts = np.asarray(verts, dtype=np.float64)
    distance, _ = cKDTree(verts - verts.mean(axis=0)).query(_PROBES)
    return distance.astype(np.float32)


def nearest_shapes(descriptors: Float[np.ndarray, "n P"], k: int) -> Int[np.ndarray, "n K"]:
    """The k nearest other shapes of every shape by descriptor distance, nearest first.

    Args:
        descriptors: (n, P) one descriptor per shape.
        k: neighbours per shape, 1 <= k <= n - 1.

    Returns:
        (n, k) int64 indices into the rows of `descriptors`, never the shape itself.
    """
    n = len(descriptors)
    if not 1 <= k <= n - 1:
        raise ValueError(f"k must be in [1, {n - 1}] for {n} shapes, got {k}")
    d = np.asarray(descriptors, dtype=np.float64)
    squared = (d * d).sum(axis=1)
    out = np.empty((n, k), dtype=np.int64)
    for start in range(0, n, 1024):  # blocks of rows keep the distance matrix small
        rows = slice(start, min(start + 1024, n))
        dist = squared[rows, None] + squared[None, :] - 2.0 * d[rows] @ d.T
        dist[np.arange(dist.shape[0]), np.arange(rows.start, rows.stop)] = np.inf
        part = np.argpartition(dist, k - 1, axis=1)[:, :k]
        order = np.take_along_axis(dist, part, axis=1).argsort(axis=1, kind="stable")
        out[rows] = np.take_along_axis(part, order, axis=1)
    return out


@dataclass(frozen=True)
class PairCurriculum:
    """Which targets pair number i may draw for a source.

    Attributes:
        neighbours: (n, K) nearest shapes of every shape (positions in the list of training shapes).
        start: candidates at pair 0 (k nearest), >= 1.
        until: pair number from which targets are uniform over all shapes.
    """

    neighbours: np.ndarray
    start: int
    until: int

    def __post_init__(self) -> None:
        if self.neighbours.ndim != 2 or self.neighbours.shape[1] < 1:
            raise ValueError(f"neighbours must be (n, K), got {self.neighbours.shape}")
        if not 1 <= self.start <= self.neighbours.shape[1]:
            raise ValueError(f"start must be in [1, {self.neighbours.shape[1]}], got {self.start}")
        if self.until < 1:
            raise ValueError(f"until must be >= 1, got {self.until}")

    def candidates(self, i: int) -> int:
        """How many nearest shapes pair i draws its target from; 0 means all shapes (uniform)."""
        if i >= self.until:
            return 0
        width = self.neighbours.shape[1]
        k = self.start * (width / self.start) ** (i / self.until)
        return min(width, max(self.start, int(math.floor(k))))

    def target(self, source: int, i: int, rng: np.random.Generator) -> int | None:
        """A target for `source` at pair i, or None when pair i draws uniformly."""
        k = self.candidates(i)
        if k == 0:
            return None
        return int(self.neighbours[source, rng.integers(k)])
