"""Mesh hierarchy by repeated randomized Graclus pooling (paper section 3.4, supplementary B).

Level 0 is the input graph with unit edge weights. Each coarser level merges the Graclus pairs of
the level below: its vertex is the count-weighted mean of the merged vertices (eq. 7 with weights
proportional to the number of level-0 vertices), hence the centroid of all the level-0 vertices it
traces back to; its edges are the contracted edges (self loops dropped, parallel edges merged, their
weights summed). The coarsest level is the deformation graph, and `MeshHierarchy.trace()` gives
every input vertex its coarsest node (the composed tracing operation of section 3.4).

Shapes: verts (V, 3), edge_index (2, E), batch (V,) -> levels[l]: verts (V_l, 3),
edge_index (2, E_l), edge_weight (E_l,), batch (V_l,), count (V_l,); clusters[l] (V_l,).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from jaxtyping import Float, Int
from torch import Tensor

from ud2e.mesh.graclus import graclus_cluster

__all__ = ["HierarchyLevel", "MeshHierarchy", "build_hierarchy"]


class HierarchyLevel(NamedTuple):
    """One level of a mesh hierarchy (a packed batch of graphs).

    Attributes:
        verts: (V_l, 3) positions.
        edge_index: (2, E_l) long, both directions, sorted by source, no self loops or duplicates.
        edge_weight: (E_l,) number of level-0 edges each edge stands for (1 at level 0).
        batch: (V_l,) long graph of each vertex, sorted.
        count: (V_l,) long number of level-0 vertices each vertex stands for.
    """

    verts: Tensor
    edge_index: Tensor
    edge_weight: Tensor
    batch: Tensor
    count: Tensor


class MeshHierarchy(NamedTuple):
    """Levels finest first, and the pooling maps between consecutive levels.

    Attributes:
        levels: L levels; `levels[0]` is the input, `levels[-1]` the deformation graph.
        clusters: L - 1 maps; `clusters[l]` (V_l,) gives each level-l vertex its level-(l+1) vertex.
    """

    levels: tuple[HierarchyLevel, ...]
    clusters: tuple[Tensor, ...]

    @property
    def graph(self) -> HierarchyLevel:
        """The coarsest level, used as the deformation graph."""
        return self.levels[-1]

    @property
    def num_graphs(self) -> int:
        """Number of packed meshes."""
        batch = self.levels[0].batch
        return int(batch[-1]) + 1 if batch.numel() else 0

    def trace(self) -> Int[Tensor, " V"]:
        """Coarsest node of every level-0 vertex: the composed cluster maps, O(V) per level.

        Returns:
            (V_0,) long indices into `levels[-1]`.
        """
        node = torch.arange(self.levels[0].verts.shape[0], device=self.levels[0].verts.device)
        for cluster in self.clusters:
            node = cluster[node]
        return node


@torch.no_grad()
def build_hierarchy(
    verts: Float[Tensor, "V 3"],
    edge_index: Int[Tensor, "2 E"],
    *,
    levels: int = 4,
    batch: Int[Tensor, " V"] | None = None,
    generator: torch.Generator | None = None,
) -> MeshHierarchy:
    """Pool a (packed) mesh graph `levels - 1` times with randomized Graclus.

    A constant of the mesh (like a Laplacian), so it is built without gradients; a new generator
    state gives a new random hierarchy.

    Args:
        verts: (V, 3) positions.
        edge_index: (2, E) both directions, no self loops, no duplicates (e.g. `mesh_edge_index`).
        levels: number of levels L including the input (>= 1); the paper uses 4.
        batch: (V,) sorted graph index of each vertex for a packed batch; None means one graph.
        generator: random source for Graclus tie-breaking; None uses torch's global generator.

    Returns:
        `MeshHierarchy` with L levels and L - 1 cluster maps, on the input's device.
    """
    _validate(verts, edge_index, levels, batch)
    device = verts.device
    num_verts = verts.shape[0]
    if batch is None:
        batch = torch.zeros(num_verts, dtype=torch.long, device=device)
    level = HierarchyLevel(
        verts=verts.detach(),
        edge_index=edge_index.long(),
        edge_weight=torch.ones(edge_index.shape[1], dtype=verts.dtype, device=device),
        batch=batch.long(),
        count=torch.ones(num_verts, dtype=torch.long, device=device),
    )
    all_levels = [level]
    clusters = []
    for _ in range(levels - 1):
        cluster = graclus_cluster(level.edge_index, level.verts.shape[0], level.edge_weight, generator=generator)
        level = _pool(level, cluster)
        all_levels.append(level)
        clusters.append(cluster)
    return MeshHierarchy(tuple(all_levels), tuple(clusters))


def _pool(level: HierarchyLevel, cluster: Tensor) -> HierarchyLevel:
    """Merge the vertices of each cluster and contract the edges."""
    num_coarse = int(cluster.max()) + 1 if cluster.numel() else 0
    count = torch.zeros(num_coarse, dtype=torch.long, device=cluster.device).index_add_(0, cluster, level.count)
    weighted = level.verts * level.count.to(level.verts.dtype)[:, None]
    verts = torch.zeros(num_coarse, 3, dtype=level.verts.dtype, device=cluster.device).index_add_(0, cluster, weighted)
    verts = verts / count.to(verts.dtype)[:, None]
    # All members of a cluster share a graph, so any of them may write it.
    batch = torch.empty(num_coarse, dtype=torch.long, device=cluster.device).scatter_(0, cluster, level.batch)

    src, dst = cluster[level.edge_index[0]], cluster[level.edge_index[1]]
    proper = src != dst
    key, inverse = torch.unique(src[proper] * num_coarse + dst[proper], return_inverse=True)
    weight = torch.zeros(key.shape[0], dtype=level.edge_weight.dtype, device=cluster.device)
    weight.index_add_(0, inverse, level.edge_weight[proper])
    edge_index = torch.stack([key // num_coarse, key % num_coarse])
    return HierarchyLevel(verts, edge_index, weight, batch, count)


def _validate(verts: Tensor, edge_index: Tensor, levels: int, batch: Tensor | None) -> None:
    if levels < 1:
        raise ValueError(f"levels must be >= 1, got {levels}")
    if verts.shape[0] == 0:
        raise ValueError("verts is empty (V = 0)")
    if edge_index.numel():
        low, high = torch.aminmax(edge_index)
        if int(low) < 0 or int(high) >= verts.shape[0]:
            raise ValueError(
                f"edge_index holds vertices in [{int(low)}, {int(high)}], but there are {verts.shape[0]} vertices"
            )
    if batch is not None:
        if batch.shape[0] != verts.shape[0]:
            raise ValueError(f"batch must be ({verts.shape[0]},), got {tuple(batch.shape)}")
        if batch.numel() > 1 and not bool((batch[1:] >= batch[:-1]).all()):
            raise ValueError("batch must be sorted (vertices of each graph contiguous)")
        if int(batch[0]) != 0:
            raise ValueError(f"batch must start at graph 0, got {int(batch[0])}")
