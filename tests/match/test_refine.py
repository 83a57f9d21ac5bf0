"""Tests of ud2e.match.refine: node-transform refinement and target-latent optimization (known answers)."""

import math

import numpy as np
import pytest
import torch
import trimesh

from ud2e.config import GeometryConfig, ModelConfig
from ud2e.core.prepare import prepare_batch
from ud2e.deform.embedded import apply_embedded_deformation, identity_transforms
from ud2e.losses.arap import arap_loss
from ud2e.match.refine import alignment_chamfer, optimize_target_latent, refine_node_transforms, vertex_normals
from ud2e.nn.model import UD2ENet

GEOMETRY = GeometryConfig(decimate_to=300)
TINY = ModelConfig(
    channels=(8, 8, 8, 8), global_dim=16, canonical_dim=4, intrinsic_hidden=16, extrinsic_hidden=(16, 16),
    decoder_channels=8, head_hidden=8,
)


def _rotation_z(degrees: float) -> np.ndarray:
    a = math.radians(degrees)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _capsule() -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.capsule(height=1.2, radius=0.25, count=[12, 12])
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    return verts - verts.mean(axis=0), np.asarray(mesh.faces, dtype=np.int64)


def _bent(verts: np.ndarray) -> np.ndarray:
    """Rotate the upper half of a Z-aligned capsule about X by 30 degrees around its middle (a bend)."""
    out = verts @ _rotation_z(20.0).T
    upper = verts[:, 2] > 0
    a = math.radians(30.0)
    rot_x = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    out[upper] = out[upper] @ rot_x.T
    return out


def _prepared(verts: np.ndarray, faces: np.ndarray, network: bool = False):
    return prepare_batch(
        [(verts, faces)], GEOMETRY, generator=torch.Generator().manual_seed(0),
        network_prepare=UD2ENet.prepare if network else None,
    )


@pytest.fixture(scope="module")
def capsule_pair():
    verts, faces = _capsule()
    src = _prepared(verts, faces)
    target = torch.as_tensor(_bent(verts), dtype=torch.float32)
    return src, target


def test_refine_reduces_chamfer_on_a_bent_rotated_copy(capsule_pair):
    src, target = capsule_pair
    init = identity_transforms(src.nodes.shape[0])
    result = refine_node_transforms(
        src.verts, src.nodes, src.anchors, src.graph_edge_index, init, target, steps=80, lr=1e-2, arap_weight=0.005
    )
    assert result.chamfer_before > 1e-3
    assert result.chamfer_after < 0.3 * result.chamfer_before
    assert result.arap_before == pytest.approx(0.0, abs=1e-6)  # identity transforms are rigid
    assert len(result.history) == 81
    assert min(result.history) == pytest.approx(result.chamfer_after + 0.005 * result.arap_after, rel=1e-5)
    # The reported numbers are those of the returned transforms.
    deformed = apply_embedded_deformation(src.verts, src.nodes, *result.transforms, src.anchors)
    assert float(alignment_chamfer(deformed, target)) == pytest.approx(result.chamfer_after, rel=1e-4)
    det = torch.linalg.det(result.transforms.rot)
    assert torch.allclose(det, torch.ones_like(det), atol=1e-5)


def test_refine_zero_steps_returns_init(capsule_pair):
    src, target = capsule_pair
    init = identity_transforms(src.nodes.shape[0])
    result = refine_node_transforms(src.verts, src.nodes, src.anchors, src.graph_edge_index, init, target, steps=0)
    assert result.chamfer_after == result.chamfer_before
    assert torch.allclose(result.transforms.rot, init.rot, atol=1e-6)
    assert torch.equal(result.transforms.trans, init.trans)


