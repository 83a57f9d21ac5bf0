"""Graphs of meshes and point clouds as PyG-style edge lists, and packing of several graphs.

Every edge list here is `(2, E)` long with both directions present, sorted by source (then
target), without duplicates or self loops.

Shapes: faces (F, 3) -> edge_index (2, E); verts (V, 3) -> edge_index (2, V k .. 2 V k);
lists of (V_i, 3) and (2, E_i) -> verts (sum V_i, 3), edge_index (2, sum E_i), batch (sum V_i,).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from jaxtyping import Float, Int
from scipy.spatial import cKDTree
from torch import Tensor

__all__ = ["batch_graphs", "knn_edge_index", "mesh_edge_index"]


def mesh_edge_index(faces: Int[Tensor, "F 3"], num_verts: int) -> Int[Tensor, "2 E"]:
    """Undirected edges of a triangle mesh, both directions.

    Args:
        faces: (F, 3) vertex indices in [0, num_verts).
        num_verts: number of vertices (isolated vertices simply have no edges).

    Returns:
        (2, E) long on the faces' device, sorted by source then target, no duplicates, no self
        loops (degenerate faces contribute only their proper edges).
    """
    if num_verts < 0:
        raise ValueError(f"num_verts must be >= 0, got {num_verts}")
    if faces.numel() and (int(faces.min()) < 0 or int(faces.max()) >= num_verts):
        raise ValueError(
            f"faces index vertices in [{int(faces.min())}, {int(faces.max())}], but num_verts is {num_verts}"
        )
    faces = faces.long()
    src = torch.cat([faces[:, 0], faces[:, 1], faces[:, 2], faces[:, 1], faces[:, 2], faces[:, 0]])
    dst = torch.cat([faces[:, 1], faces[:, 2], faces[:, 0], faces[:, 0], faces[:, 1], faces[:, 2]])
    return _unique_edges(src, dst, num_verts)


def knn_edge_index(verts: Float[Tensor, "V 3"], k: int = 8) -> Int[Tensor, "2 E"]:
    """Symmetric k-nearest-neighbour graph of a point cloud.

    Each point is joined to its `k` nearest other points (a duplicate point counts as a
    neighbour, the point itself never does); the union with the reversed edges makes it
    undirected, so a vertex can have more than `k` neighbours.

    Args:
        verts: (V, 3) positions.
        k: neighbours per point; clipped to V - 1.

    Returns:
        (2, E) long on the verts' device, sorted by source, no duplicates, no self loops.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    num_verts = verts.shape[0]
    k = min(k, num_verts - 1)
    if k < 1:
        return torch.empty(2, 0, dtype=torch.long, device=verts.device)
    points = verts.detach().cpu().double().numpy()
    if not np.all(np.isfinite(points)):
        raise ValueError("verts contain non-finite values")
    # k + 1 hits include the point itself, unless it hides among exact duplicates.
    _, neighbours = cKDTree(points).query(points, k=k + 1)
    rows = np.broadcast_to(np.arange(num_verts)[:, None], neighbours.shape)
    other = neighbours != rows
    keep = other & (np.cumsum(other, axis=1) <= k)
    src = torch.from_numpy(rows[keep].astype(np.int64)).to(verts.device)
    dst = torch.from_numpy(neighbours[keep].astype(np.int64)).to(verts.device)
    return _unique_edges(torch.cat([src, dst]), torch.cat([dst, src]), num_verts)


def batch_graphs(
    verts_list: Sequence[Float[Tensor, "_ 3"]],
    edge_index_list: Sequence[Int[Tensor, "2 _"]],
) -> tuple[Float[Tensor, "V 3"], Int[Tensor, "2 E"], Int[Tensor, " V"]]:
    """Pack graphs PyG-style: concatenate vertices, offset and concatenate edges.

    Args:
        verts_list: B tensors (V_b, 3), same dtype and device.
        edge_index_list: B tensors (2, E_b) indexing their own graph's vertices.

    Returns:
        verts (sum V_b, 3), edge_index (2, sum E_b) into the packed vertices, and batch
        (sum V_b,) long giving the graph of each vertex (sorted, 0..B-1).
    """
    if len(verts_list) == 0 or len(verts_list) != len(edge_index_list):
        raise ValueError(
            f"need one edge_index per verts and at least one graph, got {len(verts_list)} verts and "
            f"{len(edge_index_list)} edge_index"
        )
    sizes = [v.shape[0] for v in verts_list]
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).tolist()
    device = verts_list[0].device
    for b, (edges, size) in enumerate(zip(edge_index_list, sizes)):
        if edges.numel() and (int(edges.min()) < 0 or int(edges.max()) >= size):
            raise ValueError(
                f"edge_index_list[{b}] indexes vertices in [{int(edges.min())}, {int(edges.max())}], "
                f"but graph {b} has {size} vertices"
            )
    verts = torch.cat(list(verts_list))
    edge_index = torch.cat([e.to(device) + off for e, off in zip(edge_index_list, offsets)], dim=1)
    batch = torch.repeat_interleave(
        torch.arange(len(sizes), device=device), torch.tensor(sizes, device=device)
    )
    return verts, edge_index, batch


def _unique_edges(src: Tensor, dst: Tensor, num_verts: int) -> Tensor:
    """Sorted, de-duplicated (2, E) edges without self loops."""
    proper = src != dst
    key = torch.unique(src[proper] * num_verts + dst[proper])
    return torch.stack([key // num_verts, key % num_verts])
