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
