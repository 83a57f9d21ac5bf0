"""Test-time optimization of one predicted deformation, with the network's weights fixed.

Two loops, both Adam on the Chamfer distance between the deformed (decimated) source and the target:

- `optimize_target_latent`: the paper's step for real scans (section 4.4, after 3D-CODED): the target's global
  feature h_t, initialized by the global encoder E_p, is optimized; the decoder turns it into node transforms.
- `refine_node_transforms`: beyond the paper, the node transforms themselves (a 6-D rotation and a translation
  per node, initialized from a prediction), on Chamfer + w_arap * ARAP (eq. 2) so the graph stays smooth.

With `partial=True` the Chamfer term is one-sided, from the target (a scan with holes) to the deformed source,
so that parts missing from the scan do not pull the source in (`chamfer_distance(..., one_sided=True)`); given
the source's faces and the target's normals, `refine_node_transforms` makes it oriented: each target point
pulls the nearest deformed source point that faces its way (`ud2e.losses.oriented_chamfer`), not the back of a
limb or of the torso that lies nearer while the fit is rough.
Each loop returns the best iterate it saw (step 0 is the initial value), so the objective after is never
higher than before. Tensors in, tensors out: no files here.

Shapes: verts (V, 3), nodes (N, 3), anchors (V, K), graph edge_index (2, E), target (W, 3), h_t (1, d).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from jaxtyping import Float, Int
from torch import Tensor

from ud2e.core.optim import PlainAdam
from ud2e.deform.assignment import Anchors
from ud2e.deform.embedded import NodeTransforms, apply_embedded_deformation
from ud2e.deform.rotation import matrix_to_rotation_6d, rotation_6d_to_matrix
from ud2e.losses.arap import arap_loss
from ud2e.losses.chamfer import chamfer_distance
from ud2e.losses.oriented_chamfer import oriented_chamfer_distance
from ud2e.nn.model import GraphInputs, UD2ENet

# The least cosine between a target point's normal and a deformed source vertex's for the oriented one-sided term
# (`refine_node_transforms`'s `oriented`). Measured on 12 FAUST pairs, views from the front and 45 degrees
# (+ 2 mm noise), the partial route's final maps: plain one-sided 9.08 / 7.31 cm, 0.3: 8.22 / 6.38.
ORIENTED_COSINE = 0.3

__all__ = ["ORIENTED_COSINE", "LatentResult", "RefineResult", "alignment_chamfer", "optimize_target_latent", "refine_node_transforms",
           "vertex_normals"]


class LatentResult(NamedTuple):
    """Outcome of `optimize_target_latent`.

    Attributes:
        transforms: node transforms decoded from the best h_t (detached).
        global_feat: (1, d) the best h_t (detached).
        chamfer_before: Chamfer distance with the encoder's h_t.
        chamfer_after: Chamfer distance with the best h_t (<= chamfer_before).
        history: Chamfer distance at every evaluated h_t (steps + 1 values, the first is the initial one).
    """

    transforms: NodeTransforms
    global_feat: Tensor
    chamfer_before: float
    chamfer_after: float
    history: tuple[float, ...]


class RefineResult(NamedTuple):
    """Outcome of `refine_node_transforms`.

    Attributes:
        transforms: the best node transforms (detached).
        chamfer_before, chamfer_after: Chamfer distance at the initial and at the best transforms.
        arap_before, arap_after: ARAP term (eq. 2, unweighted) at the initial and at the best transforms.
        history: objective (Chamfer + w * ARAP) at every evaluated iterate (steps + 1 values).
    """

    transforms: NodeTransforms
    chamfer_before: float
    chamfer_after: float
    arap_before: float
    arap_after: float
    history: tuple[float, ...]


def alignment_chamfer(
    deformed: Float[Tensor, "V 3"], target: Float[Tensor, "W 3"], *, partial: bool = False
) -> Float[Tensor, ""]:
    """The alignment term of both loops: symmetric Chamfer, or one-sided from the target when `partial`.

    Args:
        deformed: (V, 3) deformed source vertices.
        target: (W, 3) target points (a complete mesh, or a partial scan when `partial`).
        partial: keep only the target -> deformed term.

    Returns:
        Scalar tensor, differentiable in `deformed`.
    """
    if partial:
        return chamfer_distance(target, deformed, one_sided=True)
    return chamfer_distance(deformed, target)


def vertex_normals(verts: Float[Tensor, "V 3"], faces: Int[Tensor, "F 3"]) -> Float[Tensor, "V 3"]:
    """(V, 3) unit vertex normals: the sum of the triangles' area-weighted normals at each vertex (zero for a
    vertex no triangle holds), without gradient (they only choose pairs)."""
    with torch.no_grad():
        corners = verts[faces]
        normals = torch.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0], dim=1)
        out = torch.zeros_like(verts)
        for corner in range(3):
            out.index_add_(0, faces[:, corner], normals)
        return out / out.norm(dim=1, keepdim=True).clamp_min(1e-12)


def _check_steps(steps: int, lr: float, name: str) -> None:
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f"{name} steps must be an int >= 0, got {steps!r}")
    if not (math.isfinite(lr) and lr > 0):
        raise ValueError(f"{name} learning rate must be a positive finite number, got {lr!r}")


def _check_deformation_inputs(verts: Tensor, nodes: Tensor, anchors: Anchors, target: Tensor) -> None:
    for name, x in (("verts", verts), ("nodes", nodes), ("target", target)):
        if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] == 0:
            raise ValueError(f"{name} must be a non-empty (n, 3) tensor, got {tuple(x.shape)}")
    if anchors.index.shape[0] != verts.shape[0]:
        raise ValueError(f"anchors must have one row per vertex ({verts.shape[0]}), got {tuple(anchors.index.shape)}")


def optimize_target_latent(
    model: UD2ENet,
    src_inputs: GraphInputs,
    tgt_inputs: GraphInputs,
    verts: Float[Tensor, "V 3"],
    nodes: Float[Tensor, "N 3"],
    anchors: Anchors,
    target: Float[Tensor, "W 3"],
    *,
    steps: int,
    lr: float = 1e-2,
    partial: bool = False,
) -> LatentResult:
    """Optimize the target's global feature h_t by Adam so that the decoded deformation fits the target.

    The network runs in eval mode (BatchNorm on its running statistics) and its weights get no gradient;
    source and target are encoded once, and each step only decodes (EI-AE decoder and D_d on the source graph).

    Args:
        model: a UD2ENet (one source and one target: batches of one mesh).
        src_inputs: prepared source (`UD2ENet.prepare` of the decimated, centred source).
        tgt_inputs: prepared target.
        verts: (V, 3) decimated, centred source vertices the deformation moves.
        nodes: (N, 3) source deformation-graph nodes.
        anchors: the source vertices' control nodes and weights.
        target: (W, 3) decimated, centred target vertices.
        steps: Adam steps (0 evaluates the encoder's h_t only).
        lr: Adam learning rate on h_t.
        partial: one-sided Chamfer from the target (scans with holes).

    Returns:
        LatentResult with the best h_t seen and its transforms.
    """
    _check_steps(steps, lr, "latent")
    _check_deformation_inputs(verts, nodes, anchors, target)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            src_enc = model.encode(src_inputs)
            tgt_global = model.encode(tgt_inputs).global_feat
            canonical = model.canonical(src_enc) if model.ei_ae is not None else None
        if tgt_global.shape[0] != 1 or src_enc.global_feat.shape[0] != 1:
            raise ValueError(f"latent optimization takes one pair, got {src_enc.global_feat.shape[0]} sources")
        latent = tgt_global.detach().clone().requires_grad_(True)
        optimizer = PlainAdam([latent], lr=lr)
        history: list[float] = []
        best = (math.inf, latent.detach().clone())
        for step in range(steps + 1):
            transforms = model.decode(src_enc, latent, src_canonical=canonical).transforms
            deformed = apply_embedded_deformation(verts, nodes, transforms.rot, transforms.trans, anchors)
            loss = alignment_chamfer(deformed, target, partial=partial)
            value = float(loss.detach())
            history.append(value)
            if value < best[0]:
                best = (value, latent.detach().clone())
            if step == steps:
                break
            # Only h_t gets a gradient: autograd.grad leaves the network's .grad fields untouched.
            (latent.grad,) = torch.autograd.grad(loss, [latent])
            optimizer.step()
        with torch.no_grad():
            transforms = model.decode(src_enc, best[1], src_canonical=canonical).transforms
        transforms = NodeTransforms(transforms.rot.detach(), transforms.trans.detach())
    finally:
        model.train(was_training)
    return LatentResult(transforms, best[1], history[0], best[0], tuple(history))


def refine_node_transforms(
    verts: Float[Tensor, "V 3"],
    nodes: Float[Tensor, "N 3"],
    anchors: Anchors,
    edge_index: Int[Tensor, "2 E"],
    init: NodeTransforms,
    target: Float[Tensor, "W 3"],
    *,
    steps: int,
    lr: float = 2e-3,
    arap_weight: float = 0.005,
    partial: bool = False,
    oriented: tuple[Int[Tensor, "F 3"], Float[Tensor, "W 3"]] | None = None,
) -> RefineResult:
    """Optimize per-node 6-D rotations and translations by Adam on Chamfer + arap_weight * ARAP.

    Args:
        verts: (V, 3) source vertices the deformation moves (decimated, centred).
        nodes: (N, 3) deformation-graph nodes.
        anchors: the vertices' control nodes and weights.
        edge_index: (2, E) deformation-graph edges (both directions), for ARAP.
        init: starting transforms (rot (N, 3, 3), trans (N, 3)), e.g. the network's prediction.
        target: (W, 3) target points, in the frame the deformed vertices should land in.
        steps: Adam steps (0 evaluates `init` only).
        lr: Adam learning rate (translations in the units of `verts`; 6-D rotation codes).
        arap_weight: weight of the ARAP term (>= 0).
        partial: one-sided Chamfer from the target (scans with holes).
        oriented: with `partial`, (faces (F, 3) of the source vertices, unit normals (W, 3) of the target
            points): the one-sided term pairs each target point with the nearest deformed source vertex whose
            normal (of the deformed triangles) has a cosine above ORIENTED_COSINE with its own.

    Returns:
        RefineResult with the best transforms seen and the Chamfer and ARAP terms before and after.
    """
    _check_steps(steps, lr, "refine")
    _check_deformation_inputs(verts, nodes, anchors, target)
    if not (math.isfinite(arap_weight) and arap_weight >= 0):
        raise ValueError(f"arap_weight must be a finite number >= 0, got {arap_weight!r}")
    num_nodes = nodes.shape[0]
    if init.rot.shape != (num_nodes, 3, 3) or init.trans.shape != (num_nodes, 3):
        raise ValueError(
            f"init transforms must be ({num_nodes}, 3, 3) and ({num_nodes}, 3), "
            f"got {tuple(init.rot.shape)} and {tuple(init.trans.shape)}"
        )
    d6 = matrix_to_rotation_6d(init.rot.detach().to(verts.dtype)).clone().requires_grad_(True)
    trans = init.trans.detach().to(verts.dtype).clone().requires_grad_(True)
    optimizer = PlainAdam([d6, trans], lr=lr)

    def evaluate() -> tuple[Tensor, Tensor, Tensor]:
        rot = rotation_6d_to_matrix(d6)
        deformed = apply_embedded_deformation(verts, nodes, rot, trans, anchors)
        if partial and oriented is not None:
            chamfer = oriented_chamfer_distance(target, oriented[1], deformed, vertex_normals(deformed, oriented[0]),
                                                min_cosine=ORIENTED_COSINE)
        else:
            chamfer = alignment_chamfer(deformed, target, partial=partial)
        arap = arap_loss(nodes, rot, trans, edge_index)
        return chamfer + arap_weight * arap, chamfer, arap

    history: list[float] = []
    start = (math.nan, math.nan)  # Chamfer and ARAP of `init`, set at step 0
    best = (math.inf, 0.0, 0.0, d6.detach().clone(), trans.detach().clone())
    for step in range(steps + 1):
        optimizer.zero_grad()
        objective, chamfer, arap = evaluate()
        value = float(objective.detach())
        history.append(value)
        if step == 0:
            start = (float(chamfer.detach()), float(arap.detach()))
        if value < best[0]:
            best = (value, float(chamfer.detach()), float(arap.detach()), d6.detach().clone(), trans.detach().clone())
        if step == steps:
            break
        objective.backward()
        optimizer.step()
    transforms = NodeTransforms(rotation_6d_to_matrix(best[3]), best[4])
    return RefineResult(transforms, start[0], best[1], start[1], best[2], tuple(history))
