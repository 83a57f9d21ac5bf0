"""Label-free functional-map terms on the map a deformation induces (SURFMNet-style, beyond the paper).

A deformed source lying on the target defines a soft pointwise map: every deformed source sample takes a
softmax over the target samples of -|x - y|^2 / tau. Pulling the target's Laplace-Beltrami eigenfunctions
back through it and projecting them onto the source's gives the functional map

    C_ts = pinv(Phi_s) P_st Phi_t        (k_s, k_t): target spectral coefficients -> source coefficients.

The terms ask of C what an isometry gives, without any label:
- orthogonality  |C^T C - I|^2          (the map preserves area);
- commutativity  |C Lambda_t - Lambda_s C|^2, eigenvalues divided by the pair's largest (isometry);
- bijectivity    |C_ts C_st - I|^2, with C_st from the opposite deformation (the two maps are inverse).

Each is a mean over the entries of a k x k matrix, so weights do not depend on k. They see intrinsic
structure that Chamfer cannot (a leg sliding along the surface, a limb folded onto the wrong limb) and are
blind to left-right symmetry, which the deformation's extrinsic fit supplies.

Shapes: deformed samples (S_s, 3), target samples (S_t, 3), pinv (k, S_s), evecs (S_t, k) -> C (k, k).
"""

from __future__ import annotations

import math

import torch
from jaxtyping import Float
from torch import Tensor

__all__ = [
    "bijectivity_loss",
    "commutativity_loss",
    "induced_functional_map",
    "orthogonality_loss",
    "soft_map",
]


def soft_map(
    x: Float[Tensor, "Sx 3"], y: Float[Tensor, "Sy 3"], tau: float | Tensor
) -> Float[Tensor, "Sx Sy"]:
    """Row-stochastic soft map: row i is softmax_j(-|x_i - y_j|^2 / tau).

    Args:
        x: (Sx, 3) points mapped (the deformed source samples).
        y: (Sy, 3) points mapped onto (the target samples).
        tau: temperature in squared units of the points, > 0.

    Returns:
        (Sx, Sy), each row summing to 1, differentiable in x and y.
    """
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y must be (S, D) with the same D, got {tuple(x.shape)} and {tuple(y.shape)}")
    if float(tau) <= 0 or not math.isfinite(float(tau)):
        raise ValueError(f"tau must be a positive finite number, got {float(tau)}")
    squared = torch.cdist(x, y).square()
    return torch.softmax(-squared / tau, dim=1)


def induced_functional_map(
    deformed: Float[Tensor, "Ss 3"],
    target: Float[Tensor, "St 3"],
    src_pinv: Float[Tensor, "K Ss"],
    tgt_evecs: Float[Tensor, "St K2"],
    tau: float | Tensor,
) -> Float[Tensor, "K K2"]:
    """C_ts = pinv(Phi_s) P Phi_t of the soft map from the deformed source samples to the target samples.

    Args:
        deformed: (S_s, 3) source samples after the deformation.
        target: (S_t, 3) target samples.
        src_pinv: (k_s, S_s) pseudo-inverse of the source eigenfunctions at its samples (a constant).
        tgt_evecs: (S_t, k_t) target eigenfunctions at its samples.
        tau: soft-map temperature (squared length units).

    Returns:
        (k_s, k_t) functional map, differentiable in `deformed` (and `target`).
    """
    if src_pinv.shape[1] != deformed.shape[0] or tgt_evecs.shape[0] != target.shape[0]:
        raise ValueError(
            f"src_pinv {tuple(src_pinv.shape)} must match {deformed.shape[0]} deformed samples and tgt_evecs "
            f"{tuple(tgt_evecs.shape)} {target.shape[0]} target samples"
        )
    return src_pinv @ (soft_map(deformed, target, tau) @ tgt_evecs)


def _check_square(c: Tensor, name: str) -> None:
    if c.ndim != 2 or c.shape[0] != c.shape[1]:
        raise ValueError(f"{name} must be a square (k, k) matrix, got {tuple(c.shape)}")


def orthogonality_loss(c: Float[Tensor, "K K"]) -> Float[Tensor, ""]:
    """Mean over entries of (C^T C - I)^2: 0 for an area-preserving map.

    Args:
        c: (k, k) functional map.

    Returns:
        Scalar tensor.
    """
    _check_square(c, "c")
    eye = torch.eye(c.shape[0], dtype=c.dtype, device=c.device)
    return (c.T @ c - eye).square().mean()


def commutativity_loss(
    c: Float[Tensor, "K K"], src_evals: Float[Tensor, " K"], tgt_evals: Float[Tensor, " K"]
) -> Float[Tensor, ""]:
    """Mean over entries of (C Lambda_t - Lambda_s C)^2, eigenvalues divided by the pair's largest.

    Args:
        c: (k, k) functional map C_ts (target coefficients -> source coefficients).
        src_evals: (k,) source eigenvalues (unit-area shape).
        tgt_evals: (k,) target eigenvalues.

    Returns:
        Scalar tensor: 0 when C commutes with the Laplacians (an isometry).
    """
    _check_square(c, "c")
    if src_evals.shape != (c.shape[0],) or tgt_evals.shape != (c.shape[1],):
        raise ValueError(
            f"eigenvalues must be ({c.shape[0]},), got {tuple(src_evals.shape)} and {tuple(tgt_evals.shape)}"
        )
    scale = torch.maximum(src_evals.max(), tgt_evals.max()).clamp(min=1e-12)
    ls, lt = src_evals / scale, tgt_evals / scale
    return (c * lt.unsqueeze(0) - ls.unsqueeze(1) * c).square().mean()


def bijectivity_loss(c_ts: Float[Tensor, "K K"], c_st: Float[Tensor, "K K"]) -> Float[Tensor, ""]:
    """Mean over entries of (C_ts C_st - I)^2: 0 when the two directions' maps are inverse.

    Args:
        c_ts: (k, k) map of the source -> target deformation (target coefficients -> source).
        c_st: (k, k) map of the target -> source deformation (source coefficients -> target).

    Returns:
        Scalar tensor.
    """
    _check_square(c_ts, "c_ts")
    _check_square(c_st, "c_st")
    if c_ts.shape != c_st.shape:
        raise ValueError(f"c_ts and c_st must have one shape, got {tuple(c_ts.shape)} and {tuple(c_st.shape)}")
    eye = torch.eye(c_ts.shape[0], dtype=c_ts.dtype, device=c_ts.device)
    return (c_ts @ c_st - eye).square().mean()
