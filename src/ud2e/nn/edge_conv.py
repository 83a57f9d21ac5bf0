"""Factorized EdgeConv on a dense, padded neighbour table.

For a one-layer edge MLP the DGCNN message W [x_i, x_j - x_i] + b splits into (W_a - W_b) x_i + W_b x_j + b,
and a non-decreasing activation commutes with max. So

    out_i = act(norm(A x_i + max_{j in N(i) or j = i} B x_j + b))

runs the two linear maps once per node and only a gather + max per edge. The neighbour table is padded with
the node itself, so the max also sees the node (like DGCNN's kNN, which contains the point), and padded slots
never change the result. Normalization is applied after the max: `MeshNorm` (over the nodes of each mesh, in
the mesh encoder) or `nn.LayerNorm` (over the channels of each node, in the deformation decoder, which sees the
target's global feature; see ud2e.nn.norm).

Shapes: edge_index (2, E) -> neighbors (N, K) with K = 1 + max degree; feats (N, C_in), batch (N,) -> (N, C_out).
"""

from __future__ import annotations

import torch
from jaxtyping import Float, Int
from torch import Tensor, nn

from ud2e.nn.gather_max import gather_max
from ud2e.nn.norm import Norm, apply_norm, make_norm

__all__ = ["EdgeConv", "neighbor_table"]

# The slope DGCNN uses; any non-decreasing activation keeps the factorization exact.
NEGATIVE_SLOPE = 0.2


@torch.no_grad()
def neighbor_table(edge_index: Int[Tensor, "2 E"], num_nodes: int) -> Int[Tensor, "N K"]:
    """Dense neighbour table of a graph, padded with the node itself.

    Row i holds i in column 0, then the nodes j of every edge (i, j) (edge_index[0] == i), then i again as
    padding up to K = 1 + max degree. A constant of the graph: build it once, outside `forward`.

    Args:
        edge_index: (2, E) long edges; both directions must be present for an undirected graph.
        num_nodes: N, the number of nodes (isolated nodes get a row of themselves only).

    Returns:
        (N, K) long table of node ids, K >= 1.
    """
    if edge_index.ndim != 2 or edge_index.shape[0] != 2:
        raise ValueError(f"edge_index must be (2, E), got {tuple(edge_index.shape)}")
    if edge_index.dtype != torch.long:
        raise ValueError(f"edge_index must be int64, got {edge_index.dtype}")
    if num_nodes < 1:
        raise ValueError(f"num_nodes must be at least 1, got {num_nodes}")
    device = edge_index.device
    if edge_index.numel() and (edge_index.min() < 0 or edge_index.max() >= num_nodes):
        raise ValueError(
            f"edge_index holds ids in [{int(edge_index.min())}, {int(edge_index.max())}], "
            f"outside [0, {num_nodes}) for num_nodes={num_nodes}"
        )
    row, col = edge_index[0], edge_index[1]
    degree = torch.bincount(row, minlength=num_nodes)
    width = 1 + (int(degree.max()) if row.numel() else 0)
    table = torch.arange(num_nodes, device=device).unsqueeze(1).repeat(1, width)
    if row.numel():
        order = torch.argsort(row, stable=True)
        row, col = row[order], col[order]
        start = torch.cumsum(degree, 0) - degree  # first edge of each row in the sorted list
        slot = torch.arange(row.numel(), device=device) - start[row]
        table[row, slot + 1] = col
    return table


class EdgeConv(nn.Module):
    """EdgeConv with a one-layer edge MLP, max aggregation, computed in factorized form.

    Same parameters (2 C_in C_out + C_out) and same output as the per-edge form
    max_j act(W [x_i, x_j - x_i] + b) when `norm=None`.

    Args:
        in_channels: C_in.
        out_channels: C_out.
        norm: normalization after the max: "mesh" (`MeshNorm`, per mesh over nodes), "layer" (`nn.LayerNorm`,
            per node over channels) or None.
        act: apply LeakyReLU(0.2) at the end (False gives a purely linear message and max).
    """

    def __init__(
        self, in_channels: int, out_channels: int, *, norm: Norm | None = "mesh", act: bool = True
    ) -> None:
        super().__init__()
        if in_channels < 1 or out_channels < 1:
            raise ValueError(f"channels must be positive, got in={in_channels}, out={out_channels}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        # center = W_a - W_b acting on x_i (carries the bias b); neighbor = W_b acting on x_j.
        self.center = nn.Linear(in_channels, out_channels, bias=True)
        self.neighbor = nn.Linear(in_channels, out_channels, bias=False)
        self.norm: nn.Module | None = None if norm is None else make_norm(norm, out_channels)
        self.act = act

    @torch.no_grad()
    def load_edge_mlp(self, weight: Float[Tensor, "O I2"], bias: Float[Tensor, " O"]) -> None:
        """Set the parameters from an explicit edge MLP W [x_i, x_j - x_i] + b.

        Args:
            weight: (C_out, 2 C_in), W = [W_a, W_b].
            bias: (C_out,).
        """
        if weight.shape != (self.out_channels, 2 * self.in_channels):
            raise ValueError(
                f"weight must be ({self.out_channels}, {2 * self.in_channels}), got {tuple(weight.shape)}"
            )
        if bias.shape != (self.out_channels,):
            raise ValueError(f"bias must be ({self.out_channels},), got {tuple(bias.shape)}")
        w_a, w_b = weight[:, : self.in_channels], weight[:, self.in_channels :]
        self.center.weight.copy_(w_a - w_b)
        self.center.bias.copy_(bias)
        self.neighbor.weight.copy_(w_b)

    def forward(
        self, feats: Float[Tensor, "N C"], neighbors: Int[Tensor, "N K"], batch: Int[Tensor, " N"] | None = None
    ) -> Float[Tensor, "N O"]:
        """Args:
            feats: (N, C_in) node features.
            neighbors: (N, K) table from `neighbor_table` (row i contains i).
            batch: (N,) mesh id of every node, for a `MeshNorm`; None means one mesh.

        Returns:
            (N, C_out) features.
        """
        if feats.shape[-1] != self.in_channels:
            raise ValueError(f"feats must have {self.in_channels} channels, got {tuple(feats.shape)}")
        if neighbors.shape[0] != feats.shape[0]:
            raise ValueError(
                f"neighbors has {neighbors.shape[0]} rows but feats has {feats.shape[0]} nodes"
            )
        messages = gather_max(self.neighbor(feats), neighbors)
        out = self.center(feats) + messages
        if self.norm is not None:
            out = apply_norm(self.norm, out, batch)
        return nn.functional.leaky_relu(out, NEGATIVE_SLOPE) if self.act else out

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}, act={self.act}"
