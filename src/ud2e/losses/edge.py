"""Edge-length loss L_Edge (section 3.5): penalizes relative changes of mesh edge lengths.

The paper takes this term from 3D-CODED, whose form is the L1 edge-length ratio |l'/l - 1|: dimensionless,
so its weight (0.005) means the same for bodies in metres or millimetres. (A squared difference in m^2 at the
same weight gave gradients about 600 times weaker than this form on real bodies; measured in the tests.)
Edges of zero rest length have no ratio and are left out.

Shapes: deformed (V, 3), rest (V, 3), edge_index (2, E), batch (V,) -> scalar.
"""

from __future__ import annotations

import torch
from jaxtyping import Float, Int
from torch import Tensor

from ud2e.losses._batch import check_deformed_mesh, mean_per_mesh


def edge_length_loss(
    deformed: Float[Tensor, "V 3"],
    rest: Float[Tensor, "V 3"],
    edge_index: Int[Tensor, "2 E"],
    batch: Int[Tensor, " V"] | None = None,
) -> Float[Tensor, ""]:
    """Mean over edges of | |e'| / |e| - 1 |, per mesh, then the mean over meshes.

    |e| is the length of edge (i, j) on the rest mesh and |e'| its length after deformation. Each undirected
    edge appears twice in `edge_index` (both directions), which leaves the mean unchanged. Lengths are
    Euclidean norms; an edge collapsed to zero length gets a zero (finite) gradient from torch's norm, and
    edges of zero rest length count as unchanged.

    Args:
        deformed: (V, 3) vertex positions after deformation (packed meshes).
        rest: (V, 3) the same vertices before deformation.
        edge_index: (2, E) mesh edges, offset into the packed vertices.
        batch: (V,) sorted mesh id of every vertex; None for one mesh.

    Returns:
        Scalar tensor (dimensionless), differentiable in `deformed` (and `rest`).
    """
    batch, num_meshes = check_deformed_mesh(deformed, rest, edge_index, batch)
    src, dst = edge_index[0].long(), edge_index[1].long()
    length = torch.linalg.vector_norm(deformed[dst] - deformed[src], dim=1)
    rest_length = torch.linalg.vector_norm(rest[dst] - rest[src], dim=1)
    valid = rest_length > 0
    ratio = torch.where(valid, length / torch.where(valid, rest_length, 1.0), 1.0)
    return mean_per_mesh((ratio - 1.0).abs(), batch[src], num_meshes, "edges")
