"""Predict the deformation of one source onto one target, at the full resolution of the source.

The network sees decimated, centred meshes; the predicted node transforms are applied to the full-resolution
source through the decimation map (a full-resolution vertex takes the control nodes of the decimated vertex
it collapsed into, with skinning weights computed at its own position), as section 4.1 of the paper does.

Beyond the paper, `predict_transforms(..., self_reference=True)` (what `ud2e match`, `ud2e evaluate` and the
teacher use) composes the pair's node transforms with the inverse of the network's prediction for the source
onto itself, node by node: whatever the network would do to a shape that needs no deformation is undone, so a
shape predicted onto itself stays where it is. Measured with the bundled model on the README's 35 FAUST inter
pairs (network alone): 7.43 cm raw, 7.25 cm self-referenced; it costs a second forward pass. A copy adapted to
one pair (`--adapt`) is not self-referenced: fitted to that pair, its prediction of the source onto itself
means nothing.

Shapes: full-resolution source (V, 3), decimated (V_d, 3), deformation graph (N, 3).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from ud2e.config import GeometryConfig
from ud2e.core.prepare import PreparedBatch, prepare_batch
from ud2e.deform.assignment import Anchors, full_resolution_anchors, knn_anchors
from ud2e.deform.embedded import NodeTransforms, apply_embedded_deformation
from ud2e.mesh.decimate import Decimation, decimate_mesh


@dataclass(frozen=True)
class PreparedShape:
    """A mesh ready for the network: its decimation, its centring and its prepared (decimated) batch.

    Attributes:
        verts: (V, 3) full-resolution vertices in the input's own frame and units (after `scale`).
        faces: (F, 3) full-resolution faces.
        decimation: the decimated mesh and the map from every full-resolution vertex into it.
        center: (3,) subtracted before the network (the decimated mesh's centroid).
        prepared: the decimated, centred mesh with hierarchy, anchors and network tables.
        geometry: the settings it was prepared with (its control-node assignment also serves the full mesh).
        warnings: what preparing it warned about (a decimation left non-manifold, say), one line each; kept
            here rather than printed as raw Python warnings.
    """

    verts: np.ndarray
    faces: np.ndarray
    decimation: Decimation
    center: np.ndarray
    prepared: PreparedBatch
    geometry: GeometryConfig = GeometryConfig()
    warnings: tuple[str, ...] = ()


def prepare_shape(
    verts: np.ndarray,
    faces: np.ndarray,
    geometry: GeometryConfig,
    *,
    network_prepare=None,
    generator: torch.Generator | None = None,
    decimation: Decimation | None = None,
) -> PreparedShape:
    """Decimate (unless given), centre and prepare one mesh for the network.

    Warnings raised while preparing (RuntimeWarning and UserWarning) are collected into
    `PreparedShape.warnings` instead of reaching the console.
    """
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        warnings.simplefilter("always", UserWarning)
        if decimation is None:
            if len(faces) == 0:
                decimation = Decimation(verts=verts, faces=faces, vertex_map=np.arange(len(verts)))
            else:
                decimation = decimate_mesh(verts, faces, target_verts=geometry.decimate_to)
        center = np.asarray(decimation.verts, dtype=np.float64).mean(axis=0)
        prepared = prepare_batch(
            [(np.asarray(decimation.verts) - center, decimation.faces)],
            geometry,
            generator=generator,
            network_prepare=network_prepare,
        )
    lines = [str(w.message).strip() for w in caught if issubclass(w.category, (RuntimeWarning, UserWarning))]
    notes = tuple(dict.fromkeys(line.splitlines()[0] for line in lines if line))
    return PreparedShape(
        verts=verts, faces=faces, decimation=decimation, center=center, prepared=prepared, geometry=geometry,
        warnings=notes,
    )


@torch.no_grad()
def rotate_prepared(shape: PreparedShape, rotation: np.ndarray) -> PreparedShape:
    """`shape` rigidly rotated about the origin by `rotation` (3, 3): what `prepare_shape` gives for the rotated
    vertices with the rotated decimation and the same generator, without building the hierarchy again (every
    table of a preparation is made of distances and connectivity, so only positions turn)."""
    rotation = np.asarray(rotation, dtype=np.float64)
    if rotation.shape != (3, 3):
        raise ValueError(f"rotation must be (3, 3), got {rotation.shape}")
    p = shape.prepared
    turn = torch.as_tensor(rotation.T, dtype=p.verts.dtype, device=p.verts.device)
    levels = tuple(level._replace(verts=level.verts @ turn) for level in p.hierarchy.levels)
    inputs = p.inputs
    if inputs is not None:
        inputs = inputs._replace(feats=inputs.feats @ turn.to(inputs.feats.dtype),
                                 positions=None if inputs.positions is None else
                                 inputs.positions @ turn.to(inputs.positions.dtype))
    prepared = replace(p, verts=p.verts @ turn, hierarchy=p.hierarchy._replace(levels=levels), inputs=inputs,
                       goals=None if p.goals is None else p.goals @ turn)
    decimation = shape.decimation._replace(verts=np.asarray(shape.decimation.verts) @ rotation.T)
    return replace(shape, verts=shape.verts @ rotation.T, decimation=decimation, center=rotation @ shape.center,
                   prepared=prepared)


@torch.no_grad()
def full_resolution_source_anchors(src: PreparedShape) -> Anchors:
    """Control nodes and weights of every full-resolution source vertex, by the shape's assignment.

    Trace and propagation needs no search: a vertex takes the nodes of the decimated vertex it collapsed
    into. The kNN ablation searches the k nearest nodes of every full-resolution vertex.
    """
    p = src.prepared
    full = torch.as_tensor(src.verts - src.center, dtype=p.verts.dtype, device=p.verts.device)
    if src.geometry.assignment == "knn":
        return knn_anchors(full, p.nodes, k=src.geometry.knn_anchors, edge_index=p.graph_edge_index)
    vertex_map = torch.as_tensor(np.asarray(src.decimation.vertex_map), device=p.verts.device)
    return full_resolution_anchors(full, vertex_map, p.home, p.nodes, p.graph_edge_index)


def deform_full_resolution(src: PreparedShape, tgt_center: np.ndarray, transforms, anchors: Anchors) -> Tensor:
    """The full-resolution source deformed by node transforms, in the target's frame. Differentiable."""
    p = src.prepared
    full = torch.as_tensor(src.verts - src.center, dtype=p.verts.dtype, device=p.verts.device)
    out = apply_embedded_deformation(full, p.nodes, transforms.rot, transforms.trans, anchors)
    return out + torch.as_tensor(tgt_center, dtype=out.dtype, device=out.device)


def self_referenced(pair: NodeTransforms, itself: NodeTransforms) -> NodeTransforms:
    """`pair` after undoing `itself`, node by node: a node's rigid map x -> R1 (x - g) + g + t1 inverted, then
    x -> R2 (x - g) + g + t2 applied, is x -> R2 R1^T (x - g) + g + t2 - R2 R1^T t1. Equal inputs give the
    identity exactly."""
    rot = pair.rot @ itself.rot.transpose(-1, -2)
    return NodeTransforms(rot, pair.trans - (rot @ itself.trans[..., None])[..., 0])


def predict_transforms(model, src_inputs, tgt_inputs, *, self_reference: bool) -> NodeTransforms:
    """The network's node transforms of source onto target (one direction), self-referenced when asked (see
    the module docstring)."""
    pair = model(src_inputs, tgt_inputs, both_directions=False).transforms_st
    if not self_reference:
        return NodeTransforms(*pair)
    itself = model(src_inputs, src_inputs, both_directions=False).transforms_st
    return self_referenced(NodeTransforms(*pair), NodeTransforms(*itself))


@torch.no_grad()
def predict_pair(
    model, src: PreparedShape, tgt: PreparedShape, anchors: Anchors | None = None, *, self_reference: bool = False
) -> tuple[np.ndarray, NodeTransforms]:
    """Run the network on a pair; return the deformed full-resolution source (V, 3) and the node transforms
    (on the source's device), self-referenced when asked (`predict_transforms`).

    `anchors` (from `full_resolution_source_anchors`) can be passed when the same source is predicted
    against many targets.
    """
    model.eval()
    device = next(model.parameters()).device
    transforms = predict_transforms(model, src.prepared.inputs.to(device), tgt.prepared.inputs.to(device),
                                    self_reference=self_reference)
    if anchors is None:
        anchors = full_resolution_source_anchors(src)
    transforms = NodeTransforms(*(t.to(src.prepared.verts.device) for t in transforms))
    deformed = deform_full_resolution(src, tgt.center, transforms, anchors)
    return deformed.cpu().numpy().astype(np.float64), transforms
