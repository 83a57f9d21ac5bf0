"""Embedded deformation (Sumner et al. 2007; eq. 1 of the paper).

    v' = sum_k w_k (R_k (v - g_k) + g_k + t_k)

Each node's transform is the affine map ``A_k = [R_k | g_k + t_k - R_k g_k]`` (3 x 4), and eq. 1 is
``v' = (sum_k w_k A_k) [v; 1]``: the per-node maps are blended into one affine map per vertex with the (V, K)
weights, then applied once. The blend is ``torch.nn.functional.embedding_bag`` (mode "sum" with per-sample
weights), which never materializes a (V, K, 12) gather; it measured faster than a sparse (V x N) CSR product
and than a gather (benchmarks/geometry.py). Its built-in backward sorts all V*K indices, so the gradient of the
node maps is computed by a custom backward instead: one ``index_add`` of (V, 12) rows per anchor slot (3-6x
faster, and itself differentiable). Cost and memory are linear in V.

Shapes: verts (V, 3), nodes (N, 3), rot (N, 3, 3), trans (N, 3), Anchors (V, K) -> (V, 3).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor

from ud2e.deform.assignment import Anchors

__all__ = ["NodeTransforms", "apply_embedded_deformation", "identity_transforms", "node_affine_maps"]


class NodeTransforms(NamedTuple):
    """Per-node rigid transforms of a deformation graph.

    Attributes:
        rot: ``(N, 3, 3)`` rotations ``R_k``.
        trans: ``(N, 3)`` translations ``t_k``.
    """

    rot: Float[Tensor, "N 3 3"]
    trans: Float[Tensor, "N 3"]


def identity_transforms(
    num_nodes: int, *, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
) -> NodeTransforms:
    """Transforms that leave every vertex where it is (``R = I``, ``t = 0``).

    Args:
        num_nodes: number of graph nodes ``N``.
        dtype: floating dtype of the result.
        device: device of the result.

    Returns:
        :class:`NodeTransforms` of identities.
    """
    if num_nodes < 0:
        raise ValueError(f"num_nodes must be >= 0, got {num_nodes}")
    rot = torch.eye(3, dtype=dtype, device=device).expand(num_nodes, 3, 3).clone()
    return NodeTransforms(rot, torch.zeros(num_nodes, 3, dtype=dtype, device=device))


def _check_inputs(verts: Tensor, nodes: Tensor, rot: Tensor, trans: Tensor, anchors: Anchors) -> None:
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise ValueError(f"verts must be (V, 3), got {tuple(verts.shape)}")
    if nodes.ndim != 2 or nodes.shape[1] != 3:
        raise ValueError(f"nodes must be (N, 3), got {tuple(nodes.shape)}")
    num_nodes = nodes.shape[0]
    if rot.shape != (num_nodes, 3, 3):
        raise ValueError(f"rot must be (N={num_nodes}, 3, 3), got {tuple(rot.shape)}")
    if trans.shape != (num_nodes, 3):
        raise ValueError(f"trans must be (N={num_nodes}, 3), got {tuple(trans.shape)}")
    index, weight = anchors
    if index.ndim != 2 or index.shape[0] != verts.shape[0] or weight.shape != index.shape:
        raise ValueError(
            f"anchors must be (V={verts.shape[0]}, K), got index {tuple(index.shape)} and weight {tuple(weight.shape)}"
        )
    if index.numel():
        low, high = (int(x) for x in torch.aminmax(index))
        if low < 0 or high >= num_nodes:
            raise ValueError(f"anchor indices must lie in [0, {num_nodes}), got [{low}, {high}]")


class _BlendAffine(torch.autograd.Function):
    """``out[v] = sum_k weight[v, k] * affine[index[v, k]]`` with constant index and weight."""

    @staticmethod
    def forward(ctx, affine: Tensor, index: Tensor, weight: Tensor) -> Tensor:
        ctx.save_for_backward(index, weight)
        ctx.num_nodes = affine.shape[0]
        return F.embedding_bag(index, affine, per_sample_weights=weight, mode="sum")

    @staticmethod
    def backward(ctx, grad_out: Tensor) -> tuple[Tensor, None, None]:
        index, weight = ctx.saved_tensors
        grad_affine = grad_out.new_zeros(ctx.num_nodes, grad_out.shape[1])
        for k in range(index.shape[1]):
            grad_affine = grad_affine.index_add(0, index[:, k], grad_out * weight[:, k, None])
        return grad_affine, None, None


def node_affine_maps(
    nodes: Float[Tensor, "N 3"], rot: Float[Tensor, "N 3 3"], trans: Float[Tensor, "N 3"]
) -> Float[Tensor, "N 3 4"]:
    """Affine map of every node: ``x -> R_k (x - g_k) + g_k + t_k`` as ``[R_k | g_k + t_k - R_k g_k]``.

    Args:
        nodes: node positions ``g_k``.
        rot: rotations ``R_k``.
        trans: translations ``t_k``.

    Returns:
        ``(N, 3, 4)`` maps acting on homogeneous points ``[x; 1]``.
    """
    offset = nodes + trans - (rot @ nodes[:, :, None])[:, :, 0]
    return torch.cat([rot, offset[:, :, None]], dim=2)


def apply_embedded_deformation(
    verts: Float[Tensor, "V 3"],
    nodes: Float[Tensor, "N 3"],
    rot: Float[Tensor, "N 3 3"],
    trans: Float[Tensor, "N 3"],
    anchors: Anchors,
) -> Float[Tensor, "V 3"]:
    """Deform vertices by eq. 1 with the node transforms and the anchors' skinning weights.

    Differentiable with respect to ``verts``, ``nodes``, ``rot`` and ``trans`` (the weights are constants).
    Packed batches work unchanged: anchors index into the packed nodes.

    Args:
        verts: rest positions of the vertices.
        nodes: rest positions ``g_k`` of the graph nodes.
        rot: node rotations ``R_k``.
        trans: node translations ``t_k``.
        anchors: control nodes and weights of every vertex (rows summing to 1).

    Returns:
        Deformed vertices ``v'``, in the dtype of ``verts``.
    """
    _check_inputs(verts, nodes, rot, trans, anchors)
    dtype = verts.dtype
    affine = node_affine_maps(nodes.to(dtype), rot.to(dtype), trans.to(dtype)).reshape(-1, 12)
    if verts.shape[0] == 0:
        return verts.clone()
    index, weight = anchors.index.long(), anchors.weight.to(dtype)
    if weight.requires_grad:  # weights are normally constants; keep their gradient if someone learns them
        blended = F.embedding_bag(index, affine, per_sample_weights=weight, mode="sum")
    else:
        blended = _BlendAffine.apply(affine, index, weight)
    blended = blended.view(-1, 3, 4)  # (V, 3, 4): per-vertex affine map
    linear, offset = blended[:, :, :3], blended[:, :, 3]
    return torch.baddbmm(offset[:, :, None], linear, verts[:, :, None])[:, :, 0]
