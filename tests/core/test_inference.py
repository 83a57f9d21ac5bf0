"""Self-referenced prediction (`ud2e.core.inference.self_referenced`): the network's own prediction of a shape
onto itself is undone node by node."""

import torch

from ud2e.core.inference import self_referenced
from ud2e.deform.embedded import NodeTransforms
from ud2e.deform.rotation import rotation_6d_to_matrix


def _random_transforms(n: int, generator: torch.Generator) -> NodeTransforms:
    return NodeTransforms(rotation_6d_to_matrix(torch.randn(n, 6, generator=generator, dtype=torch.float64)),
                          torch.randn(n, 3, generator=generator, dtype=torch.float64))


def _node_map(t: NodeTransforms, k: int, g: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return (x - g) @ t.rot[k].T + g + t.trans[k]


def test_a_prediction_referenced_to_itself_is_the_identity():
    t = _random_transforms(5, torch.Generator().manual_seed(0))
    out = self_referenced(t, t)
    assert torch.allclose(out.rot, torch.eye(3, dtype=torch.float64).expand(5, 3, 3), atol=1e-12)
    assert torch.allclose(out.trans, torch.zeros(5, 3, dtype=torch.float64), atol=1e-12)


def test_each_node_undoes_itself_then_applies_the_pair():
    generator = torch.Generator().manual_seed(1)
    pair, itself = _random_transforms(3, generator), _random_transforms(3, generator)
    out = self_referenced(pair, itself)
    x = torch.randn(20, 3, generator=generator, dtype=torch.float64)
    for k in range(3):
        g = torch.randn(3, generator=generator, dtype=torch.float64)
        # where `itself` puts x, the result puts where `pair` puts x
        assert torch.allclose(_node_map(out, k, g, _node_map(itself, k, g, x)), _node_map(pair, k, g, x), atol=1e-10)


def test_a_rotated_preparation_equals_preparing_the_rotated_shape():
    """rotate_prepared turns positions only; preparing the turned mesh with the turned decimation and the same
    generator builds the same hierarchy, anchors and network tables (and the network predicts the same)."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    from ud2e.config import GeometryConfig, ModelConfig
    from ud2e.core.inference import prepare_shape, rotate_prepared
    from ud2e.nn.model import UD2ENet
    from tests.mesh.test_zoomout import bumpy_body

    verts, faces, _ = bumpy_body(3)
    geometry = GeometryConfig(decimate_to=300)
    shape = prepare_shape(verts, faces, geometry, network_prepare=UD2ENet.prepare,
                          generator=torch.Generator().manual_seed(0))
    rotation = Rotation.from_rotvec([0.3, 2.0, -0.7]).as_matrix()
    turned = rotate_prepared(shape, rotation)
    direct = prepare_shape(verts @ rotation.T, faces, geometry, network_prepare=UD2ENet.prepare,
                           generator=torch.Generator().manual_seed(0),
                           decimation=shape.decimation._replace(verts=shape.decimation.verts @ rotation.T))
    np.testing.assert_allclose(turned.center, direct.center, atol=1e-12)
    np.testing.assert_allclose(turned.verts, direct.verts, atol=1e-12)
    for a, b in zip(turned.prepared.hierarchy.levels, direct.prepared.hierarchy.levels):
        torch.testing.assert_close(a.verts, b.verts, atol=1e-5, rtol=0)
        assert torch.equal(a.edge_index, b.edge_index)
    assert torch.equal(turned.prepared.anchors.index, direct.prepared.anchors.index)
    torch.testing.assert_close(turned.prepared.anchors.weight, direct.prepared.anchors.weight, atol=1e-5, rtol=0)
    torch.manual_seed(0)
    model = UD2ENet(ModelConfig(channels=(8, 8, 16, 16), global_dim=16, canonical_dim=4, intrinsic_hidden=8,
                                extrinsic_hidden=(8, 8), decoder_channels=8, head_hidden=8)).eval()
    with torch.no_grad():
        a = model(turned.prepared.inputs, turned.prepared.inputs, both_directions=False).transforms_st
        b = model(direct.prepared.inputs, direct.prepared.inputs, both_directions=False).transforms_st
    torch.testing.assert_close(a[1], b[1], atol=1e-4, rtol=0)
    assert not torch.allclose(turned.prepared.verts, shape.prepared.verts)  # it did turn
