"""Siamese mesh encoder E_g and PointNet-like global encoder E_p (section 3.2, 4.2).

E_g runs, on each level of a mesh hierarchy, a residual block of two EdgeConvs, and max-pools to the next
level between levels, so its output lives on the coarsest level, the deformation graph. E_p is a shared MLP on
those node features followed by a max over the nodes of each mesh. E_g normalizes with `MeshNorm` over the
nodes of each mesh of its level. E_p uses `nn.LayerNorm` (per node, over channels): E_g's output carries a
per-mesh constant (the mesh's position, passed on by the residual projections) that a `MeshNorm` in E_p would
subtract, making h blind to where the mesh is (measured: translating a target changed h by 4e-6). Neither
depends on the other meshes of a packed batch. The builders `mlp` and `ResidualEdgeBlock` take a `norm` choice
(see ud2e.nn.norm).

Shapes: feats (V_0, C_in), batches[l] (V_l,) -> X (N, channels[-1]); X (N, c), batch (N,) -> h (B, d).
"""

from __future__ import annotations

from collections.abc import Sequence

from jaxtyping import Float, Int
from torch import Tensor, nn

from ud2e.nn.edge_conv import EdgeConv
from ud2e.nn.norm import Norm, apply_norm, make_norm
from ud2e.nn.pooling import max_pool

__all__ = ["MLP", "GlobalEncoder", "MeshEncoder", "ResidualEdgeBlock", "mlp"]


class MLP(nn.ModuleList):
    """Layers applied in order, like `nn.Sequential`, with the batch vector handed to every `MeshNorm`.

    A `ModuleList` so that the layers keep the index names of the `nn.Sequential` it replaces (`0.weight`,
    `1.weight`, ...): checkpoints of that form load unchanged, and `mlp[-1]` is still the last layer.
    """

    def forward(self, feats: Float[Tensor, "N C"], batch: Int[Tensor, " N"] | None = None) -> Float[Tensor, "N O"]:
        """Args:
            feats: (N, C) node features.
            batch: (N,) mesh id of every node; None means one mesh.

        Returns:
            (N, O) features.
        """
        for layer in self:
            feats = apply_norm(layer, feats, batch)
        return feats


def mlp(widths: Sequence[int], *, last_plain: bool, norm: Norm = "mesh") -> MLP:
    """Per-node MLP: Linear + normalization + ReLU per layer.

    Args:
        widths: input width then each layer's output width (at least two numbers).
        last_plain: end with a bare Linear layer (no normalization, no ReLU).
        norm: "mesh" (`MeshNorm`, over the nodes of each mesh) or "layer" (`nn.LayerNorm`, over the channels of
            each node; for layers that see a concatenated global feature).

    Returns:
        The layers as an `MLP` acting on (N, widths[0]) and the nodes' batch vector.
    """
    if len(widths) < 2 or min(widths) < 1:
        raise ValueError(f"mlp widths must be at least two positive numbers, got {tuple(widths)}")
    layers: list[nn.Module] = []
    for i, (w_in, w_out) in enumerate(zip(widths[:-1], widths[1:])):
        layers.append(nn.Linear(w_in, w_out))
        if not (last_plain and i == len(widths) - 2):
            layers += [make_norm(norm, w_out), nn.ReLU()]
    return MLP(layers)


