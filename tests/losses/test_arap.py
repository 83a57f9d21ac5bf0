"""Tests for ud2e.losses.arap: eq. 2 on a deformation graph."""

import inspect
import math

import pytest
import torch
import trimesh
from jaxtyping import TypeCheckError

from ud2e.losses.arap import arap_loss


def graph_edges(faces):
    """Both directions of every face edge, without duplicates."""
    faces = torch.as_tensor(faces, dtype=torch.long)
    pairs = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return torch.unique(torch.cat([pairs, pairs.flip(1)]), dim=0).T.contiguous()


def sphere_graph():
    mesh = trimesh.creation.icosphere(subdivisions=1)
    return torch.tensor(mesh.vertices, dtype=torch.float64), graph_edges(mesh.faces)


def random_rotations(n, seed):
    gen = torch.Generator().manual_seed(seed)
    q, r = torch.linalg.qr(torch.randn(n, 3, 3, generator=gen, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r, dim1=-2, dim2=-1)).unsqueeze(-2)
    return q * torch.sign(torch.det(q)).view(n, 1, 1)


def rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def arap_loop(nodes, rot, trans, edge_index, squared=False):
    """Eq. 2 written out edge by edge."""
    total = 0.0
    for i, j in edge_index.T.tolist():
        r = rot[i] @ (nodes[j] - nodes[i]) + nodes[i] + trans[i] - (nodes[j] + trans[j])
        total += float(r @ r) if squared else float(torch.linalg.norm(r))
    return total / edge_index.shape[1]


TWO_NODES = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
TWO_EDGES = torch.tensor([[0, 1], [1, 0]])


def test_shape_dtype_and_hand_values():
    rot = torch.stack([rot_z(math.pi / 2), torch.eye(3, dtype=torch.float64)])
    trans = torch.zeros(2, 3, dtype=torch.float64)
    loss = arap_loss(TWO_NODES, rot, trans, TWO_EDGES)
    assert loss.shape == () and loss.dtype == torch.float64
    # r_01 = R_0 (1,0,0) - (1,0,0) = (-1, 1, 0), |r_01| = sqrt 2; r_10 = 0.
    assert loss.item() == pytest.approx(math.sqrt(2) / 2, abs=1e-6)
    assert arap_loss(TWO_NODES, rot, trans, TWO_EDGES, squared=True).item() == pytest.approx(1.0, rel=1e-12)
    # A translation of node 0 alone: r_01 = t_0, r_10 = -t_0.
    trans = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    identity = torch.eye(3, dtype=torch.float64).expand(2, 3, 3)
    assert arap_loss(TWO_NODES, identity, trans, TWO_EDGES).item() == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("squared", [False, True])
