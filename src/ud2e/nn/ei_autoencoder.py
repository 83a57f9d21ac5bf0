"""Extrinsic-Intrinsic Autoencoder (section 3.2, supplementary A.1).

The intrinsic encoder I maps a source node's local feature and the source's global feature to coordinates in
the shared canonical shape, C = I(X_s + h_s); the extrinsic decoder I^-1 synthesizes, at the source's nodes, the
features the target has there, Y_t = I^-1(C + h_t) (+ is concatenation, h broadcast to the nodes of its mesh).
Two encoder layers (Linear + LayerNorm + ReLU, then a bare bottleneck Linear to e, standardized over the
nodes of each mesh by a `MeshNorm`), three decoder layers (Linear + LayerNorm + ReLU, twice, then a bare
Linear, so that Y_t can take the signed values of X_t). The normalization is per node over channels (`nn.LayerNorm`), not per mesh:
W_h h is the same at every node of a mesh, and per-mesh statistics would subtract it, erasing h (see
ud2e.nn.norm). `batch` only picks each node's global feature.

Shapes: X_s (N_s, c), h (B, d), batch (N_s,) -> C (N_s, e), Y_t (N_s, c).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from jaxtyping import Float, Int
from torch import Tensor, nn

from ud2e.nn.encoders import mlp
from ud2e.nn.norm import MeshNorm

__all__ = ["ExtrinsicIntrinsicAutoencoder", "broadcast_global"]


def broadcast_global(global_feat: Float[Tensor, "B D"], batch: Int[Tensor, " N"]) -> Float[Tensor, "N D"]:
    """Row `batch[i]` of `global_feat` for every node i.

    Args:
        global_feat: (B, d) one feature per mesh.
        batch: (N,) mesh id of every node, in [0, B) (not checked).

    Returns:
        (N, d).
    """
    # No value check here: it would synchronize with an accelerator on every call. `UD2ENet.prepare` builds
    # batches whose ids index their own meshes, and `UD2ENet.decode` checks that the pair counts agree.
    return global_feat[batch]


class ExtrinsicIntrinsicAutoencoder(nn.Module):
    """I and I^-1 of the EI-AE.

    Args:
        local_dim: c, width of the node features X (and of the synthesized Y).
        global_dim: d, width of h.
        canonical_dim: e, dimension of the canonical shape (10; 3 in the ablation).
        intrinsic_hidden: hidden width of I.
        extrinsic_hidden: the two hidden widths of I^-1.
        aligned: C standardized per mesh and a signed Y (default); False builds the layers as first
            implemented (Y_t >= 0 after LayerNorm + ReLU, C unnormalized), for checkpoints of that form.
    """

    def __init__(
        self,
        local_dim: int,
        global_dim: int,
        canonical_dim: int,
        intrinsic_hidden: int,
        extrinsic_hidden: Sequence[int],
        *,
        aligned: bool = True,
    ) -> None:
        super().__init__()
        if len(extrinsic_hidden) != 2:
            raise ValueError(f"extrinsic_hidden must hold two widths, got {tuple(extrinsic_hidden)}")
        self.intrinsic = mlp([local_dim + global_dim, intrinsic_hidden, canonical_dim], last_plain=True,
                             norm="layer")
        self.aligned = aligned
        if not aligned:
            # The layers as first implemented (checkpoints of that form load): Y_t ends in LayerNorm + ReLU.
            self.canonical_norm = None
            self.extrinsic = mlp([canonical_dim + global_dim, *extrinsic_hidden, local_dim], last_plain=False,
                                 norm="layer")
            return
        # C is standardized over the nodes of its mesh, so its e numbers vary across the body at unit scale
        # next to the d numbers of h in I^-1's input (without it, Y_t was the same at every node at
        # initialization: node std 0.004 against 0.78 for X_t).
        self.canonical_norm = MeshNorm(canonical_dim)
        # I^-1 ends in a plain Linear: Y_t must be able to take the signed values of X_t (a final ReLU kept it
        # >= 0 while X_t reaches -14, so the MMD could never match them).
        self.extrinsic = mlp([canonical_dim + global_dim, *extrinsic_hidden, local_dim], last_plain=True,
                             norm="layer")
        with torch.no_grad():
            # Give the e canonical inputs the same share of the first layer's output variance as the d
            # inputs of h (default init gives each input the same weight scale, so C would have e / (e + d)).
            self.extrinsic[0].weight[:, :canonical_dim] *= math.sqrt(global_dim / canonical_dim)

    def encode(
        self, feats: Float[Tensor, "N C"], global_feat: Float[Tensor, "B D"], batch: Int[Tensor, " N"]
    ) -> Float[Tensor, "N E"]:
        """C = I(X + h): canonical coordinates of the nodes.

        Args:
            feats: (N, c) node features of the meshes.
            global_feat: (B, d) their own global features.
            batch: (N,) mesh id of every node.

        Returns:
            (N, e).
        """
        canonical = self.intrinsic(torch.cat([feats, broadcast_global(global_feat, batch)], dim=1), batch)
        return canonical if self.canonical_norm is None else self.canonical_norm(canonical, batch)

    def decode(
        self, canonical: Float[Tensor, "N E"], global_feat: Float[Tensor, "B D"], batch: Int[Tensor, " N"]
    ) -> Float[Tensor, "N C"]:
        """Y = I^-1(C + h): features of the meshes of `global_feat`, synthesized at the nodes of `canonical`.

        Args:
            canonical: (N, e) canonical coordinates of the source nodes.
            global_feat: (B, d) global features of the targets (pair i: source mesh i, target mesh i).
            batch: (N,) source mesh id of every node.

        Returns:
            (N, c).
        """
        return self.extrinsic(torch.cat([canonical, broadcast_global(global_feat, batch)], dim=1), batch)
