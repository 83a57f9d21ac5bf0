"""Cycle-consistency loss L_Cyc (section 3.5): a source point must come back to itself after s -> t -> s.

Shapes: verts (V, 3), cycled (V, 3), batch (V,) -> scalar.
"""

from __future__ import annotations

from jaxtyping import Float, Int
from torch import Tensor

from ud2e.losses._batch import check_points, check_same_dtype, mean_per_mesh, resolve_batch


def cycle_consistency_loss(
    verts: Float[Tensor, "V 3"],
    cycled: Float[Tensor, "V 3"],
    batch: Int[Tensor, " V"] | None = None,
) -> Float[Tensor, ""]:
    """Mean squared distance between every source point p and the point p'' it returns to.

    The term: a source vertex p is carried to the target by the predicted source -> target embedded
    deformation, p' = D_st(p) (eq. 1 with the source graph's nodes, anchors and weights). Then p' is carried
    back by the predicted target -> source deformation, p'' = D_ts(p'), evaluated at p' with the control
    nodes and skinning weights of the target vertex nearest to p'. The loss is, per mesh,
    mean_p |p'' - p|^2 (squared Euclidean norm summed over x, y, z), then the mean over meshes.

    This function only compares p with p''; building p'' (the nearest target vertex, its anchors, the
    reverse deformation) belongs to the training objective.

    Args:
        verts: (V, 3) source points p of B packed meshes.
        cycled: (V, 3) the same points after source -> target -> source, p''.
        batch: (V,) sorted mesh id of every point; None for one mesh.

    Returns:
        Scalar tensor, differentiable in both inputs.
    """
    check_points(verts, "verts", "V")
    check_points(cycled, "cycled", "V")
    if cycled.shape != verts.shape:
        raise ValueError(f"cycled must match verts {tuple(verts.shape)}, got {tuple(cycled.shape)}")
    check_same_dtype(verts, cycled, "verts", "cycled")
    batch, num_meshes = resolve_batch(batch, verts.shape[0], verts.device, "batch")
    squared = (cycled - verts).square().sum(dim=1)
    return mean_per_mesh(squared, batch, num_meshes, "points")
