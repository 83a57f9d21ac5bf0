"""Bounded maximum mean discrepancy L_Feat (section 3.3, eqs. 5-6).

Eq. 5 is the (squared) MMD between the target's encoder features X_t (K_t rows) and the features Y_t
(K_s rows) synthesized by the extrinsic decoder, with the multi-scale RBF kernel
kappa(a, b) = sum_i exp(-|a - b|^2 / (2 sigma_i^2)). The estimate used is the biased V-statistic

    M(X, Y) = mean_{i,j} kappa(x_i, x_j) + mean_{i,j} kappa(y_i, y_j) - 2 mean_{i,j} kappa(x_i, y_j),

diagonal terms included, which is >= 0 and exactly 0 when X = Y. No square root is taken. Eq. 6 bounds it
from below: L = max(0, M - beta), so features are not pushed to match beyond beta.

Kernel scale. The paper's bandwidths 1 to 4 assume features of unit scale. The network's node features are
not: squared distances between them were about 1500 at trained weights, where every kernel value is about
1e-14. There the cross term K_xy, the only part that pulls Y towards X, is dead, and only the K_xx + K_yy
repulsion acts (measured: feature norms grew from 10 to 32 during training, the MMD never fell below beta,
and the exp() of arguments near -1000 took 60% of a training step). So `bounded_mmd_loss` measures distances
in units of their median (the median heuristic, detached, over both sets), `scale="median"`; the paper's
five bandwidths then multiply that unit. It also reads at most `max_rows` evenly spaced rows of each set,
which keeps the cost at a few ms for any mesh size. `mmd(..., scale=1.0)` is the paper's formula verbatim.

Shapes: x (Nx, C), y (Ny, C), x_batch (Nx,), y_batch (Ny,) -> scalar.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from jaxtyping import Float, Int
from torch import Tensor

from ud2e.losses._batch import check_points, check_same_dtype, mesh_slices, resolve_batch

MMD_SIGMAS: tuple[float, ...] = (1.0, math.sqrt(2.0), 2.0, 2.0 * math.sqrt(2.0), 4.0)


def _validate_sigmas(sigmas: Sequence[float]) -> tuple[float, ...]:
    values = tuple(float(s) for s in sigmas)
    if len(values) == 0 or not all(math.isfinite(s) and s > 0 for s in values):
        raise ValueError(f"sigmas must be a non-empty sequence of positive finite numbers, got {sigmas!r}")
    return values


def _check_pair(x: Tensor, y: Tensor) -> None:
    check_points(x, "x", "Nx", dim=None)
    check_points(y, "y", "Ny", dim=None)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y must have the same channels, got {tuple(x.shape)} and {tuple(y.shape)}")
    check_same_dtype(x, y, "x", "y")


def _mmd(x: Tensor, y: Tensor, sigmas: tuple[float, ...], scale: float | str = 1.0) -> Tensor:
    """V-statistic MMD of one pair; inputs already checked. `scale`: a number, or "median" (heuristic)."""
    z = torch.cat([x, y])  # (Nx + Ny, C)
    norms = z.square().sum(dim=1)
    # All pairwise squared distances from one matmul, shared by every kernel scale.
    squared = (norms.unsqueeze(1) + norms.unsqueeze(0) - 2.0 * (z @ z.T)).clamp(min=0.0)
    if scale == "median":
        with torch.no_grad():
            rows, cols = torch.triu_indices(len(z), len(z), offset=1, device=z.device)
            unit = squared[rows, cols].median().clamp(min=torch.finfo(z.dtype).tiny) if len(z) > 1 else 1.0
    else:
        unit = float(scale)
    kernel = sum(torch.exp(squared * (-0.5 / (sigma**2 * unit))) for sigma in sigmas)
    # w^T K w with w = (1/Nx, ..., 1/Nx, -1/Ny, ..., -1/Ny) is mean Kxx + mean Kyy - 2 mean Kxy.
    weight = torch.cat([z.new_full((x.shape[0],), 1.0 / x.shape[0]), z.new_full((y.shape[0],), -1.0 / y.shape[0])])
    return weight @ kernel @ weight


def _validate_scale(scale: float | str) -> float | str:
    if scale == "median":
        return scale
    if isinstance(scale, str) or not (math.isfinite(float(scale)) and float(scale) > 0):
        raise ValueError(f"scale must be 'median' or a positive number, got {scale!r}")
    return float(scale)


def _spread_rows(n: int, max_rows: int | None, device: torch.device) -> Tensor | None:
    """At most `max_rows` evenly spaced row indices of n (None: all rows)."""
    if max_rows is None or n <= max_rows:
        return None
    return torch.linspace(0, n - 1, max_rows, device=device).round().long()


def mmd(
    x: Float[Tensor, "Nx C"],
    y: Float[Tensor, "Ny C"],
    sigmas: Sequence[float] = MMD_SIGMAS,
    *,
    scale: float | str = 1.0,
) -> Float[Tensor, ""]:
    """Biased (V-statistic) squared MMD of eq. 5 between two feature sets, multi-scale RBF kernel.

    Args:
        x: (Nx, C) samples of the first distribution (X_t).
        y: (Ny, C) samples of the second (Y_t); Ny may differ from Nx.
        sigmas: kernel bandwidths; the paper's five are the default.
        scale: the unit of squared distances: 1.0 (the paper's kernel as written) or "median" (the median
            pairwise squared distance of x and y together, without gradient).

    Returns:
        Scalar tensor, >= 0 up to rounding, differentiable in x and y.
    """
    _check_pair(x, y)
    return _mmd(x, y, _validate_sigmas(sigmas), _validate_scale(scale))


def bounded_mmd_loss(
    x: Float[Tensor, "Nx C"],
    y: Float[Tensor, "Ny C"],
    x_batch: Int[Tensor, " Nx"] | None = None,
    y_batch: Int[Tensor, " Ny"] | None = None,
    *,
    sigmas: Sequence[float] = MMD_SIGMAS,
    beta: float = 0.01,
    scale: float | str = "median",
    max_rows: int | None = 160,
) -> Float[Tensor, ""]:
    """Eq. 6: max(0, M(x_b, y_b) - beta) for every pair b of the batch, averaged over pairs.

    Below the bound the loss is 0 with an exactly zero gradient (hinge).

    Args:
        x: (Nx, C) features X_t of B packed pairs (pair b has K_t rows).
        y: (Ny, C) features Y_t of the same B pairs (pair b has K_s rows).
        x_batch: (Nx,) sorted pair id of every row of x; None for one pair.
        y_batch: (Ny,) sorted pair id of every row of y; None for one pair.
        sigmas: kernel bandwidths (default: the paper's 1, sqrt 2, 2, 2 sqrt 2, 4), in units of `scale`.
        beta: the bound, >= 0 (the paper uses 0.01).
        scale: unit of squared distances, "median" (default, see the module docstring) or a number.
        max_rows: at most this many evenly spaced rows of each set per pair enter the estimate (None: all).

    Returns:
        Scalar tensor, differentiable in x and y.
    """
    _check_pair(x, y)
    sigmas = _validate_sigmas(sigmas)
    scale = _validate_scale(scale)
    if not (math.isfinite(beta) and beta >= 0):
        raise ValueError(f"beta must be a finite number >= 0, got {beta}")
    if max_rows is not None and max_rows < 2:
        raise ValueError(f"max_rows must be None or >= 2, got {max_rows}")
    x_batch, num_x = resolve_batch(x_batch, x.shape[0], x.device, "x_batch")
    y_batch, num_y = resolve_batch(y_batch, y.shape[0], y.device, "y_batch")
    if num_x != num_y:
        raise ValueError(f"x_batch has {num_x} pairs but y_batch has {num_y}")
    slices = [(slice(None), slice(None))] if num_x == 1 else zip(mesh_slices(x_batch, num_x), mesh_slices(y_batch, num_y))
    losses = []
    for xs, ys in slices:
        xb, yb = x[xs], y[ys]
        rows_x, rows_y = _spread_rows(len(xb), max_rows, x.device), _spread_rows(len(yb), max_rows, y.device)
        xb = xb if rows_x is None else xb[rows_x]
        yb = yb if rows_y is None else yb[rows_y]
        losses.append(torch.relu(_mmd(xb, yb, sigmas, scale) - beta))
    return losses[0] if len(losses) == 1 else torch.stack(losses).mean()
