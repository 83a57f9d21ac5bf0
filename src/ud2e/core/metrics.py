"""Evaluation measures of the paper (section 4.3), in the units of the inputs (the CLI reports cm).

- R_Gt: mean Euclidean distance between ground-truth point pairs of the reconstruction and the target.
- R_Ch: Chamfer distance between reconstruction and target, the mean of the two one-sided mean nearest
  distances (not squared, so that it reads in cm like the other three).
- C_De: mean distance between deformed source points and their ground-truth points on the target.
- C_Pr: the same after projecting each deformed point onto the target (its nearest target vertex), i.e. the
  error of the correspondence the method outputs.
R_Gt and C_De are the same formula; the paper calls it R_Gt when the source is a fixed template.

Shapes: deformed (V_s, 3), target (V_t, 3), gt_src (R,), gt_tgt (R,) index rows of corresponding points.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float, Int
from scipy.spatial import cKDTree


def _check(deformed: np.ndarray, target: np.ndarray, gt_src: np.ndarray, gt_tgt: np.ndarray) -> None:
    if deformed.ndim != 2 or deformed.shape[1] != 3 or target.ndim != 2 or target.shape[1] != 3:
        raise ValueError(f"points must be (V, 3), got {deformed.shape} and {target.shape}")
    if gt_src.shape != gt_tgt.shape or gt_src.ndim != 1 or len(gt_src) == 0:
        raise ValueError(f"ground truth rows must be two equal non-empty (R,) arrays, got {gt_src.shape}, {gt_tgt.shape}")


def deformation_error(
    deformed: Float[np.ndarray, "Vs 3"],
    target: Float[np.ndarray, "Vt 3"],
    gt_src: Int[np.ndarray, " R"],
    gt_tgt: Int[np.ndarray, " R"],
) -> float:
    """C_De (and R_Gt): mean |deformed[gt_src[k]] - target[gt_tgt[k]]|."""
    _check(deformed, target, gt_src, gt_tgt)
    return float(np.linalg.norm(deformed[gt_src] - target[gt_tgt], axis=1).mean())


def nearest_target_vertex(
    deformed: Float[np.ndarray, "Vs 3"], target: Float[np.ndarray, "Vt 3"]
) -> Int[np.ndarray, " Vs"]:
    """The correspondence a deformation implies: each deformed source vertex's nearest target vertex."""
    return cKDTree(np.asarray(target, dtype=np.float64)).query(np.asarray(deformed, dtype=np.float64))[1]


def projection_error(
    deformed: Float[np.ndarray, "Vs 3"],
    target: Float[np.ndarray, "Vt 3"],
    gt_src: Int[np.ndarray, " R"],
    gt_tgt: Int[np.ndarray, " R"],
) -> float:
    """C_Pr: mean |target[nn(deformed[gt_src[k]])] - target[gt_tgt[k]]|."""
    _check(deformed, target, gt_src, gt_tgt)
    match = nearest_target_vertex(deformed[gt_src], target)
    return float(np.linalg.norm(target[match] - target[gt_tgt], axis=1).mean())


def chamfer_error(a: Float[np.ndarray, "Va 3"], b: Float[np.ndarray, "Vb 3"]) -> float:
    """R_Ch: 0.5 * (mean_a min_b |a - b| + mean_b min_a |b - a|)."""
    if len(a) == 0 or len(b) == 0:
        raise ValueError("chamfer_error needs two non-empty point sets")
    d_ab = cKDTree(b).query(a)[0]
    d_ba = cKDTree(a).query(b)[0]
    return float(0.5 * (d_ab.mean() + d_ba.mean()))
