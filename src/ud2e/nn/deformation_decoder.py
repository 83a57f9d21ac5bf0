"""Deformation decoder D_d (section 4.2): node embeddings -> a rotation and a translation per node.

One graph level like the encoder's (two EdgeConvs with a residual connection) on the source deformation graph,
so that neighbouring nodes get similar transforms, then two MLP heads ending with Linear layers: a 6-D rotation
(the first two rows of R, Zhou et al.) and a translation. The last Linear of each head starts at weight 0, with
bias (1, 0, 0, 0, 1, 0) for the rotation and 0 for the translation, so the first prediction is the identity.
Every normalization is an `nn.LayerNorm` over the channels of each node: the embedding carries the target's
global feature (h_t itself for GE, Y_t computed from it for the full model), and per-mesh statistics would
remove its node-constant part (see ud2e.nn.norm).

Shapes: embedding (N, C_in), neighbors (N, K), batch (N,) -> rot (N, 3, 3), trans (N, 3).
"""

from __future__ import annotations

import torch
from jaxtyping import Float, Int
from torch import Tensor, nn

from ud2e.deform.rotation import IDENTITY_6D, rotation_6d_to_matrix
from ud2e.nn.encoders import ResidualEdgeBlock, mlp

__all__ = ["DeformationDecoder"]


class DeformationDecoder(nn.Module):
    """D_d: residual EdgeConv block on the deformation graph, then rotation and translation heads.

    Args:
        in_channels: width of the deformation embedding ([X_s, Y_t]: 2c; GE [X_s, h_t]: c + d).
        channels: width of the two EdgeConvs.
        head_hidden: hidden width of each head (Linear + LayerNorm + ReLU, then the last Linear).
    """

    def __init__(self, in_channels: int, channels: int, head_hidden: int) -> None:
        super().__init__()
        self.block = ResidualEdgeBlock(in_channels, channels, norm="layer")
        self.rotation_head = mlp([channels, head_hidden, 6], last_plain=True, norm="layer")
        self.translation_head = mlp([channels, head_hidden, 3], last_plain=True, norm="layer")
        self.reset_heads()

    @torch.no_grad()
    def reset_heads(self) -> None:
        """Make the prediction the identity transform, whatever the input (weights 0, identity biases)."""
        rot_out, trans_out = self.rotation_head[-1], self.translation_head[-1]
        rot_out.weight.zero_()
        rot_out.bias.copy_(torch.tensor(IDENTITY_6D))
        trans_out.weight.zero_()
        trans_out.bias.zero_()

    def forward(
        self, embedding: Float[Tensor, "N C"], neighbors: Int[Tensor, "N K"], batch: Int[Tensor, " N"] | None = None
    ) -> tuple[Float[Tensor, "N 3 3"], Float[Tensor, "N 3"]]:
        """Args:
            embedding: (N, in_channels) deformation embedding of the source nodes.
            neighbors: (N, K) neighbour table of the source deformation graph.
            batch: (N,) source mesh id of every node (unused by LayerNorm; kept so a "mesh" norm could read it).

        Returns:
            rot (N, 3, 3) rotation matrices and trans (N, 3) translations, in input-coordinate units.
        """
        hidden = self.block(embedding, neighbors, batch)
        rot = rotation_6d_to_matrix(self.rotation_head(hidden, batch))
        return rot, self.translation_head(hidden, batch)
