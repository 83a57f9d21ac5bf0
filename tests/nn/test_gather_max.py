"""Tests for ud2e.nn.gather_max: x[index].amax(1) with a scatter backward."""

import pytest
import torch
from jaxtyping import TypeCheckError

from ud2e.nn.gather_max import gather_max


def test_value_and_gradient_equal_the_amax_reference():
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(30, 5, generator=gen, dtype=torch.float64, requires_grad=True)
    index = torch.randint(0, 30, (12, 4), generator=gen)
    index[:, -1] = index[:, 0]  # padded tables repeat a row: exact ties
    weights = torch.randn(12, 5, generator=gen, dtype=torch.float64)
    ours = gather_max(x, index)
    (grad,) = torch.autograd.grad((ours * weights).sum(), x)
    reference = x[index].amax(dim=1)
    (expected,) = torch.autograd.grad((reference * weights).sum(), x)
    torch.testing.assert_close(ours, reference, rtol=0, atol=0)
    torch.testing.assert_close(grad, expected)


def test_gradcheck():
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(8, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    index = torch.randint(0, 8, (5, 3), generator=gen)
    assert torch.autograd.gradcheck(lambda a: gather_max(a, index), (x,))


def test_bad_index():
    with pytest.raises(TypeCheckError):  # the annotation, checked under the test-suite hook
        gather_max(torch.zeros(4, 2), torch.zeros(4, dtype=torch.long))
    with pytest.raises(ValueError, match=r"index must be \(N, K\) with K >= 1, got \(4, 0\)"):
        gather_max(torch.zeros(4, 2), torch.zeros(4, 0, dtype=torch.long))
