"""Target lookup refinement (beyond the paper): a second decoder that sees where on the target each node goes.

The paper's decoder knows the target only through its global feature h_t (in Y_t = I^-1(C_s + h_t)), so the
whole target pose must pass through one vector; measured here, a network of the probe's size fits one pair as
well as optimizing the node transforms directly, but 56 pairs only to 0.8x the identity in 3000 steps. This
stage gives every source node a soft look at the target itself. After the paper's (coarse) prediction moves
node g_i to g'_i = g_i + t_i, node i attends to the target nodes j with

    a_ij = softmax_j( -|g'_i - p_j|^2 / tau_x  -  |C_s,i - C_t,j|^2 / tau_c ),

a soft nearest-neighbour lookup in space (it starts as one ICP step) sharpened by the shared canonical shape C
of the EI-AE (which can learn to tell a left leg from a right one), with learned temperatures. It reads the
attended target features sum_j a_ij X_t,j and offset sum_j a_ij p_j - g'_i, and a decoder of the paper's form
(residual EdgeConv block on the source graph, rotation and translation heads starting at the identity)
predicts a correction (dR, dt): R = dR R_0, t = t_0 + dt. The coarse prediction alone stays what the paper's
decoder gives, so applications that decode a global feature without a target (pose transfer, interpolation)
use it as before.

Shapes: source nodes (N_s, ...), target nodes (N_t, ...), batches (N_s,), (N_t,) -> rot (N_s, 3, 3), trans (N_s, 3).
"""

from __future__ import annotations

import math

import torch
from jaxtyping import Float, Int
from torch import Tensor, nn

from ud2e.deform.embedded import NodeTransforms
from ud2e.nn.deformation_decoder import DeformationDecoder

__all__ = ["LookupRefiner", "attend_target"]

# Initial temperatures: space in squared metres ((10 cm)^2, about the node spacing of a 2757-vertex body),
# canonical coordinates (unit variance per channel) so weak that space decides at first.
_TAU_SPACE = 0.01
_TAU_CANONICAL = 100.0


def attend_target(
    logits: Float[Tensor, "Ns Nt"], src_batch: Int[Tensor, " Ns"], tgt_batch: Int[Tensor, " Nt"]
) -> Float[Tensor, "Ns Nt"]:
    """Row softmax of `logits` restricted to the target nodes of each source node's own pair.

    Args:
        logits: (N_s, N_t) attention logits over a packed batch.
        src_batch: (N_s,) pair id of every source node.
        tgt_batch: (N_t,) pair id of every target node.

    Returns:
        (N_s, N_t) weights, rows summing to 1, zero across pairs.
    """
    same = src_batch.unsqueeze(1) == tgt_batch.unsqueeze(0)
    return torch.softmax(logits.masked_fill(~same, float("-inf")), dim=1)


class LookupRefiner(nn.Module):
    """The lookup stage: attention over the target's nodes, then a residual deformation decoder.

    Args:
        local_dim: c, the width of the node features X (and Y).
        channels: width of the decoder's EdgeConvs.
        head_hidden: hidden width of its heads.
    """

    def __init__(self, local_dim: int, channels: int, head_hidden: int) -> None:
        super().__init__()
        self.log_tau_space = nn.Parameter(torch.tensor(math.log(_TAU_SPACE)))
        self.log_tau_canonical = nn.Parameter(torch.tensor(math.log(_TAU_CANONICAL)))
        # Input: X_s, Y_t, attended X_t, attended offset (3).
        self.decoder = DeformationDecoder(3 * local_dim + 3, channels, head_hidden)

    def forward(
        self,
        src_feats: Float[Tensor, "Ns C"],
        synth: Float[Tensor, "Ns C"],
        src_canonical: Float[Tensor, "Ns E"],
        src_positions: Float[Tensor, "Ns 3"],
        src_batch: Int[Tensor, " Ns"],
        src_neighbors: Int[Tensor, "Ns K"],
        coarse: NodeTransforms,
        tgt_feats: Float[Tensor, "Nt C"],
        tgt_canonical: Float[Tensor, "Nt E"],
        tgt_positions: Float[Tensor, "Nt 3"],
        tgt_batch: Int[Tensor, " Nt"],
    ) -> NodeTransforms:
        """Refine the coarse node transforms of each source mesh towards its own target.

        Args:
            src_feats, synth, src_canonical: X_s, Y_t and C_s at the source nodes.
            src_positions: (N_s, 3) source node positions g.
            src_batch: (N_s,) pair id of every source node.
            src_neighbors: (N_s, K) neighbour table of the source deformation graph.
            coarse: the paper decoder's transforms (rot (N_s, 3, 3), trans (N_s, 3)).
            tgt_feats, tgt_canonical, tgt_positions: X_t, C_t and positions p of the target nodes.
            tgt_batch: (N_t,) pair id of every target node.

        Returns:
            The refined transforms, R = dR R_0 and t = t_0 + dt.
        """
        moved = src_positions + coarse.trans  # where each node's own transform takes it
        logits = (-torch.cdist(moved, tgt_positions).square() / self.log_tau_space.exp()
                  - torch.cdist(src_canonical, tgt_canonical).square() / self.log_tau_canonical.exp())
        weights = attend_target(logits, src_batch, tgt_batch)
        looked_feats = weights @ tgt_feats
        offset = weights @ tgt_positions - moved
        embedding = torch.cat([src_feats, synth, looked_feats, offset], dim=1)
        d_rot, d_trans = self.decoder(embedding, src_neighbors, src_batch)
        return NodeTransforms(d_rot @ coarse.rot, coarse.trans + d_trans)
