"""Tests for ud2e.deform.embedded: eq. 1, v' = sum_k w_k (R_k (v - g_k) + g_k + t_k)."""

import inspect

import pytest
import torch
import trimesh

from ud2e.deform.assignment import Anchors, trace_propagation_anchors
from ud2e.deform.embedded import (
    NodeTransforms,
    apply_embedded_deformation,
    identity_transforms,
    node_affine_maps,
)
from ud2e.deform.rotation import rotation_6d_to_matrix


def _graph_and_vertices(num_verts: int, seed: int, dtype=torch.float64):
    """Icosphere-1 deformation graph (42 nodes) with vertices scattered around random home nodes."""
    mesh = trimesh.creation.icosphere(subdivisions=1)
    nodes = torch.tensor(mesh.vertices, dtype=dtype)
    e = torch.tensor(mesh.edges_unique, dtype=torch.long).T
    edge_index = torch.cat([e, e.flip(0)], dim=1)
    gen = torch.Generator().manual_seed(seed)
    home = torch.randint(0, nodes.shape[0], (num_verts,), generator=gen)
    verts = nodes[home] + 0.1 * torch.randn(num_verts, 3, generator=gen, dtype=dtype)
    return verts, nodes, trace_propagation_anchors(verts, home, nodes, edge_index), gen


def _random_transforms(num_nodes: int, gen: torch.Generator, dtype=torch.float64) -> NodeTransforms:
    rot = rotation_6d_to_matrix(torch.randn(num_nodes, 6, generator=gen, dtype=dtype))
    return NodeTransforms(rot, 0.3 * torch.randn(num_nodes, 3, generator=gen, dtype=dtype))


def _naive_deformation(verts, nodes, rot, trans, anchors):
    out = torch.zeros_like(verts)
    for v in range(verts.shape[0]):
        for k in range(anchors.index.shape[1]):
            n = int(anchors.index[v, k])
            out[v] += anchors.weight[v, k] * (rot[n] @ (verts[v] - nodes[n]) + nodes[n] + trans[n])
    return out


def test_identity_transforms_leave_vertices_unchanged():
    verts, nodes, anchors, _ = _graph_and_vertices(300, seed=0, dtype=torch.float32)
    transforms = identity_transforms(nodes.shape[0])
    assert transforms.rot.shape == (42, 3, 3) and transforms.trans.shape == (42, 3)
    out = apply_embedded_deformation(verts, nodes, transforms.rot, transforms.trans, anchors)
    assert out.dtype == torch.float32
    assert torch.allclose(out, verts, atol=1e-6, rtol=0)


def test_one_global_rigid_motion_moves_every_vertex_rigidly():
    verts, nodes, anchors, gen = _graph_and_vertices(300, seed=1)
    rot = rotation_6d_to_matrix(torch.randn(6, generator=gen, dtype=torch.float64))
    offset = torch.tensor([0.4, -1.2, 2.0], dtype=torch.float64)
    # R (v - g) + g + t = R v + T  <=>  t = T + R g - g
    trans = offset + nodes @ rot.T - nodes
    out = apply_embedded_deformation(verts, nodes, rot.expand(42, 3, 3), trans, anchors)
    assert torch.allclose(out, verts @ rot.T + offset, atol=1e-12)


def test_matches_naive_loop_on_random_transforms():
    verts, nodes, anchors, gen = _graph_and_vertices(60, seed=2)
    rot, trans = _random_transforms(42, gen)
    out = apply_embedded_deformation(verts, nodes, rot, trans, anchors)
    assert torch.allclose(out, _naive_deformation(verts, nodes, rot, trans, anchors), atol=1e-12)


def test_float32_inputs_match_float64():
    verts, nodes, anchors, gen = _graph_and_vertices(100, seed=3)
    rot, trans = _random_transforms(42, gen)
    ref = apply_embedded_deformation(verts, nodes, rot, trans, anchors)
    out = apply_embedded_deformation(verts.float(), nodes.float(), rot.float(), trans.float(), anchors)
    assert out.dtype == torch.float32 and torch.allclose(out.double(), ref, atol=1e-5)


