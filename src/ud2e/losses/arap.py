"""As-rigid-as-possible loss L_ARAP on the deformation graph (eq. 2).

For every directed graph edge (i, j) the residual is

    r_ij = R_i (g_j - g_i) + g_i + t_i - (g_j + t_j),

the disagreement between where node i's transform sends node j and where node j's own transform puts it. The
loss is the mean over edges of |r_ij| (the paper's L2 norm), per mesh, then the mean over meshes.

Shapes: nodes (N, 3), rot (N, 3, 3), trans (N, 3), edge_index (2, E), batch (N,) -> scalar.
"""

from __future__ import annotations

import math

import torch
from jaxtyping import Float, Int
from torch import Tensor

from ud2e.losses._batch import (
    check_edge_index,
    check_points,
    check_same_dtype,
    mean_per_mesh,
    resolve_batch,
)


def arap_residuals(
    nodes: Float[Tensor, "N 3"],
    rot: Float[Tensor, "N 3 3"],
    trans: Float[Tensor, "N 3"],
    edge_index: Int[Tensor, "2 E"],
) -> Float[Tensor, "E 3"]:
    """r_ij = R_i (g_j - g_i) + g_i + t_i - (g_j + t_j) for every edge (i, j) = edge_index[:, e].

    Inputs are not validated here (see `arap_loss`).
    """
    i, j = edge_index[0].long(), edge_index[1].long()
    offset = nodes[j] - nodes[i]
    carried = torch.einsum("eab,eb->ea", rot[i], offset)
    return carried - offset + trans[i] - trans[j]


def arap_loss(
    nodes: Float[Tensor, "N 3"],
    rot: Float[Tensor, "N 3 3"],
    trans: Float[Tensor, "N 3"],
    edge_index: Int[Tensor, "2 E"],
    batch: Int[Tensor, " N"] | None = None,
    *,
    squared: bool = False,
    eps: float = 1e-12,
) -> Float[Tensor, ""]:
    """Eq. 2: mean over directed graph edges of |r_ij|, per mesh, then the mean over meshes.

    |r| is computed as sqrt(|r|^2 + eps) - sqrt(eps) (evaluated as |r|^2 / (sqrt(|r|^2 + eps) + sqrt(eps)),
    which has no cancellation): it differs from |r| by less than sqrt(eps) = 1e-6, is exactly 0 at r = 0 (so
    a rigid motion of the whole graph gives exactly 0) and its gradient is finite everywhere, 0 at r = 0.
    The edge list holds both directions of each graph edge; (i, j) and (j, i) are different residuals.

    Args:
        nodes: (N, 3) rest positions g of the deformation-graph nodes (packed graphs).
        rot: (N, 3, 3) node rotations R.
        trans: (N, 3) node translations t (eq. 1: g_i + t_i is where node i goes).
        edge_index: (2, E) graph edges, offset into the packed nodes.
        batch: (N,) sorted graph id of every node; None for one graph.
        squared: use |r_ij|^2 instead of |r_ij| (smooth, weighs large residuals more).
        eps: smoothing of the norm (ignored when squared).

    Returns:
        Scalar tensor, differentiable in all of nodes, rot and trans.
    """
    check_points(nodes, "nodes", "N")
    num_nodes = nodes.shape[0]
    if rot.shape != (num_nodes, 3, 3):
        raise ValueError(f"rot must be ({num_nodes}, 3, 3), got {tuple(rot.shape)}")
    if trans.shape != (num_nodes, 3):
        raise ValueError(f"trans must be ({num_nodes}, 3), got {tuple(trans.shape)}")
    check_same_dtype(nodes, rot, "nodes", "rot")
    check_same_dtype(nodes, trans, "nodes", "trans")
    if not (math.isfinite(eps) and eps > 0):
        raise ValueError(f"eps must be a positive finite number, got {eps}")
    batch, num_meshes = resolve_batch(batch, num_nodes, nodes.device, "batch")
    check_edge_index(edge_index, num_nodes, batch)
    residual_sq = arap_residuals(nodes, rot, trans, edge_index).square().sum(dim=1)
    if squared:
        per_edge = residual_sq
    else:
        per_edge = residual_sq / (torch.sqrt(residual_sq + eps) + math.sqrt(eps))
    return mean_per_mesh(per_edge, batch[edge_index[0].long()], num_meshes, "graph edges")
