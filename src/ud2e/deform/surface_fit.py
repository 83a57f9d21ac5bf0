"""The embedded deformation pulled onto the target's surface near a map: non-rigid ICP with ARAP (the route's
dense step).

A deformation refitted to a correspondence (`ud2e.deform.fit`) follows the map's story, but its surface floats
a little off the target's, and a map read from it inherits the gap. Each round here moves every deformed
vertex's goal onto the target's surface: onto the tangent plane of its nearest target vertex among those within
`rings` edges of the vertex the map gives it (`ud2e.mesh.surface_points.nearest_vertices_near`; point-to-plane
ICP), and refits the transforms to those goals with the same ARAP energy. The goal slides freely along the
surface near the map's vertex, but never onto another part that passes close in space (the other foot, a hand
resting on a hip): the map says where, the surface says exactly where.

Shapes: verts (V, 3), nodes (N, 3), target (W, 3), target faces (G, 3), target normals (W, 3), near (V,).
"""

from __future__ import annotations

import numpy as np
import torch
from jaxtyping import Float, Int

from ud2e.deform.assignment import Anchors
from ud2e.deform.embedded import NodeTransforms, apply_embedded_deformation
from ud2e.deform.fit import FitResult, fit_to_goals
from ud2e.mesh.surface_points import nearest_vertices_near

__all__ = ["fit_to_surface"]


def fit_to_surface(
    verts: Float[np.ndarray, "V 3"], nodes: Float[np.ndarray, "N 3"], anchors: Anchors,
    edge_index: Int[np.ndarray, "2 E"], init: NodeTransforms, target: Float[np.ndarray, "W 3"],
    target_faces: Int[np.ndarray, "G 3"], target_normals: Float[np.ndarray, "W 3"], near: Int[np.ndarray, " V"], *,
    rings: int = 3, rounds: int = 1,
    iterations: int = 2, offsets: Float[np.ndarray, "V 3"] | None = None,
) -> FitResult:
    """Refit node transforms so that the deformed vertices lie on the target's surface near `near` (see the
    module).

    Args:
        verts, nodes, anchors, edge_index: the deformation, as for `fit_to_goals`.
        init: the transforms to start from (a refit to the map).
        target: (W, 3) target vertices, in the frame the deformed vertices land in.
        target_faces: (G, 3) the target's triangles.
        target_normals: (W, 3) its unit vertex normals.
        near: (V,) each vertex's target vertex under the map, around which its goal is searched.
        rings: how far around `near` the goals may lie, in edges (>= 1).
        rounds: goal updates (>= 1).
        iterations: `fit_to_goals` alternations per round (>= 1).
        offsets: (V, 3) how far each vertex lies from the surface point it stands for, or None: a decimation's
            vertices (QEM moves the ones it keeps) stand for full-resolution vertices, and the goal of each is
            the closest point to its full-resolution vertex plus the offset, so that a deformation onto an
            identical copy asks for no motion.

    Returns:
        The last round's FitResult (residual_after: from its goals), with residual_before and arap_before the
        first round's (residual_before: the mean distance from the vertices, less their offsets, to the
        tangent planes near their map vertex).
    """
    if rounds < 1:
        raise ValueError(f"rounds must be at least 1, got {rounds}")
    target = np.asarray(target, dtype=np.float64)
    normals = np.asarray(target_normals, dtype=np.float64)
    near = np.asarray(near, dtype=np.int64)
    if normals.shape != target.shape:
        raise ValueError(f"target normals must be {target.shape}, got {normals.shape}")
    if near.shape != (len(verts),):
        raise ValueError(f"near must give each of the {len(verts)} vertices a target vertex, got shape {near.shape}")
    with torch.no_grad():
        deformed = apply_embedded_deformation(torch.as_tensor(np.asarray(verts, dtype=np.float32)),
                                              torch.as_tensor(np.asarray(nodes, dtype=np.float32)),
                                              init.rot.float(), init.trans.float(), anchors).numpy()
    offsets = np.zeros((len(verts), 3)) if offsets is None else np.asarray(offsets, dtype=np.float64)
    transforms, first = init, None
    for _ in range(rounds):
        standing = deformed - offsets
        nearest = nearest_vertices_near(standing, near, target, target_faces, rings=rings)
        normal = normals[nearest]
        height = np.einsum("ij,ij->i", standing - target[nearest], normal)
        goals = deformed - height[:, None] * normal
        fitted = fit_to_goals(verts, nodes, anchors, edge_index, transforms, goals, iterations=iterations)
        first = fitted if first is None else first
        transforms, deformed = fitted.transforms, fitted.deformed
    return fitted._replace(residual_before=first.residual_before, arap_before=first.arap_before)
