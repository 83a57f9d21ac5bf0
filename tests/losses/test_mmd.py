"""Tests for ud2e.losses.mmd: biased multi-scale RBF MMD (eq. 5) and its bounded hinge (eq. 6)."""

import inspect
import math

import pytest
import torch
from jaxtyping import TypeCheckError

from ud2e.losses.mmd import MMD_SIGMAS, bounded_mmd_loss, mmd

PAPER_SIGMAS = (1.0, math.sqrt(2), 2.0, 2 * math.sqrt(2), 4.0)


def kernel(a, b, sigmas, unit=1.0):
    squared = sum((u - v) ** 2 for u, v in zip(a, b))
    return sum(math.exp(-squared / (2 * s**2 * unit)) for s in sigmas)


def median_unit(x, y):
    """The median squared distance over all distinct pairs of rows of x and y together, by loops."""
    z = x.tolist() + y.tolist()
    values = sorted(sum((u - v) ** 2 for u, v in zip(z[i], z[j])) for i in range(len(z)) for j in range(i + 1, len(z)))
    return values[(len(values) - 1) // 2]  # torch.median returns the lower of the two middle values


def mmd_naive(x, y, sigmas=PAPER_SIGMAS, unit=1.0):
    """Double loops over every pair of rows, V-statistic (diagonal terms included)."""
    x, y = x.tolist(), y.tolist()
    kxx = sum(kernel(a, b, sigmas, unit) for a in x for b in x) / len(x) ** 2
    kyy = sum(kernel(a, b, sigmas, unit) for a in y for b in y) / len(y) ** 2
    kxy = sum(kernel(a, b, sigmas, unit) for a in x for b in y) / (len(x) * len(y))
    return kxx + kyy - 2 * kxy


def features(n, c, seed, shift=0.0, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(n, c, generator=gen, dtype=dtype) + shift


def test_default_sigmas_are_the_papers():
    assert MMD_SIGMAS == pytest.approx(PAPER_SIGMAS)


def test_shape_dtype_and_hand_value():
    x, y = torch.tensor([[0.0]]), torch.tensor([[1.0]])
    value = mmd(x, y)
    assert value.shape == () and value.dtype == torch.float32
    # One point each: k(x,x) = k(y,y) = 1 per scale, k(x,y) = exp(-1 / (2 s^2)).
    expected = sum(2 - 2 * math.exp(-1 / (2 * s**2)) for s in PAPER_SIGMAS)
    assert value.item() == pytest.approx(expected, rel=1e-6)
    assert mmd(x, y, sigmas=(1.0,)).item() == pytest.approx(2 - 2 * math.exp(-0.5), rel=1e-6)


@pytest.mark.parametrize(("nx", "ny", "c"), [(6, 6, 3), (5, 8, 4), (9, 3, 2)])
def test_matches_naive_double_loop(nx, ny, c):
    x, y = features(nx, c, 0), features(ny, c, 1, shift=0.5)
    assert mmd(x, y).item() == pytest.approx(mmd_naive(x, y), rel=1e-10, abs=1e-12)


def test_median_scale_matches_naive_double_loop():
    x, y = 4.0 * features(7, 5, 30), 4.0 * features(6, 5, 31, shift=1.0)
    expected = mmd_naive(x, y, unit=median_unit(x, y))
    assert mmd(x, y, scale="median").item() == pytest.approx(expected, rel=1e-10)
    # The median unit makes the value independent of the features' scale. The paper's fixed kernel is not:
    # at 30x every off-diagonal kernel value underflows and only the diagonal's 5 (1/Nx + 1/Ny) is left.
    assert mmd(30 * x, 30 * y, scale="median").item() == pytest.approx(expected, rel=1e-10)
    assert mmd(30 * x, 30 * y).item() == pytest.approx(5 * (1 / 7 + 1 / 6), rel=1e-9)


def test_identical_sets_give_zero_and_value_is_non_negative():
    x = features(20, 8, 2)
    assert abs(mmd(x, x.clone()).item()) < 1e-12
    for seed in range(3):
        assert mmd(features(10, 8, seed), features(13, 8, seed + 10)).item() >= 0.0


def test_gradcheck():
    x = features(4, 3, 3).requires_grad_()
    y = features(5, 3, 4).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: mmd(a, b), (x, y))


def test_bounded_is_mmd_minus_beta_above_the_bound():
    x, y = features(7, 4, 5), features(9, 4, 6, shift=1.0)
    value = mmd(x, y).item()
    assert value > 0.05
    assert bounded_mmd_loss(x, y, beta=0.05, scale=1.0).item() == pytest.approx(value - 0.05, rel=1e-12)
    assert bounded_mmd_loss(x, y, beta=0.0, scale=1.0).item() == pytest.approx(value, rel=1e-12)
    median = mmd(x, y, scale="median").item()
    assert median > 0.05
    assert bounded_mmd_loss(x, y, beta=0.05).item() == pytest.approx(median - 0.05, rel=1e-12)


def test_at_most_max_rows_evenly_spaced_rows_enter():
    x, y = features(50, 4, 40), features(30, 4, 41, shift=0.5)
    rows = torch.linspace(0, 49, 20).round().long()
    expected = mmd(x[rows], y[torch.linspace(0, 29, 20).round().long()], scale="median").item()
    assert bounded_mmd_loss(x, y, beta=0.0, max_rows=20).item() == pytest.approx(expected, rel=1e-12)
    assert bounded_mmd_loss(x, y, beta=0.0, max_rows=None).item() == pytest.approx(
        mmd(x, y, scale="median").item(), rel=1e-12)


def descend(x, y, steps=150, **options):
    """Adam steps on the bounded MMD alone, moving both feature sets; returns the moved copies."""
    x, y = x.clone().requires_grad_(), y.clone().requires_grad_()
    optimizer = torch.optim.Adam([x, y], lr=0.05)
    for _ in range(steps):
        optimizer.zero_grad()
        bounded_mmd_loss(x, y, beta=0.0, **options).backward()
        optimizer.step()
    return x.detach(), y.detach()


def test_at_the_networks_feature_scale_the_mmd_pulls_the_sets_together():
    # Node features of the trained network: 128 channels, squared distances of about 1500-2000 between nodes.
    # Y is offset from X by 2 per channel and 1.6 times as spread.
    x = 2.5 * features(160, 128, 50, dtype=torch.float32)
    y = 4.0 * features(160, 128, 51, dtype=torch.float32) + 2.0
    assert 1000 < torch.cdist(x, y).square().median() < 5000

    def gaps(a, b):
        return float((a.mean(0) - b.mean(0)).norm()), float(b.std() / a.std())

    mean_gap, spread_ratio = gaps(x, y)
    moved = gaps(*descend(x, y))
    assert moved[0] < 0.5 * mean_gap  # the means come together
    assert abs(math.log(moved[1])) < 0.5 * abs(math.log(spread_ratio))  # and the spreads
    # The paper's fixed bandwidths at this scale: every kernel value underflows, and nothing moves together.
    fixed = gaps(*descend(x, y, scale=1.0))
    assert fixed[0] > 0.95 * mean_gap


def test_bounded_is_zero_with_zero_gradient_below_the_bound():
    x = features(10, 4, 7)
    y = (x + 1e-3 * features(10, 4, 8)).requires_grad_()
    assert 0.0 < mmd(x, y).item() < 0.01
    loss = bounded_mmd_loss(x, y)
    (grad,) = torch.autograd.grad(loss, y)
    assert loss.item() == 0.0 and torch.count_nonzero(grad) == 0
    assert bounded_mmd_loss(x, x.clone()).item() == 0.0


def test_batched_pairs_with_different_counts_is_mean_of_per_pair():
    # Pair b: X_t has K_t rows, Y_t has K_s rows.
    x_counts, y_counts = [6, 9, 4], [8, 5, 7]
    xs = [features(n, 3, 10 + b) for b, n in enumerate(x_counts)]
    ys = [features(n, 3, 20 + b, shift=0.2 * b) for b, n in enumerate(y_counts)]
    x_batch = torch.repeat_interleave(torch.arange(3), torch.tensor(x_counts))
    y_batch = torch.repeat_interleave(torch.arange(3), torch.tensor(y_counts))
    batched = bounded_mmd_loss(torch.cat(xs), torch.cat(ys), x_batch, y_batch, beta=0.001, scale=1.0)
    per_pair = sum(max(0.0, mmd_naive(a, b) - 0.001) for a, b in zip(xs, ys)) / 3
    assert batched.item() == pytest.approx(per_pair, rel=1e-10)


def test_bad_inputs():
    x, y = features(4, 3, 0), features(5, 3, 1)
    with pytest.raises(TypeCheckError):  # the annotation, checked under the test-suite hook
        mmd(x, features(5, 2, 1))
    unchecked = inspect.unwrap(mmd)  # the body's own checks, for callers without the hook
    with pytest.raises(ValueError, match=r"same channels, got \(4, 3\) and \(5, 2\)"):
        unchecked(x, features(5, 2, 1))
    with pytest.raises(ValueError, match=r"x must be \(Nx, C\), got \(4,\)"):
        unchecked(torch.zeros(4), y)
    with pytest.raises(ValueError, match="sigmas must be a non-empty sequence"):
        mmd(x, y, sigmas=())
    with pytest.raises(ValueError, match="sigmas must be a non-empty sequence"):
        mmd(x, y, sigmas=(1.0, -2.0))
    with pytest.raises(ValueError, match="beta must be a finite number >= 0"):
        bounded_mmd_loss(x, y, beta=-0.1)
    with pytest.raises(ValueError, match="scale must be 'median' or a positive number"):
        mmd(x, y, scale="mean")
    with pytest.raises(ValueError, match="max_rows must be None or >= 2"):
        bounded_mmd_loss(x, y, max_rows=1)
    with pytest.raises(ValueError, match="y is empty"):
        bounded_mmd_loss(x, torch.zeros(0, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="same dtype"):
        mmd(x, y.float())
    with pytest.raises(ValueError, match="x_batch has 2 pairs but y_batch has 1"):
        bounded_mmd_loss(x, y, torch.tensor([0, 0, 1, 1]))
