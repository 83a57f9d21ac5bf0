"""Tests for ud2e.mesh.normalize: bounding-box fit, exact inverse on numpy and torch, shared pair scale."""

import numpy as np
import pytest
import torch

from ud2e.mesh.normalize import Normalization


@pytest.fixture
def points() -> np.ndarray:
    return np.random.default_rng(0).normal(size=(50, 3)) * np.array([1.0, 3.0, 0.5]) + np.array([4.0, -1.0, 2.0])


def _bbox_diagonal(x: np.ndarray) -> float:
    return float(np.linalg.norm(x.max(axis=0) - x.min(axis=0)))


def test_fit_hand_computed():
    verts = np.array([[0.0, 0.0, 0.0], [2.0, 4.0, 4.0], [1.0, 1.0, 1.0]])
    norm = Normalization.fit(verts)
    np.testing.assert_array_equal(norm.center, [1.0, 2.0, 2.0])
    assert norm.scale == pytest.approx(6.0)  # sqrt(4 + 16 + 16)
    expected = [[-1 / 6, -1 / 3, -1 / 3], [1 / 6, 1 / 3, 1 / 3], [0, -1 / 6, -1 / 6]]
    np.testing.assert_allclose(norm.apply(verts), expected)


def test_fit_gives_unit_diagonal_centred_box(points):
    normalized = Normalization.fit(points).apply(points)
    assert _bbox_diagonal(normalized) == pytest.approx(1.0)
    np.testing.assert_allclose((normalized.max(0) + normalized.min(0)) / 2, 0.0, atol=1e-15)


def test_fit_with_a_given_scale(points):
    norm = Normalization.fit(points, scale=2.5)
    assert norm.scale == 2.5
    assert _bbox_diagonal(norm.apply(points)) == pytest.approx(_bbox_diagonal(points) / 2.5)


def test_fit_accepts_tensors(points):
    from_numpy = Normalization.fit(points)
    from_torch = Normalization.fit(torch.from_numpy(points).float().requires_grad_())
    np.testing.assert_allclose(from_torch.center, from_numpy.center, atol=1e-6)
    assert from_torch.scale == pytest.approx(from_numpy.scale, rel=1e-6)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_numpy_undo_inverts_apply_and_keeps_dtype(points, dtype):
    x = points.astype(dtype)
    norm = Normalization.fit(x)
    y = norm.apply(x)
    assert y.dtype == dtype and y.shape == x.shape
    back = norm.undo(y)
    assert back.dtype == dtype
    np.testing.assert_allclose(back, x, rtol=1e-6 if dtype == np.float32 else 1e-14, atol=1e-6)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_torch_undo_inverts_apply_and_keeps_dtype(points, dtype):
    x = torch.from_numpy(points).to(dtype)
    norm = Normalization.fit(points)
    y = norm.apply(x)
    assert isinstance(y, torch.Tensor) and y.dtype == dtype and y.device == x.device
    torch.testing.assert_close(norm.undo(y), x)
    np.testing.assert_allclose(y.numpy(), norm.apply(points), rtol=1e-5, atol=1e-6)


def test_leading_batch_dimensions(points):
    norm = Normalization.fit(points)
    batch = np.stack([points, points[::-1]])  # (2, V, 3)
    out = norm.apply(batch)
    assert out.shape == batch.shape
    np.testing.assert_allclose(out[1], norm.apply(points)[::-1])


def test_apply_does_not_modify_its_input(points):
    before = points.copy()
    Normalization.fit(points).apply(points)
    np.testing.assert_array_equal(points, before)


def test_torch_apply_and_undo_are_differentiable(points):
    norm = Normalization.fit(points)
    x = torch.from_numpy(points[:5]).clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda t: norm.apply(t), (x,))
    assert torch.autograd.gradcheck(lambda t: norm.undo(t), (x,))
    norm.apply(x).sum().backward()
    torch.testing.assert_close(x.grad, torch.full_like(x, 1.0 / norm.scale))


def test_fit_pair_keeps_the_size_ratio(points):
    target = points * 0.4 + 7.0  # 0.4 times as large, elsewhere
    source_norm, target_norm = Normalization.fit_pair(points, target)
    assert source_norm.scale == target_norm.scale
    source_n, target_n = source_norm.apply(points), target_norm.apply(target)
    assert _bbox_diagonal(source_n) == pytest.approx(1.0)
    assert _bbox_diagonal(target_n) / _bbox_diagonal(source_n) == pytest.approx(0.4)
    np.testing.assert_allclose((target_n.max(0) + target_n.min(0)) / 2, 0.0, atol=1e-14)  # own centre
    np.testing.assert_allclose(target_norm.undo(target_n), target)


def test_zero_size_mesh_is_refused():
    with pytest.raises(ValueError, match=r"zero-size mesh: all 1 vertices are at \[1.0, 2.0, 3.0\]"):
        Normalization.fit(np.array([[1.0, 2.0, 3.0]]))
    with pytest.raises(ValueError, match="zero-size mesh: all 4 vertices"):
        Normalization.fit(np.ones((4, 3)))
    with pytest.raises(ValueError, match="zero-size"):
        Normalization.fit_pair(np.ones((4, 3)), np.zeros((4, 3)))


def test_bad_input_is_refused(points):
    with pytest.raises(ValueError, match="0 vertices"):
        Normalization.fit(np.zeros((0, 3)))
    bad = points.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        Normalization.fit(bad)
    for scale in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="scale must be a positive finite number"):
            Normalization.fit(points, scale=scale)
    with pytest.raises(ValueError, match="center must be finite"):
        Normalization(np.array([0.0, np.inf, 0.0]), 1.0)