class ResidualEdgeBlock(nn.Module):
    """x -> conv2(conv1(x)) + proj(x), proj a bias-free Linear where the widths differ.

    Args:
        in_channels: input width.
        out_channels: output width of both EdgeConvs.
        norm: normalization after each EdgeConv's max: "mesh", "layer" or None (see `EdgeConv`).
    """

    def __init__(self, in_channels: int, out_channels: int, *, norm: Norm | None = "mesh") -> None:
        super().__init__()
        self.conv1 = EdgeConv(in_channels, out_channels, norm=norm)
        self.conv2 = EdgeConv(out_channels, out_channels, norm=norm)
        self.proj = nn.Identity() if in_channels == out_channels else nn.Linear(in_channels, out_channels, bias=False)

    def forward(
        self, feats: Float[Tensor, "N C"], neighbors: Int[Tensor, "N K"], batch: Int[Tensor, " N"] | None = None
    ) -> Float[Tensor, "N O"]:
        """Args:
            feats: (N, in_channels).
            neighbors: (N, K) neighbour table of the level.
            batch: (N,) mesh id of every node; None means one mesh.

        Returns:
            (N, out_channels).
        """
        return self.conv2(self.conv1(feats, neighbors, batch), neighbors, batch) + self.proj(feats)


class MeshEncoder(nn.Module):
    """E_g: one residual EdgeConv block per hierarchy level, max pooling between levels.

    Args:
        in_channels: per-vertex input features (3 for xyz).
        channels: width of each level, finest first; len(channels) levels, len(channels) - 1 poolings.
    """

    def __init__(self, in_channels: int, channels: Sequence[int]) -> None:
        super().__init__()
        if len(channels) < 1:
            raise ValueError(f"channels must name at least one level, got {tuple(channels)}")
        widths = [in_channels, *channels]
        self.blocks = nn.ModuleList(ResidualEdgeBlock(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.in_channels = in_channels
        self.out_channels = channels[-1]

    def forward(
        self,
        feats: Float[Tensor, "V C"],
        neighbors: Sequence[Tensor],
        members: Sequence[Tensor],
        batches: Sequence[Tensor] | None = None,
    ) -> Float[Tensor, "N O"]:
        """Args:
            feats: (V_0, in_channels) features of the finest level.
            neighbors: L tables, `neighbors[l]` (V_l, K_l).
            members: L - 1 tables, `members[l]` (V_{l+1}, P_l) of level-l vertices per level-(l+1) vertex.
            batches: L vectors, `batches[l]` (V_l,) mesh id of every level-l vertex; None means one mesh.

        Returns:
            (V_{L-1}, channels[-1]) features of the coarsest level (the deformation graph nodes).
        """
        if len(neighbors) != len(self.blocks) or len(members) != len(self.blocks) - 1:
            raise ValueError(
                f"encoder has {len(self.blocks)} levels; got {len(neighbors)} neighbour tables "
                f"and {len(members)} member tables"
            )
        if batches is not None and len(batches) != len(self.blocks):
            raise ValueError(f"encoder has {len(self.blocks)} levels; got {len(batches)} batch vectors")
        x = feats
        for level, block in enumerate(self.blocks):
            if level > 0:
                x = max_pool(x, members[level - 1])
            x = block(x, neighbors[level], None if batches is None else batches[level])
        return x


class GlobalEncoder(nn.Module):
    """E_p: shared MLP on the node features, then a max over the nodes of each mesh.

    Args:
        in_channels: c, the width of X.
        hidden: widths of the hidden layers (may be empty: one layer c -> d).
        global_dim: d, the width of h.
        norm: the MLP's normalization; "layer" keeps per-mesh constants of X (such as its position) in h.
    """

    def __init__(self, in_channels: int, hidden: Sequence[int], global_dim: int, *, norm: Norm = "layer") -> None:
        super().__init__()
        self.mlp = mlp([in_channels, *hidden, global_dim], last_plain=False, norm=norm)
        self.global_dim = global_dim

    def forward(
        self, feats: Float[Tensor, "N C"], graph_members: Int[Tensor, "B P"], batch: Int[Tensor, " N"] | None = None
    ) -> Float[Tensor, "B D"]:
        """Args:
            feats: (N, c) node features of a packed batch.
            graph_members: (B, P) node ids of each mesh (`member_table(batch)`).
            batch: (N,) mesh id of every node, for a "mesh" normalization; None means one mesh.

        Returns:
            (B, d) global features.
        """
        return max_pool(self.mlp(feats, batch), graph_members)
