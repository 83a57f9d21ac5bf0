"""Per-mesh normalization of node features in a packed batch.

`MeshNorm` normalizes every channel over the nodes of each mesh on its own: mean and biased variance per mesh
and channel, eps 1e-5 as in BatchNorm, then a learned per-channel affine map. With one mesh it computes what
`nn.BatchNorm1d(C, track_running_stats=False)` computes in training mode, and its parameters have the same
names (`weight`, `bias`), so checkpoints of that layer load unchanged.

Why per mesh and without running statistics: a training step on the CPU sees one mesh per side, so each step
normalizes over the nodes of one mesh. Running averages would mix meshes that each step normalized on its own
and make inference differ from training (measured here: C_De 37.6 cm with running averages against 33.5 cm
with batch statistics for the same weights); statistics over a whole packed batch would make one mesh's output
depend on the other meshes in it. Per-mesh statistics give the same function in train and eval mode, for any
batch composition.

Where it is used, and where not: per-mesh statistics remove any offset that is constant over the nodes of a
mesh. A layer that sees a mesh's global feature h concatenated to every node computes W_x x_i + W_h h + b, and
W_h h is such a constant, so a `MeshNorm` after it would erase h exactly (the EI-AE's Y_t = I^-1(C + h_t) and
the deformation decoder would be blind to the target). Likewise the mesh encoder's output carries a per-mesh
constant (the mesh's position), which a `MeshNorm` in the global encoder would remove from h. So `MeshNorm`
("mesh") is used only in the mesh encoder E_g. The global encoder E_p and every layer that sees a concatenated
global feature, or is downstream of one (both EI-AE MLPs, the deformation decoder's EdgeConvs and heads), use
`nn.LayerNorm` ("layer"): over the channels of each node, batch-independent, the same in train and eval mode,
and it keeps a node-constant offset unless that offset is constant across channels. Both have parameters
`weight` and `bias` of shape (C,), so the state_dict keys and shapes do not depend on the choice.

Shapes: feats (N, C), batch (N,) -> (N, C).
"""

from __future__ import annotations

from typing import Literal, get_args

import torch
from jaxtyping import Float, Int
from torch import Tensor, nn

__all__ = ["MeshNorm", "Norm", "apply_norm", "make_norm"]

Norm = Literal["mesh", "layer"]
"""Normalization choice of the builders: "mesh" = `MeshNorm` (per mesh, over nodes), "layer" = `nn.LayerNorm`
(per node, over channels)."""


def make_norm(kind: Norm, channels: int) -> MeshNorm | nn.LayerNorm:
    """The normalization layer named by `kind`.

    Args:
        kind: "mesh" (`MeshNorm`) or "layer" (`nn.LayerNorm(channels)`, eps 1e-5).
        channels: C, the number of channels.

    Returns:
        The layer, with parameters `weight` and `bias` of shape (C,) in both cases.
    """
    if kind == "mesh":
        return MeshNorm(channels)
    if kind == "layer":
        return nn.LayerNorm(channels)
    raise ValueError(f"norm must be one of {get_args(Norm)}, got {kind!r}")


def apply_norm(
    layer: nn.Module, feats: Float[Tensor, "N C"], batch: Int[Tensor, " N"] | None
) -> Float[Tensor, "N O"]:
    """Run a layer, handing the batch vector only to a `MeshNorm` (the one layer that reads it).

    Args:
        layer: any module mapping (N, C) features to (N, O).
        feats: (N, C) node features.
        batch: (N,) mesh id of every node; None means one mesh.

    Returns:
        The layer's output.
    """
    return layer(feats, batch) if isinstance(layer, MeshNorm) else layer(feats)


class MeshNorm(nn.Module):
    """Normalize each channel over the nodes of each mesh, then scale by `weight` and shift by `bias`.

    out[i] = (x[i] - mean_b) / sqrt(var_b + eps) * weight + bias, b = batch[i], with the mean and biased
    variance of mesh b's nodes. A mesh of one node gets `bias`. Identical in train and eval mode; no buffers.

    Args:
        channels: C, the number of channels.
        eps: added to the variance (BatchNorm's default).
    """

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        if channels < 1:
            raise ValueError(f"channels must be positive, got {channels}")
        if eps <= 0:
            raise ValueError(f"eps must be positive, got {eps}")
        self.channels = channels
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """weight 1, bias 0: the plain normalization."""
        self.weight.fill_(1.0)
        self.bias.zero_()

    def forward(self, feats: Float[Tensor, "N C"], batch: Int[Tensor, " N"] | None = None) -> Float[Tensor, "N C"]:
        """Args:
            feats: (N, C) node features of a packed batch of meshes.
            batch: (N,) long mesh id of every node, consecutive from 0 (every mesh has a node); None means
                one mesh.

        Returns:
            (N, C) normalized features.
        """
        if feats.ndim != 2 or feats.shape[1] != self.channels:
            raise ValueError(f"feats must be (N, {self.channels}), got {tuple(feats.shape)}")
        if feats.shape[0] == 0:
            raise ValueError("feats must hold at least one node, got 0")
        if batch is None:
            mean = feats.mean(dim=0, keepdim=True)
            centered = feats - mean
            var = centered.square().mean(dim=0, keepdim=True)
        else:
            if batch.shape != (feats.shape[0],):
                raise ValueError(f"batch must be ({feats.shape[0]},), got {tuple(batch.shape)}")
            # N rows bound the number of meshes (each has a node) without reading batch on the host, which
            # would synchronize with an accelerator; rows past the last mesh stay empty and are never read.
            rows = feats.shape[0]
            count = feats.new_zeros(rows).index_add(0, batch, feats.new_ones(rows)).clamp(min=1.0)[:, None]
            mean = feats.new_zeros(rows, self.channels).index_add(0, batch, feats) / count
            centered = feats - mean[batch]
            var = (feats.new_zeros(rows, self.channels).index_add(0, batch, centered.square()) / count)[batch]
        return centered * torch.rsqrt(var + self.eps) * self.weight + self.bias

    def extra_repr(self) -> str:
        return f"{self.channels}, eps={self.eps}"
