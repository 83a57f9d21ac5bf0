"""Max pooling over clusters through a dense, padded member table.

A cluster vector (V,) maps every vertex of a level to its vertex of the next level (Graclus: one or two
members each). `member_table` turns it into an (M, P) table of the members of each cluster, padded with the
cluster's first member, so that pooling is one gather + max. The same table with `cluster = batch` gives the
per-mesh global max pool of PointNet.

Shapes: cluster (V,) -> members (M, P), P = largest cluster; feats (V, C) -> pooled (M, C).
"""

from __future__ import annotations

import torch
from jaxtyping import Float, Int
from torch import Tensor

from ud2e.nn.gather_max import gather_max

__all__ = ["max_pool", "member_table"]


@torch.no_grad()
def member_table(cluster: Int[Tensor, " V"], num_clusters: int | None = None) -> Int[Tensor, "M P"]:
    """Members of every cluster, padded with the cluster's first (lowest-id) member.

    A constant of the hierarchy: build it once, outside `forward`.

    Args:
        cluster: (V,) long, cluster id of every vertex, in [0, M); every cluster must have a member.
        num_clusters: M; defaults to cluster.max() + 1.

    Returns:
        (M, P) long vertex ids, P = size of the largest cluster.
    """
    if cluster.ndim != 1 or cluster.numel() == 0:
        raise ValueError(f"cluster must be a non-empty (V,) vector, got {tuple(cluster.shape)}")
    if cluster.dtype != torch.long:
        raise ValueError(f"cluster must be int64, got {cluster.dtype}")
    if int(cluster.min()) < 0:
        raise ValueError(f"cluster ids must be >= 0, got min {int(cluster.min())}")
    if num_clusters is None:
        num_clusters = int(cluster.max()) + 1
    if int(cluster.max()) >= num_clusters:
        raise ValueError(f"cluster ids reach {int(cluster.max())} but num_clusters={num_clusters}")
    size = torch.bincount(cluster, minlength=num_clusters)
    if bool((size == 0).any()):
        empty = int(torch.nonzero(size == 0)[0])
        raise ValueError(f"cluster ids must be consecutive: cluster {empty} of {num_clusters} has no member")
    order = torch.argsort(cluster, stable=True)  # vertices grouped by cluster, ascending ids inside
    start = torch.cumsum(size, 0) - size
    width = int(size.max())
    table = order[start].unsqueeze(1).repeat(1, width)
    slot = torch.arange(cluster.numel(), device=cluster.device) - start[cluster[order]]
    table[cluster[order], slot] = order
    return table


def max_pool(feats: Float[Tensor, "V C"], members: Int[Tensor, "M P"]) -> Float[Tensor, "M C"]:
    """Channel-wise max over the members of each cluster.

    Args:
        feats: (V, C) features of the finer level.
        members: (M, P) table from `member_table`.

    Returns:
        (M, C) features of the coarser level.
    """
    return gather_max(feats, members)
