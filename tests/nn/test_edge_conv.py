"""Factorized EdgeConv against a slow per-edge reference, and the neighbour table against a loop."""

import inspect

import pytest
import torch
import trimesh
from jaxtyping import TypeCheckError
from torch import nn

from ud2e.mesh.graph import mesh_edge_index
from ud2e.nn.edge_conv import EdgeConv, neighbor_table


def icosphere_edges(subdivisions: int = 1) -> tuple[torch.Tensor, int]:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    faces = torch.as_tensor(mesh.faces, dtype=torch.long)
    return mesh_edge_index(faces, len(mesh.vertices)), len(mesh.vertices)


def edge_conv_naive(
    feats: torch.Tensor, edge_index: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, act: bool
) -> torch.Tensor:
    """DGCNN EdgeConv as written: per-edge MLP on [x_i, x_j - x_i] over N(i) and i itself, then max."""
    num_nodes = feats.shape[0]
    loops = torch.arange(num_nodes).repeat(2, 1)
    center, other = torch.cat([edge_index, loops], dim=1)
    message = torch.cat([feats[center], feats[other] - feats[center]], dim=1) @ weight.T + bias
    if act:
        message = nn.functional.leaky_relu(message, 0.2)
    out = torch.full((num_nodes, weight.shape[0]), float("-inf"), dtype=feats.dtype)
    return out.scatter_reduce(0, center[:, None].expand_as(message), message, "amax")


def test_neighbor_table_hand_graph():
    # Path 0 - 1 - 2 and an isolated node 3.
    edge_index = torch.tensor([[1, 0, 1, 2], [0, 1, 2, 1]])
    table = neighbor_table(edge_index, 4)
    expected = torch.tensor([[0, 1, 0], [1, 0, 2], [2, 1, 2], [3, 3, 3]])
    assert torch.equal(table, expected)


def test_neighbor_table_matches_loop():
    edge_index, num_nodes = icosphere_edges(2)
    table = neighbor_table(edge_index, num_nodes)
    degree = torch.bincount(edge_index[0], minlength=num_nodes)
    assert table.shape == (num_nodes, int(degree.max()) + 1)
    for i in range(num_nodes):
        neighbours = edge_index[1][edge_index[0] == i].tolist()
        row = table[i].tolist()
        assert row[0] == i
        assert sorted(row[1 : 1 + len(neighbours)]) == sorted(neighbours)
        assert all(j == i for j in row[1 + len(neighbours) :])


def test_neighbor_table_without_edges():
    table = neighbor_table(torch.zeros(2, 0, dtype=torch.long), 3)
    assert torch.equal(table, torch.arange(3)[:, None])


@pytest.mark.parametrize(
    ("edge_index", "num_nodes", "match"),
    [
        (torch.zeros(3, 4, dtype=torch.long), 5, r"\(2, E\), got \(3, 4\)"),
        (torch.tensor([[0, 5], [5, 0]]), 5, r"\[0, 5\], outside \[0, 5\)"),
        (torch.tensor([[0, 1], [1, 0]]).float(), 5, "int64"),
        (torch.tensor([[0, 1], [1, 0]]), 0, "num_nodes"),
    ],
)
def test_neighbor_table_rejects(edge_index, num_nodes, match):
    unchecked = inspect.unwrap(neighbor_table)  # the body's own checks, for callers without the hook
    with pytest.raises(ValueError, match=match):
        unchecked(edge_index, num_nodes)
    with pytest.raises((ValueError, TypeCheckError)):  # the annotation, under the test-suite hook
        neighbor_table(edge_index, num_nodes)


@pytest.mark.parametrize("act", [True, False])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_factorized_equals_per_edge_reference(act, dtype):
    torch.manual_seed(0)
    edge_index, num_nodes = icosphere_edges(2)
    feats = torch.randn(num_nodes, 5, dtype=dtype)
    weight, bias = torch.randn(7, 10, dtype=dtype), torch.randn(7, dtype=dtype)
    conv = EdgeConv(5, 7, norm=None, act=act).to(dtype)
    conv.load_edge_mlp(weight, bias)
    out = conv(feats, neighbor_table(edge_index, num_nodes))
    expected = edge_conv_naive(feats, edge_index, weight, bias, act)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    torch.testing.assert_close(out, expected, atol=tol, rtol=tol)


