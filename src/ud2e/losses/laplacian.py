"""Uniform-Laplacian loss L_Lap (section 3.5): preserves local surface detail under deformation.

The paper takes this term from 3D-CODED, whose form compares the norms of the Laplacian coordinates, L1:
| |delta'_i| - |delta_i| |, in length units (metres). It is invariant to rotating a part of the body, so it
does not resist articulation, only the flattening or crumpling of local detail.

The uniform Laplacian coordinate of vertex i is delta_i = v_i - mean_{j in N(i)} v_j, with N(i) the vertices
j of the edges (i, j) in `edge_index`. An isolated vertex (no edges) gets delta_i = 0. The operator is linear,
so delta' - delta is the Laplacian of the displacement (deformed - rest), computed in one pass.

Shapes: verts (V, 3), edge_index (2, E) -> (V, 3); laplacian_loss -> scalar.
"""

from __future__ import annotations

import torch
from jaxtyping import Float, Int
from torch import Tensor

from ud2e.losses._batch import (
    check_deformed_mesh,
    check_edge_index,
    check_points,
    mean_per_mesh,
    resolve_batch,
)


def _laplacian(verts: Tensor, src: Tensor, dst: Tensor) -> Tensor:
    """delta_i = v_i - mean of v_j over edges (i, j); isolated vertices give 0. Inputs already checked."""
    degree = torch.bincount(src, minlength=verts.shape[0]).to(verts.dtype)
    neighbour_sum = torch.zeros_like(verts).index_add(0, src, verts[dst])
    has_neighbours = (degree > 0).unsqueeze(1)
    neighbour_mean = neighbour_sum / degree.clamp(min=1).unsqueeze(1)
    return torch.where(has_neighbours, verts - neighbour_mean, torch.zeros_like(verts))


def uniform_laplacian(
    verts: Float[Tensor, "V 3"],
    edge_index: Int[Tensor, "2 E"],
) -> Float[Tensor, "V 3"]:
    """Uniform Laplacian coordinates delta_i = v_i - mean_{j in N(i)} v_j of every vertex.

    Args:
        verts: (V, 3) vertex positions (packed meshes are fine: edges never cross meshes).
        edge_index: (2, E) edges (i, j), both directions present for a mesh, no duplicates (a duplicate would
            count its neighbour twice).

    Returns:
        (V, 3) Laplacian coordinates; 0 for vertices without edges. Differentiable in `verts`.
    """
    check_points(verts, "verts", "V")
    batch, _ = resolve_batch(None, verts.shape[0], verts.device, "batch")
    check_edge_index(edge_index, verts.shape[0], batch)
    return _laplacian(verts, edge_index[0].long(), edge_index[1].long())


def laplacian_loss(
    deformed: Float[Tensor, "V 3"],
    rest: Float[Tensor, "V 3"],
    edge_index: Int[Tensor, "2 E"],
    batch: Int[Tensor, " V"] | None = None,
) -> Float[Tensor, ""]:
    """Mean over vertices of | |delta'_i| - |delta_i| |, per mesh, then the mean over meshes.

    delta and delta' are the uniform Laplacian coordinates (see `uniform_laplacian`) of the rest and the
    deformed mesh; any rigid motion, of the whole mesh or of a part far from its boundary, gives 0.

    Args:
        deformed: (V, 3) vertex positions after deformation (packed meshes).
        rest: (V, 3) the same vertices before deformation.
        edge_index: (2, E) mesh edges, offset into the packed vertices.
        batch: (V,) sorted mesh id of every vertex; None for one mesh.

    Returns:
        Scalar tensor (length units), differentiable in `deformed` (and `rest`).
    """
    batch, num_meshes = check_deformed_mesh(deformed, rest, edge_index, batch)
    src, dst = edge_index[0].long(), edge_index[1].long()
    norm_deformed = torch.linalg.vector_norm(_laplacian(deformed, src, dst), dim=1)
    norm_rest = torch.linalg.vector_norm(_laplacian(rest, src, dst), dim=1)
    return mean_per_mesh((norm_deformed - norm_rest).abs(), batch, num_meshes, "vertices")
