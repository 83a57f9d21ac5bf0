"""Tests for ud2e.losses.chamfer: index-based Chamfer against the full all-pairs formulation."""

import inspect

import pytest
import torch
from jaxtyping import TypeCheckError

from ud2e.losses.chamfer import chamfer_distance


def chamfer_naive(x, y, one_sided=False):
    """Full formulation: the whole P x Q squared-distance matrix, minimum both ways, gradient through it."""
    squared = ((x[:, None, :] - y[None, :, :]) ** 2).sum(dim=-1)
    loss = squared.min(dim=1).values.mean()
    if not one_sided:
        loss = loss + squared.min(dim=0).values.mean()
    return loss


def random_pair(seed, p=40, q=33, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(p, 3, generator=gen, dtype=dtype).requires_grad_()
    y = torch.randn(q, 3, generator=gen, dtype=dtype).requires_grad_()
    return x, y


def test_shape_dtype():
    x, y = random_pair(0, dtype=torch.float32)
    loss = chamfer_distance(x, y)
    assert loss.shape == () and loss.dtype == torch.float32 and loss.requires_grad


def test_hand_computed():
    x = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    y = torch.tensor([[0.0, 0.0, 1.0]])
    # x -> y: squared distances 1 and 2, mean 1.5; y -> x: nearest is the origin at squared distance 1.
    assert chamfer_distance(x, y).item() == pytest.approx(2.5)
    assert chamfer_distance(x, y, one_sided=True).item() == pytest.approx(1.5)
    assert chamfer_distance(y, x, one_sided=True).item() == pytest.approx(1.0)


@pytest.mark.parametrize("one_sided", [False, True])
def test_value_and_gradient_equal_full_formulation(one_sided):
    x, y = random_pair(1)
    loss = chamfer_distance(x, y, one_sided=one_sided)
    grad_x, grad_y = torch.autograd.grad(loss, (x, y))
    ref = chamfer_naive(x, y, one_sided=one_sided)
    ref_x, ref_y = torch.autograd.grad(ref, (x, y))
    torch.testing.assert_close(loss, ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(grad_x, ref_x, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(grad_y, ref_y, rtol=1e-12, atol=1e-12)


def test_identical_sets_give_zero():
    x, _ = random_pair(2)
    loss = chamfer_distance(x, x.detach().clone())
    (grad,) = torch.autograd.grad(loss, x)
    assert loss.item() == 0.0 and torch.count_nonzero(grad) == 0


def test_gradcheck():
    x, y = random_pair(3, p=6, q=5)
    assert torch.autograd.gradcheck(lambda a, b: chamfer_distance(a, b), (x, y))


@pytest.mark.parametrize("one_sided", [False, True])
def test_batched_is_mean_of_per_mesh(one_sided):
    gen = torch.Generator().manual_seed(4)
    x_counts, y_counts = [10, 25, 7], [13, 6, 20]
    xs = [torch.randn(n, 3, generator=gen, dtype=torch.float64) for n in x_counts]
    ys = [torch.randn(n, 3, generator=gen, dtype=torch.float64) for n in y_counts]
    x_batch = torch.repeat_interleave(torch.arange(3), torch.tensor(x_counts))
    y_batch = torch.repeat_interleave(torch.arange(3), torch.tensor(y_counts))
    batched = chamfer_distance(torch.cat(xs), torch.cat(ys), x_batch, y_batch, one_sided=one_sided)
    per_mesh = torch.stack([chamfer_naive(a, b, one_sided) for a, b in zip(xs, ys)]).mean()
    torch.testing.assert_close(batched, per_mesh, rtol=1e-12, atol=1e-12)


def test_bad_inputs():
    x, y = torch.randn(4, 3), torch.randn(5, 3)
    with pytest.raises(TypeCheckError):  # the annotation, checked under the test-suite hook
        chamfer_distance(torch.randn(4, 2), y)
    unchecked = inspect.unwrap(chamfer_distance)  # the body's own checks, for callers without the hook
    with pytest.raises(ValueError, match=r"x must be \(P, 3\), got \(4, 2\)"):
        unchecked(torch.randn(4, 2), y)
    with pytest.raises(ValueError, match=r"y must be \(Q, 3\), got \(5,\)"):
        unchecked(x, torch.randn(5))
    with pytest.raises(ValueError, match=r"x_batch must be \(4,\), got \(3,\)"):
        unchecked(x, y, torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match="x is empty"):
        chamfer_distance(torch.zeros(0, 3), y)
    with pytest.raises(ValueError, match="same dtype"):
        chamfer_distance(x, y.double())
    with pytest.raises(ValueError, match="x_batch has 2 meshes but y_batch has 1"):
        chamfer_distance(x, y, torch.tensor([0, 0, 1, 1]))