def test_matches_loop_reference(squared):
    nodes, edges = sphere_graph()
    rot = random_rotations(len(nodes), 0)
    trans = 0.1 * torch.randn(nodes.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    loss = arap_loss(nodes, rot, trans, edges, squared=squared)
    assert loss.item() == pytest.approx(arap_loop(nodes, rot, trans, edges, squared), rel=1e-9, abs=1e-6)


def test_rigid_motion_of_whole_graph_gives_zero():
    nodes, edges = sphere_graph()
    rotation = random_rotations(1, 2)[0]
    shift = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    rot = rotation.expand(len(nodes), 3, 3)
    trans = nodes @ rotation.T + shift - nodes  # g_i + t_i = R g_i + T
    assert arap_loss(nodes, rot, trans, edges).item() < 1e-12
    identity = torch.eye(3, dtype=torch.float64).expand(len(nodes), 3, 3)
    assert arap_loss(nodes, identity, torch.zeros_like(nodes), edges).item() == 0.0


def test_gradient_is_finite_and_zero_at_identity():
    nodes, edges = sphere_graph()
    rot = torch.eye(3, dtype=torch.float64).repeat(len(nodes), 1, 1).requires_grad_()
    trans = torch.zeros_like(nodes, requires_grad=True)
    grads = torch.autograd.grad(arap_loss(nodes, rot, trans, edges), (rot, trans))
    assert all(bool(torch.isfinite(g).all()) and torch.count_nonzero(g) == 0 for g in grads)
    # One node moved: its edges have residuals, every other edge has r = 0 exactly (where |r| has no
    # derivative); the gradient stays finite everywhere and is nonzero only at the moved node and its neighbours.
    moved = torch.zeros_like(nodes)
    moved[0] = torch.tensor([0.1, -0.2, 0.05], dtype=torch.float64)
    trans = moved.requires_grad_()
    grads = torch.autograd.grad(arap_loss(nodes, rot, trans, edges), (rot, trans))
    assert all(bool(torch.isfinite(g).all()) for g in grads)
    touched = torch.unique(edges[:, (edges == 0).any(dim=0)])
    assert set(torch.nonzero(grads[1].abs().sum(dim=1)).flatten().tolist()) == set(touched.tolist())
    for small in (1e-8, 1e-20):  # residuals far below sqrt(eps): no overflow, no 0 / 0
        trans = (small * moved).requires_grad_()
        grads = torch.autograd.grad(arap_loss(nodes, rot, trans, edges), (rot, trans))
        assert all(bool(torch.isfinite(g).all()) for g in grads)


@pytest.mark.parametrize("squared", [False, True])
def test_gradcheck(squared):
    gen = torch.Generator().manual_seed(3)
    nodes = torch.randn(4, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    rot = torch.randn(4, 3, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    trans = torch.randn(4, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    edges = graph_edges([[0, 1, 2], [0, 2, 3]])
    func = lambda n, r, t: arap_loss(n, r, t, edges, squared=squared)  # noqa: E731
    assert torch.autograd.gradcheck(func, (nodes, rot, trans))


def test_batched_is_mean_of_per_mesh():
    sphere, sphere_edges = sphere_graph()
    graphs = [(TWO_NODES, TWO_EDGES), (sphere, sphere_edges)]
    sizes = [len(n) for n, _ in graphs]
    nodes = torch.cat([n for n, _ in graphs])
    rot = random_rotations(len(nodes), 4)
    trans = 0.2 * torch.randn(nodes.shape, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    edge_index = torch.cat([TWO_EDGES, sphere_edges + sizes[0]], dim=1)
    batch = torch.repeat_interleave(torch.arange(2), torch.tensor(sizes))
    batched = arap_loss(nodes, rot, trans, edge_index, batch)
    per_mesh = (
        arap_loss(nodes[:2], rot[:2], trans[:2], TWO_EDGES)
        + arap_loss(nodes[2:], rot[2:], trans[2:], sphere_edges)
    ) / 2
    torch.testing.assert_close(batched, per_mesh)


def test_bad_inputs():
    rot = torch.eye(3, dtype=torch.float64).expand(2, 3, 3)
    trans = torch.zeros(2, 3, dtype=torch.float64)
    with pytest.raises(TypeCheckError):  # the annotation, checked under the test-suite hook
        arap_loss(TWO_NODES, rot[:1], trans, TWO_EDGES)
    unchecked = inspect.unwrap(arap_loss)  # the body's own checks, for callers without the hook
    with pytest.raises(ValueError, match=r"rot must be \(2, 3, 3\), got \(1, 3, 3\)"):
        unchecked(TWO_NODES, rot[:1], trans, TWO_EDGES)
    with pytest.raises(ValueError, match=r"trans must be \(2, 3\), got \(2, 4\)"):
        unchecked(TWO_NODES, rot, torch.zeros(2, 4, dtype=torch.float64), TWO_EDGES)
    with pytest.raises(ValueError, match="eps must be a positive finite number"):
        arap_loss(TWO_NODES, rot, trans, TWO_EDGES, eps=0.0)
    with pytest.raises(ValueError, match=r"edge_index must index 0..1, got values in \[0, 2\]"):
        arap_loss(TWO_NODES, rot, trans, torch.tensor([[0, 2], [2, 0]]))
    with pytest.raises(ValueError, match="same dtype"):
        arap_loss(TWO_NODES, rot.float(), trans, TWO_EDGES)
    with pytest.raises(ValueError, match="nodes is empty"):
        arap_loss(torch.zeros(0, 3), torch.zeros(0, 3, 3), torch.zeros(0, 3), TWO_EDGES)