def test_refine_arap_weight_on_its_own(capsule_pair):
    """A large ARAP weight keeps the graph more rigid than no ARAP at all."""
    src, target = capsule_pair
    init = identity_transforms(src.nodes.shape[0])
    runs = [
        refine_node_transforms(
            src.verts, src.nodes, src.anchors, src.graph_edge_index, init, target, steps=40, lr=1e-2, arap_weight=w
        )
        for w in (0.0, 1.0)
    ]
    free, stiff = runs
    assert stiff.arap_after < free.arap_after
    arap = arap_loss(src.nodes, *stiff.transforms, src.graph_edge_index)
    assert float(arap) == pytest.approx(stiff.arap_after, rel=1e-4)


def test_refine_partial_is_one_sided():
    """A target that is a subset of the source is already matched one-sidedly: nothing to improve."""
    verts, faces = _capsule()
    src = _prepared(verts, faces)
    half = src.verts[src.verts[:, 2] > 0]
    init = identity_transforms(src.nodes.shape[0])
    result = refine_node_transforms(
        src.verts, src.nodes, src.anchors, src.graph_edge_index, init, half, steps=10, partial=True
    )
    assert result.chamfer_before == pytest.approx(0.0, abs=1e-10)
    assert float(alignment_chamfer(src.verts, half)) > 1e-3  # the symmetric term would not be 0


def test_refine_oriented_pulls_the_side_that_faces_the_target():
    """A view of a capsule's front (normals +Y) set where its back lies (0.5 behind): the oriented one-sided term
    moves the capsule's front towards it; the plain one pulls the nearer back, which faces away, onto it instead
    (the mean distance from the view to the nearest deformed front vertex after 100 steps: 0.13 against 0.32;
    view points whose CANDIDATES nearest vertices all face away fall back to the plain pull)."""
    mesh = trimesh.creation.capsule(height=1.2, radius=0.25, count=[6, 6])  # coarse: the front is among the
    verts, faces = np.asarray(mesh.vertices) - np.asarray(mesh.vertices).mean(axis=0), np.asarray(mesh.faces)
    src = _prepared(verts, faces)  # view's CANDIDATES nearest source vertices
    normals = vertex_normals(src.verts, torch.as_tensor(faces))
    front = src.verts[:, 1] > 0.05
    target = src.verts[front] - torch.tensor([0.0, 0.5, 0.0])
    init = identity_transforms(src.nodes.shape[0])
    moved = {}
    for name, oriented in (("oriented", (torch.as_tensor(faces), normals[front])), ("plain", None)):
        result = refine_node_transforms(src.verts, src.nodes, src.anchors, src.graph_edge_index, init, target,
                                        steps=100, lr=0.01, partial=True, oriented=oriented)
        deformed = apply_embedded_deformation(src.verts, src.nodes, result.transforms.rot, result.transforms.trans,
                                              src.anchors)
        moved[name] = float(torch.cdist(target, deformed[front]).min(dim=1).values.mean())  # onto the front?
    assert moved["oriented"] < 0.16 and moved["plain"] > 0.25, moved  # measured 0.126 and 0.321


def test_vertex_normals_of_a_sphere_point_outwards():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    verts = torch.as_tensor(np.asarray(sphere.vertices))
    normals = vertex_normals(verts, torch.as_tensor(np.asarray(sphere.faces)))
    cosines = (normals * verts / verts.norm(dim=1, keepdim=True)).sum(dim=1)
    assert float(cosines.min()) > 0.999 and torch.allclose(normals.norm(dim=1), torch.ones(len(verts), dtype=verts.dtype))


def test_refine_rejects_bad_input(capsule_pair):
    src, target = capsule_pair
    init = identity_transforms(src.nodes.shape[0])
    args = (src.verts, src.nodes, src.anchors, src.graph_edge_index)
    with pytest.raises(ValueError, match="steps must be an int >= 0, got -1"):
        refine_node_transforms(*args, init, target, steps=-1)
    with pytest.raises(ValueError, match="learning rate"):
        refine_node_transforms(*args, init, target, steps=1, lr=0.0)
    with pytest.raises(ValueError, match="arap_weight"):
        refine_node_transforms(*args, init, target, steps=1, arap_weight=-1.0)
    with pytest.raises(ValueError, match="init transforms must be"):
        refine_node_transforms(*args, identity_transforms(3), target, steps=1)
    with pytest.raises(ValueError, match="target must be a non-empty"):
        refine_node_transforms(*args, init, target[:0], steps=1)


