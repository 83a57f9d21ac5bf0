"""Mesh encoder E_g, global encoder E_p and the EI-AE on small real hierarchies."""

import inspect

import pytest
import torch
import trimesh
from torch import nn

from ud2e.mesh.graph import batch_graphs, mesh_edge_index
from ud2e.mesh.hierarchy import build_hierarchy
from ud2e.nn.edge_conv import neighbor_table
from ud2e.nn.ei_autoencoder import ExtrinsicIntrinsicAutoencoder
from ud2e.nn.encoders import MLP, GlobalEncoder, MeshEncoder, ResidualEdgeBlock, mlp
from ud2e.nn.norm import MeshNorm, make_norm
from ud2e.nn.pooling import member_table


def sphere(subdivisions: int) -> tuple[torch.Tensor, torch.Tensor]:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    verts = torch.as_tensor(mesh.vertices, dtype=torch.float32)
    return verts, mesh_edge_index(torch.as_tensor(mesh.faces, dtype=torch.long), len(verts))


def tables(subdivisions=(2, 1), levels=4):
    verts, edge_index, batch = batch_graphs(*zip(*(sphere(s) for s in subdivisions)))
    hier = build_hierarchy(verts, edge_index, levels=levels, batch=batch, generator=torch.Generator().manual_seed(0))
    neighbors = [neighbor_table(lv.edge_index, lv.verts.shape[0]) for lv in hier.levels]
    members = [member_table(c, hier.levels[i + 1].verts.shape[0]) for i, c in enumerate(hier.clusters)]
    return hier, neighbors, members


def test_mlp_layers():
    plain = mlp([4, 8, 2], last_plain=True)
    assert isinstance(plain, MLP)
    assert [type(m) for m in plain] == [nn.Linear, MeshNorm, nn.ReLU, nn.Linear]
    assert [type(m) for m in mlp([4, 2], last_plain=False)] == [nn.Linear, MeshNorm, nn.ReLU]
    # The index names of the nn.Sequential it replaced, so that old checkpoints load.
    assert list(plain.state_dict()) == ["0.weight", "0.bias", "1.weight", "1.bias", "3.weight", "3.bias"]
    with pytest.raises(ValueError, match=r"got \(4,\)"):
        mlp([4], last_plain=True)
    layer = mlp([4, 8, 2], last_plain=True, norm="layer")
    assert [type(m) for m in layer] == [nn.Linear, nn.LayerNorm, nn.ReLU, nn.Linear]
    assert list(layer.state_dict()) == list(plain.state_dict())


def test_mesh_norm_erases_a_per_mesh_offset_and_layer_norm_keeps_it():
    """Why the layers after a concatenated global feature use LayerNorm: W_h h is constant over a mesh's nodes."""
    torch.manual_seed(6)
    feats, offset = torch.randn(6, 5), torch.randn(5)
    mesh, layer = make_norm("mesh", 5), make_norm("layer", 5)
    torch.testing.assert_close(mesh(feats + offset), mesh(feats))
    assert not torch.allclose(layer(feats + offset), layer(feats))
    with pytest.raises(ValueError, match="norm must be one of .* got 'batch'"):
        inspect.unwrap(make_norm)("batch", 5)


def test_residual_block_is_two_convs_plus_projection():
    torch.manual_seed(0)
    _, neighbors, _ = tables()
    block = ResidualEdgeBlock(3, 8).eval()
    x = torch.randn(neighbors[0].shape[0], 3)
    expected = block.conv2(block.conv1(x, neighbors[0]), neighbors[0]) + x @ block.proj.weight.T
    torch.testing.assert_close(block(x, neighbors[0]), expected)
    assert isinstance(ResidualEdgeBlock(8, 8).proj, nn.Identity)


def test_mesh_encoder_outputs_coarsest_level():
    hier, neighbors, members = tables()
    encoder = MeshEncoder(3, (8, 16, 24, 32))
    feats = encoder(hier.levels[0].verts, neighbors, members)
    assert feats.shape == (hier.graph.verts.shape[0], 32)
    assert torch.isfinite(feats).all()
    with pytest.raises(ValueError, match="4 levels; got 3 neighbour tables and 3 member tables"):
        encoder(hier.levels[0].verts, neighbors[:3], members)
    with pytest.raises(ValueError, match="4 levels; got 3 batch vectors"):
        encoder(hier.levels[0].verts, neighbors, members, [level.batch for level in hier.levels[:3]])


@pytest.mark.parametrize("train", [True, False])
def test_mesh_encoder_keeps_meshes_apart(train):
    """Normalized per mesh, in either mode, the features of mesh 0 do not depend on mesh 1."""
    torch.manual_seed(1)
    hier, neighbors, members = tables()
    batches = [level.batch for level in hier.levels]
    encoder = MeshEncoder(3, (8, 8, 8, 8)).train(train)
    verts = hier.levels[0].verts
    moved = verts.clone()
    moved[hier.levels[0].batch == 1] += torch.randn(int((hier.levels[0].batch == 1).sum()), 3)
    before, after = encoder(verts, neighbors, members, batches), encoder(moved, neighbors, members, batches)
    graph0 = hier.graph.batch == 0
    torch.testing.assert_close(before[graph0], after[graph0])
    assert not torch.allclose(before[~graph0], after[~graph0])


