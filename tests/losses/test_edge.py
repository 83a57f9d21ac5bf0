"""Tests for ud2e.losses.edge: mean relative change of edge lengths, |l'/l - 1| (3D-CODED's form)."""

import inspect
import math

import pytest
import torch
import trimesh
from jaxtyping import TypeCheckError

from ud2e.losses.edge import edge_length_loss


def mesh_edges(faces):
    """Both directions of every face edge, without duplicates (a test-local stand-in for mesh_edge_index)."""
    faces = torch.as_tensor(faces, dtype=torch.long)
    pairs = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return torch.unique(torch.cat([pairs, pairs.flip(1)]), dim=0).T.contiguous()


def icosphere(subdivisions=1):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    return torch.tensor(mesh.vertices, dtype=torch.float64), mesh_edges(mesh.faces)


def random_rotation(seed):
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r))
    return q if torch.det(q) > 0 else -q


def edge_naive(deformed, rest, edge_index):
    total = 0.0
    for i, j in edge_index.T.tolist():
        new_length = math.dist(deformed[i].tolist(), deformed[j].tolist())
        old_length = math.dist(rest[i].tolist(), rest[j].tolist())
        total += abs(new_length / old_length - 1.0)
    return total / edge_index.shape[1]


TRIANGLE = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=torch.float64)
TRIANGLE_EDGES = mesh_edges([[0, 1, 2]])


def test_shape_dtype_and_hand_value():
    stretched = TRIANGLE * torch.tensor([2.0, 1.0, 1.0], dtype=torch.float64)
    loss = edge_length_loss(stretched, TRIANGLE, TRIANGLE_EDGES)
    assert loss.shape == () and loss.dtype == torch.float64
    # Edge 0-1: 1 -> 2; edge 0-2: 1 -> 1; edge 1-2: sqrt 2 -> sqrt 5.
    expected = (1.0 + 0.0 + (math.sqrt(5) / math.sqrt(2) - 1.0)) / 3
    assert loss.item() == pytest.approx(expected, rel=1e-12)


def test_one_direction_gives_the_same_mean():
    stretched = TRIANGLE * torch.tensor([2.0, 1.0, 1.0], dtype=torch.float64)
    one_way = TRIANGLE_EDGES[:, TRIANGLE_EDGES[0] < TRIANGLE_EDGES[1]]
    torch.testing.assert_close(
        edge_length_loss(stretched, TRIANGLE, one_way), edge_length_loss(stretched, TRIANGLE, TRIANGLE_EDGES)
    )


def test_matches_naive_reference():
    verts, edges = icosphere(1)
    deformed = verts + 0.1 * torch.randn(verts.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    expected = edge_naive(deformed, verts, edges)
    assert edge_length_loss(deformed, verts, edges).item() == pytest.approx(expected, rel=1e-12)


def test_rigid_motion_gives_zero():
    verts, edges = icosphere(1)
    moved = verts @ random_rotation(1).T + torch.tensor([0.3, -2.0, 5.0], dtype=torch.float64)
    assert edge_length_loss(moved, verts, edges).item() < 1e-14  # L1 of rounding errors


def test_same_value_in_any_unit():
    verts, edges = icosphere(1)
    deformed = verts + 0.1 * torch.randn(verts.shape, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    metres = edge_length_loss(deformed, verts, edges)
    millimetres = edge_length_loss(1000 * deformed, 1000 * verts, edges)
    assert millimetres.item() == pytest.approx(metres.item(), rel=1e-12)


def test_zero_length_rest_edge_counts_as_unchanged():
    rest = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=torch.float64)
    deformed = rest.clone()
    deformed[1, 0] = 0.5
    loss = edge_length_loss(deformed, rest, TRIANGLE_EDGES)
    # Edge 0-1 has no rest length (ratio 1); edge 0-2 unchanged; edge 1-2: 1 -> sqrt(1.25).
    assert loss.item() == pytest.approx((math.sqrt(1.25) - 1.0) / 3, rel=1e-12)


def test_gradcheck():
    gen = torch.Generator().manual_seed(2)
    deformed = (TRIANGLE + 0.2 * torch.randn(3, 3, generator=gen, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(lambda d: edge_length_loss(d, TRIANGLE, TRIANGLE_EDGES), (deformed,))


def test_collapsed_edge_has_finite_gradient():
    deformed = TRIANGLE.clone()
    deformed[1] = deformed[0]
    deformed.requires_grad_()
    (grad,) = torch.autograd.grad(edge_length_loss(deformed, TRIANGLE, TRIANGLE_EDGES), deformed)
    assert torch.isfinite(grad).all()


def test_batched_is_mean_of_per_mesh():
    gen = torch.Generator().manual_seed(3)
    sphere, sphere_edges = icosphere(1)
    meshes = [(TRIANGLE, TRIANGLE_EDGES), (sphere, sphere_edges)]
    deformed = [v + 0.1 * torch.randn(v.shape, generator=gen, dtype=torch.float64) for v, _ in meshes]
    offsets = [0, len(TRIANGLE)]
    edge_index = torch.cat([e + o for (_, e), o in zip(meshes, offsets)], dim=1)
    batch = torch.repeat_interleave(torch.arange(2), torch.tensor([len(v) for v, _ in meshes]))
    batched = edge_length_loss(torch.cat(deformed), torch.cat([v for v, _ in meshes]), edge_index, batch)
    per_mesh = sum(edge_naive(d, v, e) for d, (v, e) in zip(deformed, meshes)) / 2
    assert batched.item() == pytest.approx(per_mesh, rel=1e-12)


def test_bad_inputs():
    with pytest.raises(TypeCheckError):  # the annotation, checked under the test-suite hook
        edge_length_loss(TRIANGLE, TRIANGLE, TRIANGLE_EDGES.T.contiguous())
    unchecked = inspect.unwrap(edge_length_loss)  # the body's own checks, for callers without the hook
    with pytest.raises(ValueError, match=r"edge_index must be \(2, E\), got \(6, 2\)"):
        unchecked(TRIANGLE, TRIANGLE, TRIANGLE_EDGES.T.contiguous())
    with pytest.raises(ValueError, match=r"rest must match deformed \(3, 3\), got \(4, 3\)"):
        unchecked(TRIANGLE, torch.zeros(4, 3, dtype=torch.float64), TRIANGLE_EDGES)
    with pytest.raises(ValueError, match=r"edge_index must index 0..2, got values in \[0, 3\]"):
        edge_length_loss(TRIANGLE, TRIANGLE, torch.tensor([[0, 3], [3, 0]]))
    with pytest.raises(ValueError, match="edge_index is empty"):
        edge_length_loss(TRIANGLE, TRIANGLE, torch.zeros(2, 0, dtype=torch.long))
    with pytest.raises(ValueError, match="joining different meshes"):
        edge_length_loss(TRIANGLE, TRIANGLE, TRIANGLE_EDGES, torch.tensor([0, 0, 1]))
    with pytest.raises(ValueError, match=r"meshes \[1\] of the batch have no edges"):
        edge_length_loss(TRIANGLE, TRIANGLE, torch.tensor([[0, 1], [1, 0]]), torch.tensor([0, 0, 1]))
    with pytest.raises(ValueError, match="deformed is empty"):
        edge_length_loss(torch.zeros(0, 3), torch.zeros(0, 3), TRIANGLE_EDGES)
