"""Tests for ud2e.losses.nearest: exact nearest neighbours per mesh, both search methods."""

import inspect

import pytest
import torch
from jaxtyping import TypeCheckError

from ud2e.losses import nearest
from ud2e.losses.nearest import nearest_indices

METHODS = ["kdtree", "cdist"]


def nearest_naive(x, y, x_batch=None, y_batch=None):
    """O(P Q) reference: a Python loop over x, brute-force argmin over the y of the same mesh."""
    x_batch = torch.zeros(len(x), dtype=torch.long) if x_batch is None else x_batch
    y_batch = torch.zeros(len(y), dtype=torch.long) if y_batch is None else y_batch
    out = []
    for p, b in zip(x, x_batch):
        candidates = torch.nonzero(y_batch == b).flatten()
        squared = ((y[candidates] - p) ** 2).sum(dim=1)
        out.append(candidates[squared.argmin()])
    return torch.stack(out)


@pytest.mark.parametrize("method", METHODS)
def test_shape_dtype_and_hand_value(method):
    x = torch.tensor([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    y = torch.tensor([[1.9, 0.0, 0.0], [0.2, 0.0, 0.0], [5.0, 5.0, 5.0]])
    index = nearest_indices(x, y, method=method)
    assert index.shape == (2,) and index.dtype == torch.long
    assert index.tolist() == [1, 0]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("dim", [3, 5])
def test_matches_naive_reference(method, dim):
    gen = torch.Generator().manual_seed(0)
    x, y = torch.randn(60, dim, generator=gen), torch.randn(45, dim, generator=gen)
    assert torch.equal(nearest_indices(x, y, method=method), nearest_naive(x, y))


@pytest.mark.parametrize("method", METHODS)
def test_batches_never_cross(method):
    gen = torch.Generator().manual_seed(1)
    # Three meshes in the same region of space: ignoring the batch would mix them.
    x_counts, y_counts = [7, 12, 5], [9, 4, 11]
    x = torch.randn(sum(x_counts), 3, generator=gen, dtype=torch.float64)
    y = torch.randn(sum(y_counts), 3, generator=gen, dtype=torch.float64)
    x_batch = torch.repeat_interleave(torch.arange(3), torch.tensor(x_counts))
    y_batch = torch.repeat_interleave(torch.arange(3), torch.tensor(y_counts))
    index = nearest_indices(x, y, x_batch, y_batch, method=method)
    assert torch.equal(y_batch[index], x_batch)
    assert torch.equal(index, nearest_naive(x, y, x_batch, y_batch))
    assert not torch.equal(index, nearest_indices(x, y, method=method))  # the batch matters here


def test_cdist_chunks_agree(monkeypatch):
    gen = torch.Generator().manual_seed(2)
    x, y = torch.randn(50, 3, generator=gen), torch.randn(30, 3, generator=gen)
    monkeypatch.setattr(nearest, "_CDIST_BLOCK", 70)  # two rows of x per chunk
    assert torch.equal(nearest_indices(x, y, method="cdist"), nearest_naive(x, y))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("batched", [False, True], ids=["one-mesh", "two-meshes"])
def test_no_gradient_and_input_untouched(method, batched):
    gen = torch.Generator().manual_seed(5)
    x = torch.randn(10, 3, generator=gen, dtype=torch.float64).requires_grad_()
    y = torch.randn(8, 3, generator=gen, dtype=torch.float64).requires_grad_()
    x_before, y_before = x.detach().clone(), y.detach().clone()
    batches = (torch.tensor([0] * 4 + [1] * 6), torch.tensor([0] * 3 + [1] * 5)) if batched else (None, None)
    index = nearest_indices(x, y, *batches, method=method)
    assert not index.requires_grad and x.grad is None and y.grad is None
    assert torch.equal(x.detach(), x_before) and torch.equal(y.detach(), y_before)  # coordinates unchanged
    assert x.requires_grad and y.requires_grad


def test_float64_and_point_on_top():
    y = torch.randn(20, 3, dtype=torch.float64)
    assert torch.equal(nearest_indices(y, y), torch.arange(20))


def test_bad_inputs():
    x, y = torch.randn(4, 3), torch.randn(5, 3)
    with pytest.raises(TypeCheckError):  # the annotation, checked under the test-suite hook
        nearest_indices(x, torch.randn(5, 2))
    unchecked = inspect.unwrap(nearest_indices)  # the body's own checks, for callers without the hook
    with pytest.raises(ValueError, match=r"same dimension, got \(4, 3\) and \(5, 2\)"):
        unchecked(x, torch.randn(5, 2))
    with pytest.raises(ValueError, match=r"x must be \(P, C\), got \(4,\)"):
        unchecked(torch.randn(4), y)
    with pytest.raises(ValueError, match=r"method must be one of"):
        unchecked(x, y, method="brute")
    with pytest.raises(ValueError, match="x is empty"):
        nearest_indices(torch.zeros(0, 3), y)
    with pytest.raises(ValueError, match="y is empty"):
        nearest_indices(x, torch.zeros(0, 3))
    with pytest.raises(ValueError, match="x_batch has 1 meshes but y_batch has 2"):
        nearest_indices(x, y, None, torch.tensor([0, 0, 1, 1, 1]))
    with pytest.raises(ValueError, match="sorted"):
        nearest_indices(x, y, torch.tensor([0, 1, 0, 1]), torch.tensor([0, 0, 1, 1, 1]))
    with pytest.raises(ValueError, match=r"skips mesh ids \[1\]"):
        nearest_indices(x, y, torch.tensor([0, 0, 2, 2]), torch.tensor([0, 0, 1, 2, 2]))
    with pytest.raises(ValueError, match="start at mesh 0"):
        nearest_indices(x, y, torch.tensor([1, 1, 1, 1]))
    with pytest.raises(ValueError, match="finite"):
        nearest_indices(torch.tensor([[0.0, float("nan"), 0.0]]), y)