def _perturbed_model() -> UD2ENet:
    """A tiny model whose output depends on h_t (an untrained one predicts the identity whatever h_t is)."""
    torch.manual_seed(0)
    model = UD2ENet(TINY)
    with torch.no_grad():
        for head in (model.decoder.rotation_head[-1], model.decoder.translation_head[-1]):
            head.weight.normal_(0.0, 0.5)
    return model.eval()


def test_latent_optimization_reaches_a_target_the_decoder_can_make():
    """The target is the source decoded at a known h*, 0.5 |h| from the start: most of the gap must close.

    The test this replaces fitted a stretched copy, which this decoder cannot produce: its output barely
    depends on h_t (the source's and the copy's h_t give deformations 3 mm apart within 1.6 m of deformation),
    so h_t could lower that Chamfer by 7-10% at most and a 5% threshold passed or failed by chance. Here
    Chamfer 0 is reachable; 60 steps measured x0.008 in Chamfer, 1.1 mm left of the 12.5 mm start gap.
    """
    verts, faces = _capsule()
    src = _prepared(verts, faces, network=True)
    model = _perturbed_model()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with torch.no_grad():
        encoded = model.encode(src.inputs)
        h0 = encoded.global_feat  # the start: tgt_inputs below are the source's own
        direction = torch.randn(h0.shape, generator=torch.Generator().manual_seed(1))
        h_star = h0 + 0.5 * h0.norm() * direction / direction.norm()

        def deform(h):
            transforms = model.decode(encoded, h).transforms
            return apply_embedded_deformation(src.verts, src.nodes, *transforms, src.anchors)

        target, start = deform(h_star), deform(h0)
    result = optimize_target_latent(
        model, src.inputs, src.inputs, src.verts, src.nodes, src.anchors, target, steps=60, lr=0.1
    )
    assert result.chamfer_after < 0.05 * result.chamfer_before
    with torch.no_grad():
        reached = deform(result.global_feat)
    gap = float((start - target).norm(dim=1).mean())
    assert gap > 5e-3  # the start is really off (12.5 mm), so the next check can fail
    assert float((reached - target).norm(dim=1).mean()) < 0.2 * gap
    assert len(result.history) == 61 and result.chamfer_after == min(result.history)
    # Weights fixed and without gradient; the returned transforms are those of the returned h_t.
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    assert all(p.grad is None for p in model.parameters())
    with torch.no_grad():
        decoded = model.decode(encoded, result.global_feat).transforms
        initial = model(src.inputs, src.inputs, both_directions=False).transforms_st
    assert torch.allclose(decoded.trans, result.transforms.trans, atol=1e-6)
    deformed = apply_embedded_deformation(src.verts, src.nodes, *initial, src.anchors)  # step 0: the network's own
    assert float(alignment_chamfer(deformed, target)) == pytest.approx(result.chamfer_before, rel=1e-4)


def test_latent_zero_steps_is_the_network_prediction():
    verts, faces = _capsule()
    src = _prepared(verts, faces, network=True)
    model = _perturbed_model()
    result = optimize_target_latent(
        model, src.inputs, src.inputs, src.verts, src.nodes, src.anchors, src.verts, steps=0
    )
    with torch.no_grad():
        expected = model(src.inputs, src.inputs, both_directions=False).transforms_st
    assert result.chamfer_before == result.chamfer_after
    assert torch.allclose(result.transforms.rot, expected.rot, atol=1e-6)
    with pytest.raises(ValueError, match="latent steps"):
        optimize_target_latent(model, src.inputs, src.inputs, src.verts, src.nodes, src.anchors, src.verts, steps=-2)

