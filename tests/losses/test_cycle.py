"""Tests for ud2e.losses.cycle: mean squared return error of source points after s -> t -> s."""

import inspect

import pytest
import torch
from jaxtyping import TypeCheckError

from ud2e.losses.cycle import cycle_consistency_loss


def cycle_naive(verts, cycled):
    total = 0.0
    for p, q in zip(verts.tolist(), cycled.tolist()):
        total += sum((a - b) ** 2 for a, b in zip(p, q))
    return total / len(verts)


def test_shape_dtype_and_hand_value():
    verts = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    cycled = torch.tensor([[0.0, 0.0, 1.0], [1.0, 1.0, 1.0]])
    loss = cycle_consistency_loss(verts, cycled)
    assert loss.shape == () and loss.dtype == torch.float32
    assert loss.item() == pytest.approx(0.5)  # (1 + 0) / 2


def test_matches_naive_reference_and_gradient():
    gen = torch.Generator().manual_seed(0)
    verts = torch.randn(30, 3, generator=gen, dtype=torch.float64)
    cycled = (verts + 0.1 * torch.randn(30, 3, generator=gen, dtype=torch.float64)).requires_grad_()
    loss = cycle_consistency_loss(verts, cycled)
    assert loss.item() == pytest.approx(cycle_naive(verts, cycled.detach()), rel=1e-12)
    (grad,) = torch.autograd.grad(loss, cycled)
    torch.testing.assert_close(grad, 2.0 * (cycled.detach() - verts) / 30)


def test_perfect_cycle_gives_zero():
    verts = torch.randn(12, 3)
    assert cycle_consistency_loss(verts, verts.clone()).item() == 0.0


def test_gradcheck():
    gen = torch.Generator().manual_seed(1)
    verts = torch.randn(5, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    cycled = torch.randn(5, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: cycle_consistency_loss(a, b), (verts, cycled))


def test_batched_is_mean_of_per_mesh():
    gen = torch.Generator().manual_seed(2)
    counts = [4, 11, 6]
    verts = [torch.randn(n, 3, generator=gen, dtype=torch.float64) for n in counts]
    cycled = [v + torch.randn(v.shape, generator=gen, dtype=torch.float64) for v in verts]
    batch = torch.repeat_interleave(torch.arange(3), torch.tensor(counts))
    batched = cycle_consistency_loss(torch.cat(verts), torch.cat(cycled), batch)
    per_mesh = sum(cycle_naive(v, c) for v, c in zip(verts, cycled)) / 3
    assert batched.item() == pytest.approx(per_mesh, rel=1e-12)
    # A plain mean over all points would weigh the 11-point mesh more.
    assert batched.item() != pytest.approx(cycle_consistency_loss(torch.cat(verts), torch.cat(cycled)).item())


def test_bad_inputs():
    verts = torch.randn(4, 3)
    with pytest.raises(TypeCheckError):  # the annotation, checked under the test-suite hook
        cycle_consistency_loss(verts, torch.randn(5, 3))
    unchecked = inspect.unwrap(cycle_consistency_loss)  # the body's own checks, for callers without the hook
    with pytest.raises(ValueError, match=r"cycled must match verts \(4, 3\), got \(5, 3\)"):
        unchecked(verts, torch.randn(5, 3))
    with pytest.raises(ValueError, match=r"verts must be \(V, 3\), got \(4, 4\)"):
        unchecked(torch.randn(4, 4), torch.randn(4, 4))
    with pytest.raises(ValueError, match="verts is empty"):
        cycle_consistency_loss(torch.zeros(0, 3), torch.zeros(0, 3))
    with pytest.raises(ValueError, match="same dtype"):
        cycle_consistency_loss(verts, verts.double())
    with pytest.raises(ValueError, match="sorted"):
        cycle_consistency_loss(verts, verts, torch.tensor([0, 1, 1, 0]))
