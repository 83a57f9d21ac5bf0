"""Chamfer distance between packed point sets (the alignment term L_Ch of section 3.5).

The nearest neighbours are found without gradient (`nearest_indices`) and only the matched pairs enter the
differentiable part. The gradient is that of the full all-pairs formulation (the gradient of a minimum flows
to its argmin only), at a fraction of the cost: no P x Q matrix is kept for backward.

Shapes: x (P, 3), y (Q, 3), x_batch (P,), y_batch (Q,) -> scalar.
"""

from __future__ import annotations

from jaxtyping import Float, Int
from torch import Tensor

from ud2e.losses._batch import check_points, check_same_dtype, mean_per_mesh, resolve_batch
from ud2e.losses.nearest import nearest_indices


def _one_way(x: Tensor, y: Tensor, x_batch: Tensor, y_batch: Tensor, num_meshes: int) -> Tensor:
    """Per-mesh mean over x of the squared distance to the nearest y, averaged over meshes."""
    index = nearest_indices(x, y, x_batch, y_batch)
    squared = (x - y[index]).square().sum(dim=1)
    return mean_per_mesh(squared, x_batch, num_meshes, "points")


def chamfer_distance(
    x: Float[Tensor, "P 3"],
    y: Float[Tensor, "Q 3"],
    x_batch: Int[Tensor, " P"] | None = None,
    y_batch: Int[Tensor, " Q"] | None = None,
    *,
    one_sided: bool = False,
) -> Float[Tensor, ""]:
    """Symmetric Chamfer distance with squared Euclidean distances, per mesh pair, averaged over pairs.

    For one pair: mean_{p in x} min_{q in y} |p - q|^2 + mean_{q in y} min_{p in x} |p - q|^2.
    Both sides are means (not sums), so meshes with different vertex counts weigh the same.

    One-sided use (partial scans): `one_sided=True` keeps only the x -> y term, which pulls every point of x
    onto y and leaves points of y that no x point is near unconstrained. Pass the partial observation as x
    and the complete deformed shape as y (`chamfer_distance(scan, deformed_template, one_sided=True)`), so
    that the parts of the complete shape missing from the scan are not dragged onto it.

    Args:
        x: (P, 3) points of B packed meshes (in training, the deformed source vertices V_s').
        y: (Q, 3) points of the same B meshes (the target vertices V_t).
        x_batch: (P,) sorted mesh id of every point of x; None for one mesh.
        y_batch: (Q,) sorted mesh id of every point of y; None for one mesh.
        one_sided: keep only the x -> y term.

    Returns:
        Scalar tensor, differentiable in x and y.
    """
    check_points(x, "x", "P")
    check_points(y, "y", "Q")
    check_same_dtype(x, y, "x", "y")
    x_batch, num_x = resolve_batch(x_batch, x.shape[0], x.device, "x_batch")
    y_batch, num_y = resolve_batch(y_batch, y.shape[0], y.device, "y_batch")
    if num_x != num_y:
        raise ValueError(f"x_batch has {num_x} meshes but y_batch has {num_y}")
    loss = _one_way(x, y, x_batch, y_batch, num_x)
    if not one_sided:
        loss = loss + _one_way(y, x, y_batch, x_batch, num_x)
    return loss
