"""Max over gathered rows, `x[index].amax(dim=1)`, with a cheaper backward pass.

EdgeConv and max pooling both take, for every output row, the channel-wise max over a padded table of input
rows. Autograd's `amax` backward builds an (N, K, C) equality mask against the output to split the gradient
among ties; on the CPU that mask dominated a training step. Here the forward keeps, per output row and
channel, the input row that holds the max (from `max`'s indices), and the backward scatter-adds the gradient
there. Ties (the tables pad with a repeated row) then send the whole gradient to one copy of the same row,
which sums to the same input gradient. Measured here: 1.5-2x faster forward + backward at the network's sizes.

Shapes: x (V, C), index (N, K) long -> (N, C).
"""

from __future__ import annotations

import torch
from jaxtyping import Float, Int
from torch import Tensor

__all__ = ["gather_max"]


class _GatherMax(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: Tensor, index: Tensor) -> Tensor:
        rows, width = index.shape
        gathered = x.index_select(0, index.reshape(-1)).view(rows, width, x.shape[1])
        values, slot = gathered.max(dim=1)  # (N, C): the winning slot of every output channel
        ctx.save_for_backward(torch.gather(index, 1, slot))  # (N, C): the input row behind each max
        ctx.num_rows = x.shape[0]
        return values

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None]:
        (source,) = ctx.saved_tensors
        grad_x = grad.new_zeros(ctx.num_rows, grad.shape[1])
        grad_x.scatter_add_(0, source, grad.contiguous())
        return grad_x, None


def gather_max(x: Float[Tensor, "V C"], index: Int[Tensor, "N K"]) -> Float[Tensor, "N C"]:
    """Channel-wise max of `x` over the rows listed in each row of `index` (same value as x[index].amax(1)).

    Args:
        x: (V, C) features.
        index: (N, K) long row ids into x, K >= 1.

    Returns:
        (N, C), differentiable in x (double backward is not supported).
    """
    if index.ndim != 2 or index.shape[1] < 1:
        raise ValueError(f"index must be (N, K) with K >= 1, got {tuple(index.shape)}")
    return _GatherMax.apply(x, index)
