"""One-sided Chamfer distance between oriented point sets: each point pulls the nearest point that faces its way.

Beyond the paper, for fitting a deformation to one view of a body (`ud2e.match.refine`). The plain one-sided
Chamfer lets a target point pull whatever deformed source point lies nearest, and while the fit is still rough
that is often the wrong side of a limb or the back of the torso (a view of the front lies near both). Here each
point of x pulls the nearest of its CANDIDATES nearest points of y whose unit normal agrees with its own
(cosine above `min_cosine`); a point of x with none pulls its nearest point of y. The points are found without
gradient (a scipy k-d tree on the CPU, chunked `torch.cdist` elsewhere), and only the matched pairs enter the
differentiable part, as in `ud2e.losses.chamfer`.

Shapes: x (P, 3), x_normals (P, 3), y (Q, 3), y_normals (Q, 3) -> scalar.
"""

from __future__ import annotations

import numpy as np
import torch
from jaxtyping import Float
from scipy.spatial import cKDTree
from torch import Tensor

from ud2e.losses._batch import check_points, check_same_dtype

__all__ = ["CANDIDATES", "oriented_chamfer_distance", "oriented_nearest_indices"]

CANDIDATES = 16  # nearest points of y among which a point of x looks for one that faces its way
_ROWS = 2048  # rows of x per chunk of the distance matrix (off the CPU)


@torch.no_grad()
def oriented_nearest_indices(
    x: Float[Tensor, "P 3"], x_normals: Float[Tensor, "P 3"], y: Float[Tensor, "Q 3"],
    y_normals: Float[Tensor, "Q 3"], *, min_cosine: float = 0.3, candidates: int = CANDIDATES,
) -> Tensor:
    """(P,) int64: for each point of x, the nearest of its `candidates` nearest points of y whose normal has a
    cosine above `min_cosine` with its own (normals of unit length), or its nearest point of y where none has."""
    k = min(candidates, y.shape[0])
    if x.device.type == "cpu":
        _, near = cKDTree(y.numpy()).query(x.numpy(), k=k)
        near = torch.as_tensor(np.asarray(near, dtype=np.int64).reshape(len(x), k))
    else:
        near = torch.cat([torch.cdist(x[i:i + _ROWS], y).topk(k, dim=1, largest=False).indices
                          for i in range(0, x.shape[0], _ROWS)])
    agree = (x_normals[:, None, :] * y_normals[near]).sum(dim=2) > min_cosine  # (P, k), nearest first
    first = torch.where(agree.any(dim=1), agree.to(torch.int8).argmax(dim=1), 0)
    return near.gather(1, first[:, None])[:, 0]


def oriented_chamfer_distance(
    x: Float[Tensor, "P 3"], x_normals: Float[Tensor, "P 3"], y: Float[Tensor, "Q 3"],
    y_normals: Float[Tensor, "Q 3"], *, min_cosine: float = 0.3,
) -> Float[Tensor, ""]:
    """Mean over x of the squared distance to its oriented nearest point of y (`oriented_nearest_indices`).

    Args:
        x: (P, 3) points that pull (the view of a target).
        x_normals: (P, 3) their unit normals.
        y: (Q, 3) points that are pulled (the deformed source).
        y_normals: (Q, 3) their unit normals.
        min_cosine: the least cosine between two normals that makes a pair (in [-1, 1)).

    Returns:
        Scalar tensor, differentiable in x and y (not in the normals: they only choose the pairs).
    """
    for name, points, rows in (("x", x, "P"), ("x_normals", x_normals, "P"), ("y", y, "Q"), ("y_normals", y_normals, "Q")):
        check_points(points, name, rows)
    check_same_dtype(x, y, "x", "y")
    if x_normals.shape != x.shape or y_normals.shape != y.shape:
        raise ValueError(f"normals must match their points: x {tuple(x.shape)} / {tuple(x_normals.shape)}, "
                         f"y {tuple(y.shape)} / {tuple(y_normals.shape)}")
    if not -1.0 <= min_cosine < 1.0:
        raise ValueError(f"min_cosine must lie in [-1, 1), got {min_cosine}")
    index = oriented_nearest_indices(x.detach(), x_normals.detach().to(x.dtype), y.detach(),
                                     y_normals.detach().to(x.dtype), min_cosine=min_cosine)
    return (x - y[index]).square().sum(dim=1).mean()
