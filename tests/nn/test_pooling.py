"""Cluster max pooling: member tables against a loop, pooled values, gradients, bad cluster vectors."""

import inspect

import pytest
import torch
import trimesh

from ud2e.mesh.graclus import graclus_cluster
from ud2e.mesh.graph import mesh_edge_index
from ud2e.nn.pooling import max_pool, member_table


def icosphere_cluster() -> torch.Tensor:
    mesh = trimesh.creation.icosphere(subdivisions=2)
    edge_index = mesh_edge_index(torch.as_tensor(mesh.faces, dtype=torch.long), len(mesh.vertices))
    return graclus_cluster(edge_index, len(mesh.vertices), generator=torch.Generator().manual_seed(0))


def test_member_table_hand_example():
    cluster = torch.tensor([1, 0, 1, 2, 0])
    assert torch.equal(member_table(cluster), torch.tensor([[1, 4], [0, 2], [3, 3]]))


def test_member_table_matches_loop_on_graclus():
    cluster = icosphere_cluster()
    table = member_table(cluster)
    assert table.shape == (int(cluster.max()) + 1, 2)
    for m in range(table.shape[0]):
        members = torch.nonzero(cluster == m).flatten().tolist()
        assert sorted(set(table[m].tolist())) == members


def test_max_pool_matches_loop():
    torch.manual_seed(0)
    cluster = icosphere_cluster()
    feats = torch.randn(cluster.shape[0], 6)
    pooled = max_pool(feats, member_table(cluster))
    expected = torch.stack([feats[cluster == m].max(0).values for m in range(int(cluster.max()) + 1)])
    assert torch.equal(pooled, expected)


def test_max_pool_gradient_goes_to_the_maximum():
    feats = torch.tensor([[1.0, 5.0], [3.0, 2.0], [7.0, 7.5]], requires_grad=True)
    max_pool(feats, member_table(torch.tensor([0, 0, 1]))).sum().backward()
    assert torch.equal(feats.grad, torch.tensor([[0.0, 1.0], [1.0, 0.0], [1.0, 1.0]]))


def test_member_table_of_batch_is_global_pooling():
    batch = torch.tensor([0, 0, 0, 1, 1])
    feats = torch.arange(10.0).reshape(5, 2)
    assert torch.equal(max_pool(feats, member_table(batch, 2)), torch.tensor([[4.0, 5.0], [8.0, 9.0]]))


@pytest.mark.parametrize(
    ("cluster", "num_clusters", "match"),
    [
        (torch.tensor([0, 2, 2]), None, "cluster 1 of 3 has no member"),
        (torch.tensor([0, -1]), None, "must be >= 0"),
        (torch.tensor([0, 3]), 2, "reach 3 but num_clusters=2"),
        (torch.tensor([0.0, 1.0]), None, "int64"),
        (torch.zeros(0, dtype=torch.long), None, "non-empty"),
    ],
)
def test_member_table_rejects(cluster, num_clusters, match):
    with pytest.raises(ValueError, match=match):
        inspect.unwrap(member_table)(cluster, num_clusters)  # the body's own checks, without the hook
