"""Tests of ud2e.core.adapt: fine-tuning a copy of the network on one pair (monotone, non-destructive, effective)."""

import math

import numpy as np
import pytest
import torch
import trimesh

from ud2e.config import GeometryConfig, LossWeights, ModelConfig
from ud2e.core.adapt import adapt_network
from ud2e.core.objective import compute_objective
from ud2e.core.prepare import prepare_batch
from ud2e.deform.embedded import apply_embedded_deformation
from ud2e.losses.chamfer import chamfer_distance
from ud2e.nn.model import UD2ENet

GEOMETRY = GeometryConfig(decimate_to=300)
TINY = ModelConfig(
    channels=(8, 8, 8, 8), global_dim=16, canonical_dim=4, intrinsic_hidden=16, extrinsic_hidden=(16, 16),
    decoder_channels=8, head_hidden=8,
)
WEIGHTS = LossWeights()


def _prepared(verts: np.ndarray, faces: np.ndarray, seed: int):
    return prepare_batch([(verts, faces)], GEOMETRY, generator=torch.Generator().manual_seed(seed),
                         network_prepare=UD2ENet.prepare)


@pytest.fixture(scope="module")
def pair():
    """A capsule and a copy of it bent by 40 degrees about X at its middle."""
    mesh = trimesh.creation.capsule(height=1.2, radius=0.25, count=[12, 12])
    verts = np.asarray(mesh.vertices) - np.asarray(mesh.vertices).mean(axis=0)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    a = math.radians(40.0)
    rot_x = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    bent = verts.copy()
    bent[verts[:, 2] > 0] = verts[verts[:, 2] > 0] @ rot_x.T
    return _prepared(verts, faces, 0), _prepared(bent - bent.mean(axis=0), faces, 1)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return UD2ENet(TINY).eval()


def _deformed(net, src, tgt) -> torch.Tensor:
    with torch.no_grad():
        tf = net(src.inputs, tgt.inputs, both_directions=False).transforms_st
        return apply_embedded_deformation(src.verts, src.nodes, tf.rot, tf.trans, src.anchors)


def _forward_chamfer(net, src, tgt) -> float:
    return float(chamfer_distance(_deformed(net, src, tgt), tgt.verts))


def _vertex_error(net, src, tgt) -> float:
    """Mean distance of each deformed vertex to its own bent copy (the pair shares one vertex order)."""
    return float((_deformed(net, src, tgt) - tgt.verts).norm(dim=1).mean())


def test_adapting_lowers_the_objective_and_the_chamfer(model, pair):
    src, tgt = pair
    result = adapt_network(model, src, tgt, WEIGHTS, steps=40, lr=3e-3)
    assert len(result.history) == 41 and result.history[0] == result.objective_before
    assert result.objective_after == min(result.history)
    # Measured: Chamfer x0.07 and the true vertex error x0.21 (26 -> 5.5 cm on a 1.7 m capsule bent by 40
    # degrees). Requiring most of the gap closed, not any decrease, is what shows adaptation fits the pair.
    assert result.objective_after < 0.3 * result.objective_before
    assert result.chamfer_after < 0.2 * result.chamfer_before
    assert _forward_chamfer(result.model, src, tgt) < 0.2 * _forward_chamfer(model, src, tgt)
    # Chamfer could fall by sliding points along the surface; the bend itself must be followed.
    assert _vertex_error(result.model, src, tgt) < 0.4 * _vertex_error(model, src, tgt)
    with torch.no_grad():  # the returned copy is the best iterate: its objective is the reported one
        again = compute_objective(result.model(src.inputs, tgt.inputs), src, tgt, WEIGHTS, phase="cycle")
    assert float(again["total"]) == pytest.approx(result.objective_after, rel=1e-5)


def test_the_given_model_is_left_untouched(model, pair):
    before = {k: v.clone() for k, v in model.state_dict().items()}
    result = adapt_network(model, *pair, WEIGHTS, steps=3, lr=1e-2)
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    assert any(not torch.equal(before[k], v) for k, v in result.model.state_dict().items())
    assert all(not p.requires_grad for p in result.model.parameters())


def test_zero_steps_returns_an_equal_copy(model, pair):
    result = adapt_network(model, *pair, WEIGHTS, steps=0)
    assert result.history == (result.objective_before,) and result.objective_after == result.objective_before
    assert result.model is not model
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in result.model.state_dict().items())


def test_bad_arguments(model, pair):
    src, tgt = pair
    with pytest.raises(ValueError, match="adapt steps"):
        adapt_network(model, src, tgt, WEIGHTS, steps=-1)
    with pytest.raises(ValueError, match="learning rate"):
        adapt_network(model, src, tgt, WEIGHTS, steps=1, lr=float("nan"))
    mesh = trimesh.creation.icosphere(subdivisions=2)
    two = prepare_batch([(np.asarray(mesh.vertices), np.asarray(mesh.faces))] * 2, GEOMETRY,
                        network_prepare=UD2ENet.prepare)
    with pytest.raises(ValueError, match="one source mesh, got a batch of 2"):
        adapt_network(model, two, two, WEIGHTS, steps=1)