def test_global_encoder_is_a_max_per_mesh():
    torch.manual_seed(2)
    batch = torch.tensor([0, 0, 0, 1, 1])
    encoder = GlobalEncoder(4, (6,), 5).eval()
    feats = torch.randn(5, 4)
    h = encoder(feats, member_table(batch, 2), batch)
    per_node = encoder.mlp(feats, batch)
    torch.testing.assert_close(h, torch.stack([per_node[:3].amax(0), per_node[3:].amax(0)]))
    assert (h >= 0).all()  # ends with ReLU, as in PointNet
    # A per-mesh offset of X (E_g passes the mesh's position on) reaches h; MeshNorm would erase it.
    shifted = encoder(feats + (batch == 1)[:, None] * torch.randn(4), member_table(batch, 2), batch)
    torch.testing.assert_close(shifted[0], h[0])
    assert not torch.allclose(shifted[1], h[1])


def test_ei_autoencoder_shapes_and_bottleneck():
    torch.manual_seed(3)
    ae = ExtrinsicIntrinsicAutoencoder(local_dim=8, global_dim=6, canonical_dim=3, intrinsic_hidden=16,
                                       extrinsic_hidden=(12, 10))
    feats, batch = torch.randn(7, 8), torch.tensor([0, 0, 0, 1, 1, 1, 1])
    h_s, h_t = torch.randn(2, 6), torch.randn(2, 6)
    canonical = ae.encode(feats, h_s, batch)
    synth = ae.decode(canonical, h_t, batch)
    assert canonical.shape == (7, 3) and synth.shape == (7, 8)
    assert (canonical < 0).any()  # the bottleneck is a bare Linear (no ReLU), then standardized per mesh
    for mesh in (slice(0, 3), slice(3, 7)):
        torch.testing.assert_close(canonical[mesh].mean(0), torch.zeros(3), atol=1e-5, rtol=0)
        torch.testing.assert_close(canonical[mesh].var(0, unbiased=False), torch.ones(3), atol=1e-2, rtol=0)  # eps
    assert (synth < 0).any()  # Y ends in a bare Linear, so it can take the signed values of X
    assert isinstance(ae.intrinsic[-1], nn.Linear) and isinstance(ae.extrinsic[-1], nn.Linear)
    assert isinstance(ae.canonical_norm, MeshNorm)
    assert not any(isinstance(m, MeshNorm) for m in [*ae.intrinsic, *ae.extrinsic])
    assert sum(isinstance(m, nn.LayerNorm) for m in [*ae.intrinsic, *ae.extrinsic]) == 3
    assert sum(isinstance(m, nn.Linear) for m in ae.intrinsic) == 2
    assert sum(isinstance(m, nn.Linear) for m in ae.extrinsic) == 3
    with pytest.raises(ValueError, match="two widths"):
        ExtrinsicIntrinsicAutoencoder(8, 6, 3, 16, (12,))
    first = ExtrinsicIntrinsicAutoencoder(8, 6, 3, 16, (12, 10), aligned=False)  # as first implemented
    assert first.canonical_norm is None and isinstance(first.extrinsic[-1], nn.ReLU)
    assert (first.decode(first.encode(feats, h_s, batch), h_t, batch) >= 0).all()


def test_ei_autoencoder_synthesizes_features_that_vary_over_the_nodes_at_initialization():
    # With h (d = 64) next to C (e = 10) at the default init, Y_t was almost the same at every node.
    torch.manual_seed(5)
    ae = ExtrinsicIntrinsicAutoencoder(local_dim=32, global_dim=64, canonical_dim=10, intrinsic_hidden=32,
                                       extrinsic_hidden=(32, 32))
    feats, batch = torch.randn(200, 32), torch.zeros(200, dtype=torch.long)
    h_s, h_t = torch.rand(1, 64), torch.rand(1, 64)
    synth = ae.decode(ae.encode(feats, h_s, batch), h_t, batch)
    assert synth.std(0).mean() > 0.2 * feats.std(0).mean()


def test_ei_autoencoder_uses_the_global_feature_of_the_right_mesh():
    torch.manual_seed(4)
    ae = ExtrinsicIntrinsicAutoencoder(4, 3, 2, 8, (8, 8)).eval()
    canonical, batch = torch.randn(5, 2), torch.tensor([0, 0, 1, 1, 1])
    h_t = torch.randn(2, 3)
    other = h_t.clone()
    other[1] += 1.0
    a, b = ae.decode(canonical, h_t, batch), ae.decode(canonical, other, batch)
    torch.testing.assert_close(a[:2], b[:2])
    assert not torch.allclose(a[2:], b[2:])

