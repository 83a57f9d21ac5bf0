"""Tests for ud2e.losses.laplacian: uniform Laplacian coordinates and the change of their norms (3D-CODED)."""

import inspect
import math

import pytest
import torch
import trimesh
from jaxtyping import TypeCheckError

from ud2e.losses.laplacian import laplacian_loss, uniform_laplacian


def mesh_edges(faces):
    """Both directions of every face edge, without duplicates (a test-local stand-in for mesh_edge_index)."""
    faces = torch.as_tensor(faces, dtype=torch.long)
    pairs = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return torch.unique(torch.cat([pairs, pairs.flip(1)]), dim=0).T.contiguous()


def icosphere(subdivisions=1):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    return torch.tensor(mesh.vertices, dtype=torch.float64), mesh_edges(mesh.faces)


def hexagon_fan():
    """A regular hexagon of unit radius around a centre vertex 0, six triangles."""
    ring = [[math.cos(k * math.pi / 3), math.sin(k * math.pi / 3), 0.0] for k in range(6)]
    verts = torch.tensor([[0.0, 0.0, 0.0], *ring], dtype=torch.float64)
    faces = [[0, 1 + k, 1 + (k + 1) % 6] for k in range(6)]
    return verts, mesh_edges(faces)


def laplacian_dense(verts, edge_index):
    """Dense reference: adjacency matrix filled by a loop, delta = v - A v / deg (0 for isolated vertices)."""
    n = len(verts)
    adjacency = torch.zeros(n, n, dtype=verts.dtype)
    for i, j in edge_index.T.tolist():
        adjacency[i, j] = 1.0
    degree = adjacency.sum(dim=1, keepdim=True)
    delta = verts - adjacency @ verts / degree.clamp(min=1)
    return torch.where(degree > 0, delta, torch.zeros_like(delta))


def test_hexagon_fan_by_hand():
    verts, edges = hexagon_fan()
    delta = uniform_laplacian(verts, edges)
    assert delta.shape == (7, 3) and delta.dtype == torch.float64
    # Centre: minus the mean of the ring, which is 0. Ring vertex p: neighbours 0, and its two ring neighbours,
    # which sum to 2 cos(60 deg) p = p, so delta = p - p / 3 = 2/3 p.
    torch.testing.assert_close(delta[0], torch.zeros(3, dtype=torch.float64))
    torch.testing.assert_close(delta[1:], 2.0 / 3.0 * verts[1:])
    # Lift the centre by h: the centre's delta goes from 0 to (0, 0, h), each ring vertex's from 2/3 p (norm
    # 2/3) to 2/3 p - (0, 0, h/3), of norm sqrt(4/9 + h^2/9).
    h = 0.3
    lifted = verts.clone()
    lifted[0, 2] = h
    loss = laplacian_loss(lifted, verts, edges)
    assert loss.shape == ()
    assert loss.item() == pytest.approx((h + 6 * (math.sqrt(4 / 9 + h**2 / 9) - 2 / 3)) / 7, rel=1e-12)


def test_matches_dense_reference():
    verts, edges = icosphere(1)
    deformed = verts + 0.1 * torch.randn(verts.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    torch.testing.assert_close(uniform_laplacian(deformed, edges), laplacian_dense(deformed, edges))
    norms = [laplacian_dense(v, edges).norm(dim=1) for v in (deformed, verts)]
    expected = (norms[0] - norms[1]).abs().mean()
    torch.testing.assert_close(laplacian_loss(deformed, verts, edges), expected)


def test_translation_gives_zero():
    verts, edges = icosphere(1)
    moved = verts + torch.tensor([1.5, -0.2, 3.0], dtype=torch.float64)
    assert laplacian_loss(moved, verts, edges).item() < 1e-14  # L1 of rounding errors


def test_rotation_gives_zero():
    # The squared difference of Laplacian coordinates penalized a rotated limb; the norm difference does not.
    verts, edges = icosphere(1)
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64))
    rotation = q * torch.sign(torch.diagonal(r))
    assert laplacian_loss(verts @ rotation.T, verts, edges).item() < 1e-14
    assert uniform_laplacian(verts @ rotation.T, edges).sub(uniform_laplacian(verts, edges)).abs().max() > 0.1


def test_isolated_vertex_has_zero_laplacian():
    verts, edges = hexagon_fan()
    verts = torch.cat([verts, torch.tensor([[5.0, 5.0, 5.0]], dtype=torch.float64)])
    delta = uniform_laplacian(verts, edges)
    torch.testing.assert_close(delta[7], torch.zeros(3, dtype=torch.float64))


def test_gradcheck():
    verts, edges = hexagon_fan()
    deformed = (verts + 0.1 * torch.randn(verts.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64))
    deformed.requires_grad_()
    assert torch.autograd.gradcheck(lambda d: laplacian_loss(d, verts, edges), (deformed,))


def test_batched_is_mean_of_per_mesh():
    gen = torch.Generator().manual_seed(2)
    meshes = [hexagon_fan(), icosphere(1)]
    deformed = [v + 0.1 * torch.randn(v.shape, generator=gen, dtype=torch.float64) for v, _ in meshes]
    edge_index = torch.cat([meshes[0][1], meshes[1][1] + len(meshes[0][0])], dim=1)
    batch = torch.repeat_interleave(torch.arange(2), torch.tensor([len(v) for v, _ in meshes]))
    rest = torch.cat([v for v, _ in meshes])
    batched = laplacian_loss(torch.cat(deformed), rest, edge_index, batch)
    per_mesh = torch.stack([laplacian_loss(d, v, e) for d, (v, e) in zip(deformed, meshes)]).mean()
    torch.testing.assert_close(batched, per_mesh)


def test_bad_inputs():
    verts, edges = hexagon_fan()
    with pytest.raises(TypeCheckError):  # the annotation, checked under the test-suite hook
        laplacian_loss(verts, verts[:5], edges)
    unchecked = inspect.unwrap(laplacian_loss)  # the body's own checks, for callers without the hook
    with pytest.raises(ValueError, match=r"rest must match deformed \(7, 3\), got \(5, 3\)"):
        unchecked(verts, verts[:5], edges)
    with pytest.raises(ValueError, match=r"verts must be \(V, 3\), got \(7, 2\)"):
        inspect.unwrap(uniform_laplacian)(verts[:, :2], edges)
    with pytest.raises(ValueError, match=r"edge_index must index 0..6, got values in \[-1, 6\]"):
        uniform_laplacian(verts, torch.tensor([[-1, 6], [6, -1]]))
    with pytest.raises(ValueError, match="edge_index is empty"):
        laplacian_loss(verts, verts, torch.zeros(2, 0, dtype=torch.long))
    with pytest.raises(ValueError, match="edge_index must be an integer tensor"):
        inspect.unwrap(uniform_laplacian)(verts, edges.double())
    with pytest.raises(ValueError, match="joining different meshes"):
        laplacian_loss(verts, verts, edges, torch.tensor([0, 0, 0, 0, 1, 1, 1]))
