"""Nearest neighbours between two packed point sets, found without gradient.

The search is the only part of a Chamfer-type loss that needs all pairs; it returns indices, and the losses
then take differentiable distances of the matched pairs only. On the CPU a scipy k-d tree is used per mesh; on
other devices (CUDA) an exact chunked `torch.cdist` per mesh, so memory stays bounded for large meshes.

Shapes: x (P, D), y (Q, D), x_batch (P,), y_batch (Q,) -> (P,) long index into y.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np
import torch
from jaxtyping import Float, Int
from scipy.spatial import cKDTree
from torch import Tensor

from ud2e.losses._batch import check_points, mesh_slices, resolve_batch

NearestMethod = Literal["auto", "kdtree", "cdist"]

# Most distances held at once by the cdist search: 2**24 float32 values are 64 MiB.
_CDIST_BLOCK = 1 << 24


def _validate_method(method: str) -> NearestMethod:
    if method not in get_args(NearestMethod):
        raise ValueError(f"method must be one of {get_args(NearestMethod)}, got {method!r}")
    return method  # type: ignore[return-value]


def _nearest_kdtree(x: Tensor, y: Tensor) -> Tensor:
    """Index of the nearest row of y for each row of x, by a k-d tree (runs on the CPU)."""
    tree = cKDTree(y.to(torch.float64).cpu().numpy())
    _, index = tree.query(x.to(torch.float64).cpu().numpy(), k=1)
    return torch.from_numpy(np.asarray(index, dtype=np.int64)).to(x.device)


def _nearest_cdist(x: Tensor, y: Tensor) -> Tensor:
    """Index of the nearest row of y for each row of x, by exact pairwise distances in chunks of x."""
    if x.dtype in (torch.float16, torch.bfloat16):
        x, y = x.float(), y.float()
    rows = max(1, _CDIST_BLOCK // y.shape[0])
    parts = [
        torch.cdist(chunk, y, compute_mode="donot_use_mm_for_euclid_dist").argmin(dim=1)
        for chunk in torch.split(x, rows)
    ]
    return torch.cat(parts)


def nearest_indices(
    x: Float[Tensor, "P D"],
    y: Float[Tensor, "Q D"],
    x_batch: Int[Tensor, " P"] | None = None,
    y_batch: Int[Tensor, " Q"] | None = None,
    *,
    method: NearestMethod = "auto",
) -> Int[Tensor, " P"]:
    """Index of the nearest point of y, within the same mesh, for every point of x (no gradient).

    Ties are broken arbitrarily (the two methods may pick different points at exactly equal distance).

    Args:
        x: (P, D) query points of B packed meshes.
        y: (Q, D) points searched, of the same B meshes.
        x_batch: (P,) sorted mesh id of every point of x; None for one mesh.
        y_batch: (Q,) sorted mesh id of every point of y; None for one mesh.
        method: "kdtree" (scipy, on the CPU), "cdist" (exact chunked torch.cdist on the tensors' device) or
            "auto": kdtree for CPU tensors, cdist otherwise.

    Returns:
        (P,) long index into the packed y, on x's device.
    """
    check_points(x, "x", "P", dim=None)
    check_points(y, "y", "Q", dim=None)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y must have the same dimension, got {tuple(x.shape)} and {tuple(y.shape)}")
    method = _validate_method(method)
    if method == "auto":
        method = "kdtree" if x.device.type == "cpu" else "cdist"
    x_batch, num_x = resolve_batch(x_batch, x.shape[0], x.device, "x_batch")
    y_batch, num_y = resolve_batch(y_batch, y.shape[0], y.device, "y_batch")
    if num_x != num_y:
        raise ValueError(f"x_batch has {num_x} meshes but y_batch has {num_y}")
    with torch.no_grad():
        x, y = x.detach(), y.detach()
        if not (bool(torch.isfinite(x).all()) and bool(torch.isfinite(y).all())):
            raise ValueError("x and y must be finite, got NaN or infinite coordinates")
        search = _nearest_kdtree if method == "kdtree" else _nearest_cdist
        if num_x == 1:
            return search(x, y)
        x_slices, y_slices = mesh_slices(x_batch, num_x), mesh_slices(y_batch, num_y)
        parts = [search(x[xs], y[ys]) + ys.start for xs, ys in zip(x_slices, y_slices)]
        return torch.cat(parts)
