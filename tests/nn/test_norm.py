"""MeshNorm against a per-mesh loop, BatchNorm on one mesh, mesh independence, gradients, bad input."""

import inspect

import pytest
import torch
from torch import nn

from ud2e.nn.norm import MeshNorm


def mesh_norm_naive(feats: torch.Tensor, batch: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor,
                    eps: float = 1e-5) -> torch.Tensor:
    """One mesh at a time: each channel over that mesh's nodes, biased variance."""
    out = torch.empty_like(feats)
    for b in batch.unique().tolist():
        rows = batch == b
        x = feats[rows]
        mean = x.mean(0)
        var = ((x - mean) ** 2).mean(0)
        out[rows] = (x - mean) / torch.sqrt(var + eps) * weight + bias
    return out


def packed(sizes=(5, 1, 9, 3), channels=4, seed=0, dtype=torch.float32):
    generator = torch.Generator().manual_seed(seed)
    batch = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))
    # Different scales and offsets per mesh, so that statistics over the whole batch would be wrong.
    scale = torch.rand(len(sizes), channels, generator=generator, dtype=dtype) * 5 + 0.1
    offset = torch.randn(len(sizes), channels, generator=generator, dtype=dtype) * 3
    feats = torch.randn(len(batch), channels, generator=generator, dtype=dtype) * scale[batch] + offset[batch]
    return feats, batch


def random_affine(norm: MeshNorm, seed: int = 1) -> MeshNorm:
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        norm.weight.copy_(torch.randn(norm.channels, generator=generator))
        norm.bias.copy_(torch.randn(norm.channels, generator=generator))
    return norm


def test_matches_per_mesh_loop():
    feats, batch = packed()
    norm = random_affine(MeshNorm(4))
    expected = mesh_norm_naive(feats, batch, norm.weight, norm.bias)
    torch.testing.assert_close(norm(feats, batch), expected, atol=1e-5, rtol=1e-5)


def test_hand_value():
    # Mesh 0: channel values 1, 3 (mean 2, variance 1); mesh 1: a single node, normalized to 0.
    feats, batch = torch.tensor([[1.0], [3.0], [7.0]]), torch.tensor([0, 0, 1])
    norm = MeshNorm(1, eps=1e-5)
    with torch.no_grad():
        norm.weight.fill_(2.0)
        norm.bias.fill_(0.5)
    expected = torch.tensor([[-2.0 / (1 + 1e-5) ** 0.5 + 0.5], [2.0 / (1 + 1e-5) ** 0.5 + 0.5], [0.5]])
    torch.testing.assert_close(norm(feats, batch), expected)


@pytest.mark.parametrize("with_batch", [True, False])
def test_one_mesh_equals_batchnorm_without_running_stats(with_batch):
    feats, _ = packed(sizes=(30,), channels=6)
    norm = random_affine(MeshNorm(6))
    reference = nn.BatchNorm1d(6, track_running_stats=False).train()
    reference.load_state_dict(norm.state_dict())  # same parameter names
    batch = torch.zeros(30, dtype=torch.long) if with_batch else None
    torch.testing.assert_close(norm(feats, batch), reference(feats), atol=1e-6, rtol=1e-6)


def test_meshes_do_not_see_each_other():
    feats, batch = packed()
    norm = random_affine(MeshNorm(4))
    changed = feats.clone()
    changed[batch == 2] = changed[batch == 2] * 10 - 4
    a, b = norm(feats, batch), norm(changed, batch)
    others = batch != 2
    torch.testing.assert_close(a[others], b[others])
    # Mesh 2 alone, as its own batch, gives the packed result.
    torch.testing.assert_close(a[batch == 2], norm(feats[batch == 2]))
    # An affine change per channel of a mesh cancels in its own normalized output.
    torch.testing.assert_close(a[batch == 2], b[batch == 2], atol=1e-5, rtol=1e-5)


def test_train_and_eval_agree_and_nothing_is_tracked():
    feats, batch = packed()
    norm = random_affine(MeshNorm(4))
    a = norm.train()(feats, batch)
    b = norm.eval()(feats, batch)
    assert torch.equal(a, b)
    assert list(norm.state_dict()) == ["weight", "bias"] and not list(norm.buffers())


def test_gradcheck():
    feats, batch = packed(sizes=(3, 1, 4), channels=2, dtype=torch.float64)
    norm = random_affine(MeshNorm(2)).double()
    weight, bias = norm.weight.detach().clone(), norm.bias.detach().clone()

    def apply(x, w, b):  # the parameters as explicit inputs, so that their gradients are checked too
        return torch.func.functional_call(norm, {"weight": w, "bias": b}, (x, batch))

    inputs = tuple(t.requires_grad_(True) for t in (feats, weight, bias))
    assert torch.autograd.gradcheck(apply, inputs)


def test_rejects_bad_input():
    norm = MeshNorm(3)
    forward = inspect.unwrap(MeshNorm.forward)  # the body's own checks, for callers without the hook
    with pytest.raises(ValueError, match=r"feats must be \(N, 3\), got \(5, 2\)"):
        forward(norm, torch.randn(5, 2))
    with pytest.raises(ValueError, match=r"batch must be \(5,\), got \(4,\)"):
        forward(norm, torch.randn(5, 3), torch.zeros(4, dtype=torch.long))
    with pytest.raises(ValueError, match="at least one node"):
        forward(norm, torch.randn(0, 3))
    with pytest.raises(ValueError, match="channels must be positive, got 0"):
        MeshNorm(0)