def test_node_affine_maps_hand_value():
    # 90 degrees about z, node at (1, 0, 0), t = (0, 0, 2): x -> R (x - g) + g + t.
    rot = torch.tensor([[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    affine = node_affine_maps(torch.tensor([[1.0, 0.0, 0.0]]), rot, torch.tensor([[0.0, 0.0, 2.0]]))
    assert torch.allclose(affine[0, :, 3], torch.tensor([1.0, -1.0, 2.0]))
    point = torch.tensor([2.0, 0.0, 0.0, 1.0])
    assert torch.allclose(affine[0] @ point, torch.tensor([1.0, 1.0, 2.0]))  # R (1,0,0) + g + t


def test_packed_batch_equals_separate_meshes():
    verts_a, nodes_a, anchors_a, gen = _graph_and_vertices(50, seed=4)
    verts_b, nodes_b, anchors_b, _ = _graph_and_vertices(70, seed=5)
    rot_a, trans_a = _random_transforms(42, gen)
    rot_b, trans_b = _random_transforms(42, gen)
    packed = Anchors(
        torch.cat([anchors_a.index, anchors_b.index + 42]), torch.cat([anchors_a.weight, anchors_b.weight])
    )
    out = apply_embedded_deformation(
        torch.cat([verts_a, verts_b]), torch.cat([nodes_a, nodes_b]), torch.cat([rot_a, rot_b]),
        torch.cat([trans_a, trans_b]), packed,
    )
    assert torch.allclose(out[:50], apply_embedded_deformation(verts_a, nodes_a, rot_a, trans_a, anchors_a))
    assert torch.allclose(out[50:], apply_embedded_deformation(verts_b, nodes_b, rot_b, trans_b, anchors_b))


def test_gradcheck_float64_in_rot_trans_verts_and_nodes():
    verts, nodes, anchors, gen = _graph_and_vertices(8, seed=6)
    rot, trans = _random_transforms(42, gen)
    inputs = tuple(x.clone().requires_grad_(True) for x in (verts, nodes, rot, trans))
    assert torch.autograd.gradcheck(lambda v, g, r, t: apply_embedded_deformation(v, g, r, t, anchors), inputs)


def test_gradgradcheck_float64_through_the_custom_backward():
    verts, nodes, anchors, gen = _graph_and_vertices(5, seed=9)
    rot, trans = _random_transforms(42, gen)
    inputs = tuple(x.clone().requires_grad_(True) for x in (rot, trans))
    assert torch.autograd.gradgradcheck(lambda r, t: apply_embedded_deformation(verts, nodes, r, t, anchors), inputs)


def test_learnable_weights_get_gradients_and_the_same_node_gradients():
    verts, nodes, anchors, gen = _graph_and_vertices(30, seed=10)
    rot, trans = _random_transforms(42, gen)
    upstream = torch.randn(30, 3, generator=gen, dtype=torch.float64)
    grads = []
    for learn in (False, True):
        r, t = rot.clone().requires_grad_(True), trans.clone().requires_grad_(True)
        w = anchors.weight.clone().requires_grad_(learn)
        apply_embedded_deformation(verts, nodes, r, t, Anchors(anchors.index, w)).backward(upstream)
        grads.append((r.grad, t.grad, w.grad))
    assert torch.allclose(grads[0][0], grads[1][0]) and torch.allclose(grads[0][1], grads[1][1])
    assert grads[0][2] is None and grads[1][2] is not None
    # d v'_v / d w_vk = A_k [v; 1]: the per-slot deformed position.
    r_idx = anchors.index
    per_slot = (rot[r_idx] @ (verts[:, None] - nodes[r_idx])[..., None])[..., 0] + nodes[r_idx] + trans[r_idx]
    assert torch.allclose(grads[1][2], (per_slot * upstream[:, None]).sum(-1))


def test_empty_vertex_set():
    _, nodes, anchors, _ = _graph_and_vertices(1, seed=7)
    empty = Anchors(anchors.index[:0], anchors.weight[:0])
    transforms = identity_transforms(42, dtype=torch.float64)
    out = apply_embedded_deformation(torch.zeros(0, 3, dtype=torch.float64), nodes, *transforms, empty)
    assert out.shape == (0, 3)


def test_bad_shapes_raise_value_error():
    verts, nodes, anchors, _ = _graph_and_vertices(10, seed=8)
    rot, trans = identity_transforms(42, dtype=torch.float64)
    short = Anchors(anchors.index[:9], anchors.weight[:9])
    with pytest.raises(ValueError, match=r"anchors must be \(V=10, K\), got index \(9, 7\)"):
        apply_embedded_deformation(verts, nodes, rot, trans, short)
    with pytest.raises(ValueError, match=r"anchors must be \(V=10, K\)"):
        apply_embedded_deformation(verts, nodes, rot, trans, Anchors(anchors.index, anchors.weight[:, :3]))
    out_of_range = anchors.index.clone()
    out_of_range[3, 1] = 42
    with pytest.raises(ValueError, match=r"anchor indices must lie in \[0, 42\), got \[\d+, 42\]"):
        apply_embedded_deformation(verts, nodes, rot, trans, Anchors(out_of_range, anchors.weight))
    unchecked = inspect.unwrap(apply_embedded_deformation)  # below: caught by the annotations under the test hook
    with pytest.raises(ValueError, match=r"rot must be \(N=42, 3, 3\), got \(41, 3, 3\)"):
        unchecked(verts, nodes, rot[:41], trans, anchors)
    with pytest.raises(ValueError, match=r"verts must be \(V, 3\), got \(10, 2\)"):
        unchecked(verts[:, :2], nodes, rot, trans, anchors)
    with pytest.raises((TypeError, ValueError), match="trans"):
        apply_embedded_deformation(verts, nodes, rot, trans[:, :2], anchors)
    with pytest.raises(ValueError, match="num_nodes must be >= 0"):
        identity_transforms(-1)
