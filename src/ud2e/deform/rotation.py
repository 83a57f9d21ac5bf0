"""Continuous 6-D rotation representation (Zhou et al., CVPR 2019), as used by the deformation decoder.

The six numbers are the first two ROWS of the rotation matrix. Gram-Schmidt turns any 6-vector into a proper
rotation: the first row is normalized, the second is made orthogonal to it and normalized, and the third row is
their cross product, so ``det(R) = +1`` by construction.

Shapes: ``d6 (*batch, 6)`` <-> ``R (*batch, 3, 3)``.
"""

from __future__ import annotations

import torch
from jaxtyping import Float
from torch import Tensor

__all__ = ["IDENTITY_6D", "matrix_to_rotation_6d", "rotation_6d_to_matrix"]

#: The 6-D code of the identity rotation: rows (1, 0, 0) and (0, 1, 0).
IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


def _normalize_or(x: Tensor, fallback: Tensor, eps: float) -> Tensor:
    """``x / |x|`` where ``|x| > eps``, else ``fallback`` (already a unit vector); finite gradients either way."""
    norm = torch.linalg.vector_norm(x, dim=-1, keepdim=True)
    unit = x / norm.clamp_min(eps)
    return torch.where(norm > eps, unit, fallback)


def _any_perpendicular(b1: Tensor) -> Tensor:
    """A unit vector perpendicular to the unit vector ``b1``: cross with the axis least aligned with it."""
    x_axis = torch.zeros_like(b1)
    x_axis[..., 0] = 1.0
    y_axis = torch.zeros_like(b1)
    y_axis[..., 1] = 1.0
    axis = torch.where(b1[..., :1].abs() < 0.9, x_axis, y_axis)
    perp = torch.linalg.cross(b1, axis, dim=-1)
    return perp / torch.linalg.vector_norm(perp, dim=-1, keepdim=True)


def rotation_6d_to_matrix(d6: Float[Tensor, "*batch 6"], eps: float = 1e-8) -> Float[Tensor, "*batch 3 3"]:
    """Map 6-D codes to rotation matrices by Gram-Schmidt.

    Degenerate input (a first row shorter than ``eps``, or a second row parallel to the first) still gives a
    proper rotation: the missing direction is replaced by a fixed perpendicular one, so the output is always
    orthonormal with determinant +1 and never NaN.

    Args:
        d6: first two rows of the rotation, ``(r00, r01, r02, r10, r11, r12)``.
        eps: norms below this count as zero.

    Returns:
        Rotation matrices whose first two rows are the normalized, orthogonalized halves of ``d6``.
    """
    if d6.shape[-1] != 6:
        raise ValueError(f"d6 must be (..., 6), got {tuple(d6.shape)}")
    a1, a2 = d6[..., :3], d6[..., 3:]
    x_axis = torch.zeros_like(a1)
    x_axis[..., 0] = 1.0
    b1 = _normalize_or(a1, x_axis, eps)
    a2_perp = a2 - (b1 * a2).sum(dim=-1, keepdim=True) * b1
    b2 = _normalize_or(a2_perp, _any_perpendicular(b1), eps)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-2)


def matrix_to_rotation_6d(rot: Float[Tensor, "*batch 3 3"]) -> Float[Tensor, "*batch 6"]:
    """Encode rotation matrices as their first two rows (the inverse of :func:`rotation_6d_to_matrix`).

    Args:
        rot: rotation matrices.

    Returns:
        ``rot[..., :2, :]`` flattened to six numbers.
    """
    if rot.shape[-2:] != (3, 3):
        raise ValueError(f"rot must be (..., 3, 3), got {tuple(rot.shape)}")
    return rot[..., :2, :].reshape(*rot.shape[:-2], 6)
