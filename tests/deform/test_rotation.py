"""Tests for ud2e.deform.rotation: 6-D codes <-> rotation matrices."""

import inspect

import pytest
import torch

from ud2e.deform.rotation import IDENTITY_6D, matrix_to_rotation_6d, rotation_6d_to_matrix


def _random_rotations(n: int, generator: torch.Generator) -> torch.Tensor:
    """Rotations from QR of Gaussian matrices (independent of the function under test), det fixed to +1."""
    q, r = torch.linalg.qr(torch.randn(n, 3, 3, generator=generator, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r, dim1=-2, dim2=-1))[:, None, :]
    flip = torch.linalg.det(q) < 0
    q[flip, :, 0] *= -1
    return q


def _assert_proper_rotation(rot: torch.Tensor, atol: float) -> None:
    eye = torch.eye(3, dtype=rot.dtype).expand_as(rot)
    assert torch.allclose(rot @ rot.transpose(-1, -2), eye, atol=atol)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(rot.shape[:-2], dtype=rot.dtype), atol=atol)


def test_random_codes_give_orthonormal_matrices_with_det_one():
    gen = torch.Generator().manual_seed(0)
    d6 = torch.randn(2000, 6, generator=gen) * torch.rand(2000, 1, generator=gen) * 10
    rot = rotation_6d_to_matrix(d6)
    assert rot.shape == (2000, 3, 3) and rot.dtype == torch.float32
    _assert_proper_rotation(rot, atol=1e-5)


def test_rows_follow_gram_schmidt_hand_value():
    # first row (0, 3, 0) -> (0, 1, 0); second (1, 1, 0) minus its projection -> (1, 0, 0); third = cross.
    rot = rotation_6d_to_matrix(torch.tensor([0.0, 3.0, 0.0, 1.0, 1.0, 0.0]))
    expected = torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    assert torch.allclose(rot, expected, atol=1e-7)


def test_identity_code_gives_identity():
    rot = rotation_6d_to_matrix(torch.tensor(IDENTITY_6D, dtype=torch.float64))
    assert torch.equal(rot, torch.eye(3, dtype=torch.float64))


def test_batch_dimensions_are_kept():
    d6 = torch.randn(2, 5, 6, generator=torch.Generator().manual_seed(1))
    assert rotation_6d_to_matrix(d6).shape == (2, 5, 3, 3)
    assert matrix_to_rotation_6d(rotation_6d_to_matrix(d6)).shape == (2, 5, 6)


def test_matrix_to_6d_to_matrix_round_trip():
    rot = _random_rotations(500, torch.Generator().manual_seed(2))
    d6 = matrix_to_rotation_6d(rot)
    assert torch.equal(d6[:, :3], rot[:, 0]) and torch.equal(d6[:, 3:], rot[:, 1])
    assert torch.allclose(rotation_6d_to_matrix(d6), rot, atol=1e-12)


def test_6d_to_matrix_to_6d_keeps_normalized_rows():
    d6 = torch.randn(100, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    again = matrix_to_rotation_6d(rotation_6d_to_matrix(d6))
    a1 = d6[:, :3] / d6[:, :3].norm(dim=1, keepdim=True)
    assert torch.allclose(again[:, :3], a1, atol=1e-12)
    assert torch.allclose((again[:, :3] * again[:, 3:]).sum(1), torch.zeros(100, dtype=torch.float64), atol=1e-12)


@pytest.mark.parametrize(
    "code",
    [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # everything zero
        [1.0, 0.0, 0.0, 2.0, 0.0, 0.0],  # second row parallel to the first
        [0.0, 1.0, 0.0, 0.0, -1e-12, 0.0],  # anti-parallel and tiny
        [1e-12, 0.0, 0.0, 0.0, 1.0, 0.0],  # first row below eps
        [0.0, 0.0, 1.0, 0.0, 0.0, 5.0],
    ],
)
def test_degenerate_codes_still_give_rotations_and_finite_gradients(code):
    d6 = torch.tensor(code, dtype=torch.float64, requires_grad=True)
    rot = rotation_6d_to_matrix(d6)
    assert torch.isfinite(rot).all()
    _assert_proper_rotation(rot, atol=1e-9)
    rot.sum().backward()
    assert torch.isfinite(d6.grad).all()


def test_gradcheck_float64():
    d6 = torch.randn(4, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(4), requires_grad=True)
    assert torch.autograd.gradcheck(rotation_6d_to_matrix, (d6,))


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match=r"d6 must be \(\.\.\., 6\), got \(4, 5\)"):
        inspect.unwrap(rotation_6d_to_matrix)(torch.zeros(4, 5))
    with pytest.raises(ValueError, match=r"rot must be \(\.\.\., 3, 3\), got \(2, 3, 4\)"):
        inspect.unwrap(matrix_to_rotation_6d)(torch.zeros(2, 3, 4))
    with pytest.raises((TypeError, ValueError), match="d6"):  # caught by the shape annotation under the test hook
        rotation_6d_to_matrix(torch.zeros(4, 5))