def test_gradients_match_reference():
    torch.manual_seed(1)
    edge_index, num_nodes = icosphere_edges(1)
    feats = torch.randn(num_nodes, 4, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(6, 8, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(6, dtype=torch.float64)
    conv = EdgeConv(4, 6, norm=None).double()
    conv.load_edge_mlp(weight.detach(), bias)
    probe = torch.randn(num_nodes, 6, dtype=torch.float64)
    (conv(feats, neighbor_table(edge_index, num_nodes)) * probe).sum().backward()
    grad_fast = feats.grad.clone()
    feats.grad = None
    (edge_conv_naive(feats, edge_index, weight, bias, True) * probe).sum().backward()
    torch.testing.assert_close(grad_fast, feats.grad)
    # center = W_a - W_b and neighbor = W_b, so dL/dcenter = dL/dW_a and dL/dneighbor = dL/dW_a + dL/dW_b.
    w_grad = weight.grad
    torch.testing.assert_close(conv.center.weight.grad, w_grad[:, :4])
    torch.testing.assert_close(conv.neighbor.weight.grad, w_grad[:, :4] + w_grad[:, 4:])


def test_gradcheck():
    torch.manual_seed(2)
    edge_index = torch.tensor([[0, 1, 1, 2, 2, 3, 0, 3], [1, 0, 2, 1, 3, 2, 3, 0]])
    conv = EdgeConv(3, 2, norm=None).double()
    feats = torch.randn(4, 3, dtype=torch.float64, requires_grad=True)
    table = neighbor_table(edge_index, 4)
    assert torch.autograd.gradcheck(lambda x: conv(x, table), (feats,))


def test_batch_norm_after_max_normalizes_over_nodes():
    torch.manual_seed(3)
    edge_index, num_nodes = icosphere_edges(1)
    conv = EdgeConv(3, 8, norm="mesh", act=False).train()
    out = conv(torch.randn(num_nodes, 3) * 5 + 2, neighbor_table(edge_index, num_nodes))
    torch.testing.assert_close(out.mean(0), torch.zeros(8), atol=1e-5, rtol=0)
    torch.testing.assert_close(out.std(0, unbiased=False), torch.ones(8), atol=1e-3, rtol=0)


def test_parameter_count_equals_edge_mlp():
    conv = EdgeConv(16, 32, norm=None)
    assert sum(p.numel() for p in conv.parameters()) == 2 * 16 * 32 + 32


def test_rejects_wrong_widths():
    conv = EdgeConv(3, 4)
    forward = inspect.unwrap(EdgeConv.forward)  # the body's own checks, for callers without the hook
    with pytest.raises(ValueError, match="3 channels"):
        forward(conv, torch.randn(5, 2), torch.zeros(5, 1, dtype=torch.long))
    with pytest.raises(ValueError, match="4 rows but feats has 5"):
        forward(conv, torch.randn(5, 3), torch.zeros(4, 1, dtype=torch.long))
    with pytest.raises(TypeCheckError):  # the annotation, under the test-suite hook
        conv(torch.randn(5, 3), torch.zeros(4, 1, dtype=torch.long))
    with pytest.raises(ValueError, match=r"weight must be \(4, 6\)"):
        conv.load_edge_mlp(torch.zeros(4, 3), torch.zeros(4))


def test_batch_vector_normalizes_each_mesh_on_its_own():
    torch.manual_seed(4)
    edge_index, num_nodes = icosphere_edges(1)
    table = neighbor_table(edge_index, num_nodes)
    conv = EdgeConv(3, 5).train()
    a, b = torch.randn(num_nodes, 3), torch.randn(num_nodes, 3) * 4 + 1
    packed_table = torch.cat([table, table + num_nodes])  # two disjoint copies of the graph
    batch = torch.arange(2).repeat_interleave(num_nodes)
    out = conv(torch.cat([a, b]), packed_table, batch)
    torch.testing.assert_close(out, torch.cat([conv(a, table), conv(b, table)]), atol=1e-5, rtol=1e-5)
