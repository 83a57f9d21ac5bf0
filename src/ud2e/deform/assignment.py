"""Node-to-vertex assignment: which deformation-graph nodes control a vertex, and with what weights.

Two assignments share one weighting so that the ablation isolates the choice of control nodes:
- trace and propagation (section 3.4): a vertex's home node (the coarsest node it traces to through the mesh
  hierarchy) plus that node's neighbours in the deformation graph;
- k nearest nodes in Euclidean space (the baseline the paper argues against).
Skinning weights are ``w = exp(-d^2 / (2 sigma^2))``, normalized per vertex, with ``sigma = 0.5 * mean edge
length`` of the vertex's deformation graph.

Anchors are constants of a mesh (and of its hierarchy): everything here runs under ``torch.no_grad()`` and
returns tensors without history, so they can be built once, outside ``forward``.

Shapes: verts (V, 3), home (V,), nodes (N, 3), edge_index (2, E), node_batch (N,), Anchors.index/weight (V, K).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from jaxtyping import Bool, Float, Int
from scipy.spatial import cKDTree
from torch import Tensor

__all__ = [
    "Anchors",
    "NeighbourTable",
    "anchors_from_nearest",
    "full_resolution_anchors",
    "graph_sigma",
    "knn_anchors",
    "neighbour_table",
    "skinning_weights",
    "trace_propagation_anchors",
]

_CHUNK = 1 << 16  # vertices per chunk when computing weights: keeps the (chunk, K) temporaries in cache


class Anchors(NamedTuple):
    """Control nodes of every vertex and their skinning weights.

    Attributes:
        index: ``(V, K)`` node indices. Padded slots repeat a valid index (the vertex's first node).
        weight: ``(V, K)`` weights, each row sums to 1; padded slots are exactly 0.
    """

    index: Int[Tensor, "V K"]
    weight: Float[Tensor, "V K"]


class NeighbourTable(NamedTuple):
    """Padded adjacency of a graph: ``index[n, :degree(n)]`` are the neighbours of node ``n`` (ascending).

    Attributes:
        index: ``(N, D)`` with ``D`` the maximum degree; padded slots hold ``n`` itself.
        mask: ``(N, D)`` True on real neighbours.
    """

    index: Int[Tensor, "N D"]
    mask: Bool[Tensor, "N D"]


def _check_points(name: str, x: Tensor) -> None:
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must be (num_points, 3), got {tuple(x.shape)}")


def _check_edge_index(edge_index: Tensor, num_nodes: int) -> None:
    if edge_index.ndim != 2 or edge_index.shape[0] != 2:
        raise ValueError(f"edge_index must be (2, E), got {tuple(edge_index.shape)}")
    if edge_index.numel() and (int(edge_index.min()) < 0 or int(edge_index.max()) >= num_nodes):
        raise ValueError(
            f"edge_index values must lie in [0, {num_nodes}), got [{int(edge_index.min())}, {int(edge_index.max())}]"
        )


def _check_index(name: str, index: Tensor, length: int, bound: int) -> None:
    if index.shape != (length,):
        raise ValueError(f"{name} must be ({length},), got {tuple(index.shape)}")
    if length and (int(index.min()) < 0 or int(index.max()) >= bound):
        raise ValueError(f"{name} values must lie in [0, {bound}), got [{int(index.min())}, {int(index.max())}]")


def _batch_or_zeros(batch: Tensor | None, length: int, device: torch.device) -> Tensor:
    if batch is None:
        return torch.zeros(length, dtype=torch.long, device=device)
    if batch.shape != (length,):
        raise ValueError(f"batch vector must be ({length},), got {tuple(batch.shape)}")
    return batch.long()


def neighbour_table(edge_index: Int[Tensor, "2 E"], num_nodes: int) -> NeighbourTable:
    """Build the padded neighbour table of a graph in one vectorized pass (no loop over nodes).

    Edges are sorted by (source, target); the slot of an edge inside its source's row is its position minus the
    cumulative degree of the preceding sources.

    Args:
        edge_index: directed edges (both directions present for an undirected graph), no self loops or duplicates.
        num_nodes: number of nodes ``N``.

    Returns:
        The :class:`NeighbourTable`.
    """
    _check_edge_index(edge_index, num_nodes)
    device = edge_index.device
    src, dst = edge_index.long()
    if bool((src == dst).any()):
        raise ValueError(f"edge_index has {int((src == dst).sum())} self loops; the deformation graph must have none")
    key = src * num_nodes + dst
    key, order = torch.sort(key)
    if bool((key[1:] == key[:-1]).any()):
        raise ValueError(f"edge_index has {int((key[1:] == key[:-1]).sum())} duplicate edges")
    src, dst = src[order], dst[order]
    degree = torch.bincount(src, minlength=num_nodes)
    width = int(degree.max()) if src.numel() else 0
    first_slot = torch.cumsum(degree, 0) - degree  # position of each node's first edge in the sorted list
    slot = torch.arange(src.numel(), device=device) - first_slot[src]
    index = torch.arange(num_nodes, device=device)[:, None].repeat(1, width)
    index[src, slot] = dst
    mask = torch.zeros(num_nodes, width, dtype=torch.bool, device=device)
    mask[src, slot] = True
    return NeighbourTable(index, mask)


@torch.no_grad()
def graph_sigma(
    nodes: Float[Tensor, "N 3"], edge_index: Int[Tensor, "2 E"], node_batch: Int[Tensor, "N"] | None = None
) -> Float[Tensor, "N"]:
    """Default skinning width of every node: half the mean edge length of its own deformation graph.

    Args:
        nodes: node positions (packed over meshes).
        edge_index: graph edges; each edge belongs to the mesh of its source node.
        node_batch: mesh of each node; None for a single mesh.

    Returns:
        ``sigma`` per node, equal within a mesh. A mesh whose graph has no edges gets 1 (its vertices then have a
        single control node, whose normalized weight is 1 whatever sigma is).
    """
    _check_points("nodes", nodes)
    _check_edge_index(edge_index, nodes.shape[0])
    batch = _batch_or_zeros(node_batch, nodes.shape[0], nodes.device)
    num_graphs = int(batch.max()) + 1 if batch.numel() else 0
    src, dst = edge_index.long()
    length = torch.linalg.vector_norm(nodes[src] - nodes[dst], dim=1)
    graph_of_edge = batch[src]
    total = torch.zeros(num_graphs, dtype=nodes.dtype, device=nodes.device).index_add_(0, graph_of_edge, length)
    count = torch.bincount(graph_of_edge, minlength=num_graphs)
    per_graph = torch.where(count > 0, 0.5 * total / count.clamp_min(1), torch.ones_like(total))
    return per_graph[batch]


@torch.no_grad()
def skinning_weights(
    verts: Float[Tensor, "V 3"],
    nodes: Float[Tensor, "N 3"],
    index: Int[Tensor, "V K"],
    valid_mask: Bool[Tensor, "V K"],
    sigma: float | Float[Tensor, "V"],
) -> Float[Tensor, "V K"]:
    """Gaussian skinning weights ``exp(-d^2 / (2 sigma^2))`` normalized over the valid slots of each vertex.

    The smallest ``d^2`` of a row is subtracted before the exponential, so the nearest valid node always gets
    ``exp(0) = 1`` before normalization: a vertex far from all its nodes never ends up with all-zero weights.

    Args:
        verts: vertex positions.
        nodes: node positions.
        index: control nodes of every vertex.
        valid_mask: False on padded slots; every row needs at least one True.
        sigma: kernel width, one number or one per vertex (positive).

    Returns:
        Weights, rows summing to 1, exactly 0 on invalid slots, in ``verts.dtype``.
    """
    _check_points("verts", verts)
    _check_points("nodes", nodes)
    if index.shape != valid_mask.shape or index.shape[0] != verts.shape[0]:
        raise ValueError(
            f"index and valid_mask must both be (V={verts.shape[0]}, K), got {tuple(index.shape)} and "
            f"{tuple(valid_mask.shape)}"
        )
    if index.shape[1] == 0 or not bool(valid_mask.any(dim=1).all()):
        raise ValueError("every vertex needs at least one valid control node")
    sigma_t = torch.as_tensor(sigma, dtype=verts.dtype, device=verts.device)
    if sigma_t.ndim == 1 and sigma_t.shape[0] != verts.shape[0]:
        raise ValueError(f"sigma must be a number or ({verts.shape[0]},), got {tuple(sigma_t.shape)}")
    if not bool((sigma_t > 0).all()):
        raise ValueError("sigma must be positive")
    inv_two_var = (0.5 / sigma_t**2).reshape(-1, 1)  # (1, 1) or (V, 1)
    coords = nodes.to(verts.dtype).T.contiguous()  # (3, N): one gather per coordinate beats a (V, K, 3) gather
    weight = torch.empty(index.shape, dtype=verts.dtype, device=verts.device)
    for start in range(0, verts.shape[0], _CHUNK):
        rows = slice(start, start + _CHUNK)
        chunk_index, chunk_verts = index[rows], verts[rows]
        d2 = torch.zeros(chunk_index.shape, dtype=verts.dtype, device=verts.device)
        for c in range(3):
            diff = coords[c][chunk_index].sub_(chunk_verts[:, c : c + 1])
            d2.addcmul_(diff, diff)
        d2.masked_fill_(~valid_mask[rows], float("inf"))
        d2.sub_(d2.amin(dim=1, keepdim=True))
        scale = inv_two_var if inv_two_var.shape[0] == 1 else inv_two_var[rows]
        w = d2.mul_(-scale).exp_()  # exp(-inf) = 0 on invalid slots
        weight[rows] = w.div_(w.sum(dim=1, keepdim=True))
    return weight


def _node_sigma(
    sigma: float | Tensor | None, nodes: Tensor, edge_index: Tensor | None, node_batch: Tensor | None
) -> float | Tensor:
    """Sigma per node (tensor) or one number, from the ``sigma`` argument of the public functions."""
    if sigma is None:
        if edge_index is None:
            raise ValueError(
                "sigma is None and no edge_index was given: pass edge_index=<deformation-graph edges> for the default "
                "sigma = 0.5 * mean edge length, or sigma="
            )
        return graph_sigma(nodes, edge_index, node_batch)
    if isinstance(sigma, Tensor) and sigma.shape != (nodes.shape[0],):
        raise ValueError(f"a sigma tensor must hold one value per node ({nodes.shape[0]},), got {tuple(sigma.shape)}")
    return sigma


@torch.no_grad()
def trace_propagation_anchors(
    verts: Float[Tensor, "V 3"],
    home: Int[Tensor, "V"],
    nodes: Float[Tensor, "N 3"],
    edge_index: Int[Tensor, "2 E"],
    *,
    node_batch: Int[Tensor, "N"] | None = None,
    sigma: float | Float[Tensor, "N"] | None = None,
) -> Anchors:
    """Trace-and-propagation anchors (section 3.4): the home node of a vertex plus its graph neighbours.

    Args:
        verts: vertex positions (packed over meshes).
        home: the deformation-graph node every vertex traces to (``MeshHierarchy.trace()``).
        nodes: deformation-graph node positions.
        edge_index: deformation-graph edges.
        node_batch: mesh of each node, for a per-mesh default sigma; None for one mesh.
        sigma: kernel width, one number or one per node; None: :func:`graph_sigma`.

    Returns:
        Anchors with ``K = 1 + max degree``; slot 0 is the home node.
    """
    _check_points("verts", verts)
    _check_points("nodes", nodes)
    _check_index("home", home, verts.shape[0], nodes.shape[0])
    home = home.long()
    table = neighbour_table(edge_index, nodes.shape[0])
    # Anchor rows of every node (itself, then its neighbours), so that each vertex needs one row gather.
    node_index = torch.cat([torch.arange(nodes.shape[0], device=home.device)[:, None], table.index], dim=1)
    node_valid = torch.cat([torch.ones(nodes.shape[0], 1, dtype=torch.bool, device=home.device), table.mask], dim=1)
    index, valid = node_index[home], node_valid[home]
    node_sigma = _node_sigma(sigma, nodes, edge_index, node_batch)
    vert_sigma = node_sigma[home] if isinstance(node_sigma, Tensor) else node_sigma
    return Anchors(index, skinning_weights(verts, nodes, index, valid, vert_sigma))


def _nearest_kdtree(
    query: Tensor, ref: Tensor, k: int, query_batch: Tensor, ref_batch: Tensor
) -> tuple[Tensor, Tensor]:
    """k nearest ``ref`` points of every ``query`` point within its batch element, with scipy's k-d tree."""
    num_graphs = int(query_batch.max()) + 1 if query_batch.numel() else 0
    index = torch.zeros(query.shape[0], k, dtype=torch.long)
    valid = torch.zeros(query.shape[0], k, dtype=torch.bool)
    query_np = query.detach().cpu().double().numpy()
    ref_np = ref.detach().cpu().double().numpy()
    for b in range(num_graphs):  # a loop over the few meshes of a batch, not over points
        q_rows = torch.nonzero(query_batch == b).flatten()
        r_rows = torch.nonzero(ref_batch == b).flatten()
        if q_rows.numel() == 0:
            continue
        if r_rows.numel() == 0:
            raise ValueError(f"mesh {b} has {q_rows.numel()} query points but no reference points")
        kk = min(k, r_rows.numel())
        _, found = cKDTree(ref_np[r_rows.numpy()]).query(
            query_np[q_rows.numpy()], k=kk, workers=torch.get_num_threads()
        )
        found = torch.from_numpy(np.asarray(found, dtype=np.int64).reshape(-1, kk))
        index[q_rows] = r_rows[found][:, [*range(kk), *[0] * (k - kk)]]
        valid[q_rows, :kk] = True
    return index.to(query.device), valid.to(query.device)


def _nearest_torch(
    query: Tensor, ref: Tensor, k: int, query_batch: Tensor, ref_batch: Tensor
) -> tuple[Tensor, Tensor]:
    """Same as :func:`_nearest_kdtree` with chunked ``torch.cdist`` + ``topk`` (for CUDA tensors)."""
    kk = min(k, ref.shape[0])
    index = torch.zeros(query.shape[0], k, dtype=torch.long, device=query.device)
    valid = torch.zeros(query.shape[0], k, dtype=torch.bool, device=query.device)
    chunk = max(1, (1 << 24) // max(1, ref.shape[0]))
    for start in range(0, query.shape[0], chunk):
        rows = slice(start, start + chunk)
        dist = torch.cdist(query[rows].detach(), ref.detach())
        dist.masked_fill_(query_batch[rows, None] != ref_batch[None, :], float("inf"))
        d, found = torch.topk(dist, kk, dim=1, largest=False)  # ascending
        ok = torch.isfinite(d)
        if not bool(ok[:, 0].all()):
            raise ValueError("some query points have no reference point in their batch element")
        index[rows, :kk] = torch.where(ok, found, found[:, :1])
        index[rows, kk:] = found[:, :1]
        valid[rows, :kk] = ok
    return index, valid


def _nearest(
    query: Tensor, ref: Tensor, k: int, query_batch: Tensor | None, ref_batch: Tensor | None
) -> tuple[Tensor, Tensor]:
    """k nearest reference points per query point, same batch element only; (index, valid) both (Q, k)."""
    q_batch = _batch_or_zeros(query_batch, query.shape[0], query.device)
    r_batch = _batch_or_zeros(ref_batch, ref.shape[0], ref.device)
    if query.device.type == "cpu":
        return _nearest_kdtree(query, ref, k, q_batch, r_batch)
    return _nearest_torch(query, ref, k, q_batch, r_batch)


@torch.no_grad()
def knn_anchors(
    verts: Float[Tensor, "V 3"],
    nodes: Float[Tensor, "N 3"],
    k: int = 7,
    vert_batch: Int[Tensor, "V"] | None = None,
    node_batch: Int[Tensor, "N"] | None = None,
    *,
    edge_index: Int[Tensor, "2 E"] | None = None,
    sigma: float | Float[Tensor, "N"] | None = None,
) -> Anchors:
    """The ablation: the ``k`` nearest nodes of the same mesh in Euclidean space.

    Args:
        verts: vertex positions (packed).
        nodes: node positions (packed).
        k: control nodes per vertex; a mesh with fewer nodes pads with weight-0 slots.
        vert_batch: mesh of each vertex; None for one mesh.
        node_batch: mesh of each node; None for one mesh.
        edge_index: deformation-graph edges, for the default sigma (the same as trace and propagation uses).
        sigma: kernel width, one number or one per node; None needs ``edge_index``.

    Returns:
        Anchors with ``K = k``, nearest first.
    """
    _check_points("verts", verts)
    _check_points("nodes", nodes)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    node_sigma = _node_sigma(sigma, nodes, edge_index, node_batch)
    index, valid = _nearest(verts, nodes, k, vert_batch, node_batch)
    vert_sigma = node_sigma[index[:, 0]] if isinstance(node_sigma, Tensor) else node_sigma
    return Anchors(index, skinning_weights(verts, nodes, index, valid, vert_sigma))


@torch.no_grad()
def anchors_from_nearest(
    points: Float[Tensor, "P 3"],
    ref_verts: Float[Tensor, "R 3"],
    ref_home: Int[Tensor, "R"],
    nodes: Float[Tensor, "N 3"],
    edge_index: Int[Tensor, "2 E"],
    *,
    point_batch: Int[Tensor, "P"] | None = None,
    ref_batch: Int[Tensor, "R"] | None = None,
    node_batch: Int[Tensor, "N"] | None = None,
    sigma: float | Float[Tensor, "N"] | None = None,
) -> Anchors:
    """Trace-and-propagation anchors for points that are not vertices of the mesh.

    A point borrows the home node of its nearest reference vertex (same mesh; found without gradient), and the
    weights are computed at the point's own position. Used for the cycle loss (a deformed source point, deformed
    back by the target's graph) and for vertices of another resolution.

    Args:
        points: query positions (e.g. deformed source vertices near the target).
        ref_verts: vertices of the mesh whose graph deforms the points.
        ref_home: home node of every reference vertex.
        nodes: that mesh's deformation-graph nodes.
        edge_index: that graph's edges.
        point_batch: mesh of each point; None for one mesh.
        ref_batch: mesh of each reference vertex; None for one mesh.
        node_batch: mesh of each node; None for one mesh.
        sigma: as in :func:`trace_propagation_anchors`.

    Returns:
        Anchors of the points.
    """
    _check_points("points", points)
    _check_points("ref_verts", ref_verts)
    _check_index("ref_home", ref_home, ref_verts.shape[0], nodes.shape[0])
    nearest, _ = _nearest(points, ref_verts, 1, point_batch, ref_batch)
    home = ref_home.long()[nearest[:, 0]]
    return trace_propagation_anchors(points.detach(), home, nodes, edge_index, node_batch=node_batch, sigma=sigma)


@torch.no_grad()
def full_resolution_anchors(
    full_verts: Float[Tensor, "Vf 3"],
    vertex_map: Int[Tensor, "Vf"],
    home: Int[Tensor, "Vd"],
    nodes: Float[Tensor, "N 3"],
    edge_index: Int[Tensor, "2 E"],
    *,
    node_batch: Int[Tensor, "N"] | None = None,
    sigma: float | Float[Tensor, "N"] | None = None,
) -> Anchors:
    """Anchors of the original (full-resolution) vertices through the decimation map.

    A full-resolution vertex inherits the home node of the decimated vertex it collapsed into
    (``home[vertex_map]``); weights use its own position.

    Args:
        full_verts: original vertices.
        vertex_map: decimated vertex of every original vertex (``Decimation.vertex_map``).
        home: home node of every decimated vertex.
        nodes: deformation-graph nodes.
        edge_index: deformation-graph edges.
        node_batch: mesh of each node; None for one mesh.
        sigma: as in :func:`trace_propagation_anchors`.

    Returns:
        Anchors of the original vertices.
    """
    _check_index("vertex_map", vertex_map, full_verts.shape[0], home.shape[0])
    return trace_propagation_anchors(
        full_verts, home.long()[vertex_map.long()], nodes, edge_index, node_batch=node_batch, sigma=sigma
    )
