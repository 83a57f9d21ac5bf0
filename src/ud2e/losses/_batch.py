"""Packed-batch helpers shared by the losses (private).

A packed batch (PyG style) concatenates the elements of B meshes and gives each element's mesh in a sorted
`batch` vector with values 0..B-1; `batch=None` means a single mesh. Every loss reduces per mesh first and
then averages over meshes, so a small mesh weighs as much as a large one.

Shapes: batch (M,) long; values (M,) float -> scalar.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def check_points(points: Tensor, name: str, rows: str, dim: int | None = 3) -> None:
    """Raise ValueError unless `points` is a non-empty (rows, dim) floating tensor (any dim when dim is None)."""
    expected = f"({rows}, C)" if dim is None else f"({rows}, {dim})"
    if points.ndim != 2 or (dim is not None and points.shape[1] != dim):
        raise ValueError(f"{name} must be {expected}, got {tuple(points.shape)}")
    if points.shape[0] == 0:
        raise ValueError(f"{name} is empty, got {tuple(points.shape)}")
    if not points.is_floating_point():
        raise ValueError(f"{name} must be a floating tensor, got {points.dtype}")


def check_same_dtype(a: Tensor, b: Tensor, name_a: str, name_b: str) -> None:
    """Raise ValueError when two tensors that are combined have different dtypes."""
    if a.dtype != b.dtype:
        raise ValueError(f"{name_a} and {name_b} must have the same dtype, got {a.dtype} and {b.dtype}")


def resolve_batch(batch: Tensor | None, num: int, device: torch.device, name: str) -> tuple[Tensor, int]:
    """Validate a packed-batch vector and return it as a long tensor with the number of meshes.

    Args:
        batch: (num,) integer mesh id of every element, sorted, covering 0..B-1 with no mesh left empty; None
            for a single mesh.
        num: number of elements the vector must describe.
        device: device of the elements (the returned vector lives there).
        name: argument name used in error messages.

    Returns:
        (batch as long, B).
    """
    if batch is None:
        return torch.zeros(num, dtype=torch.long, device=device), 1
    if batch.ndim != 1 or batch.shape[0] != num:
        raise ValueError(f"{name} must be ({num},), got {tuple(batch.shape)}")
    if batch.is_floating_point() or batch.is_complex() or batch.dtype == torch.bool:
        raise ValueError(f"{name} must be an integer tensor, got {batch.dtype}")
    if num == 0:
        raise ValueError(f"{name} is empty")
    batch = batch.long()
    if int(batch[0]) != 0:
        raise ValueError(f"{name} must start at mesh 0, got {int(batch[0])}")
    if num > 1 and bool((batch[1:] < batch[:-1]).any()):
        raise ValueError(f"{name} must be sorted (non-decreasing)")
    counts = torch.bincount(batch)
    if bool((counts == 0).any()):
        missing = torch.nonzero(counts == 0).flatten().tolist()
        raise ValueError(f"{name} skips mesh ids {missing}; ids must be consecutive 0..B-1")
    return batch, int(counts.shape[0])


def check_edge_index(edge_index: Tensor, num_verts: int, batch: Tensor, name: str = "edge_index") -> None:
    """Raise ValueError unless `edge_index` is a non-empty (2, E) integer tensor of in-range, within-mesh edges."""
    if edge_index.ndim != 2 or edge_index.shape[0] != 2:
        raise ValueError(f"{name} must be (2, E), got {tuple(edge_index.shape)}")
    if edge_index.shape[1] == 0:
        raise ValueError(f"{name} is empty, got {tuple(edge_index.shape)}")
    if edge_index.is_floating_point() or edge_index.is_complex() or edge_index.dtype == torch.bool:
        raise ValueError(f"{name} must be an integer tensor, got {edge_index.dtype}")
    low, high = int(edge_index.min()), int(edge_index.max())
    if low < 0 or high >= num_verts:
        raise ValueError(f"{name} must index 0..{num_verts - 1}, got values in [{low}, {high}]")
    if bool((batch[edge_index[0]] != batch[edge_index[1]]).any()):
        raise ValueError(f"{name} has edges joining different meshes of the batch")


def mean_per_mesh(values: Tensor, batch: Tensor, num_meshes: int, what: str) -> Tensor:
    """Mean of `values` within each mesh, then the mean over meshes (a scalar, differentiable in `values`).

    Args:
        values: (M,) one value per element.
        batch: (M,) long mesh id of every element.
        num_meshes: B.
        what: what the elements are, for the error raised when a mesh has none.
    """
    if num_meshes == 1:
        if values.shape[0] == 0:
            raise ValueError(f"the mesh has no {what}")
        return values.mean()
    counts = torch.bincount(batch, minlength=num_meshes)
    if bool((counts == 0).any()):
        missing = torch.nonzero(counts == 0).flatten().tolist()
        raise ValueError(f"meshes {missing} of the batch have no {what}")
    sums = values.new_zeros(num_meshes).index_add(0, batch, values)
    return (sums / counts.to(values.dtype)).mean()


def mesh_slices(batch: Tensor, num_meshes: int) -> list[slice]:
    """Contiguous slice of every mesh of a sorted batch vector."""
    counts = torch.bincount(batch, minlength=num_meshes).tolist()
    starts = np.concatenate([[0], np.cumsum(counts)]).tolist()
    return [slice(starts[b], starts[b + 1]) for b in range(num_meshes)]


def check_deformed_mesh(
    deformed: Tensor, rest: Tensor, edge_index: Tensor, batch: Tensor | None
) -> tuple[Tensor, int]:
    """Checks shared by the mesh regularizers (edge, Laplacian); returns the resolved batch and mesh count."""
    check_points(deformed, "deformed", "V")
    check_points(rest, "rest", "V")
    if rest.shape != deformed.shape:
        raise ValueError(f"rest must match deformed {tuple(deformed.shape)}, got {tuple(rest.shape)}")
    check_same_dtype(deformed, rest, "deformed", "rest")
    batch, num_meshes = resolve_batch(batch, deformed.shape[0], deformed.device, "batch")
    check_edge_index(edge_index, deformed.shape[0], batch)
    return batch, num_meshes
