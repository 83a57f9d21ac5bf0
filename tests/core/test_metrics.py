"""Tests of ud2e.core.metrics: the paper's four errors on point sets small enough to work out by hand."""

import numpy as np
import pytest
from jaxtyping import TypeCheckError

from ud2e.core.metrics import chamfer_error, deformation_error, nearest_target_vertex, projection_error

# Three target points; the deformed source misses them by 5 (a 3-4-5 triangle), by 1 and by 0; its fourth
# vertex has no ground truth.
TARGET = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
DEFORMED = np.array([[3.0, 4.0, 0.0], [10.0, 0.0, 1.0], [0.0, 10.0, 0.0], [9.0, 8.0, 9.0]])
GT_SRC = np.array([0, 1, 2])
GT_TGT = np.array([0, 1, 2])


def test_deformation_error_is_the_mean_distance_of_the_ground_truth_rows():
    # R_Gt and C_De: (5 + 1 + 0) / 3; the unmatched source row 3 does not count.
    assert deformation_error(DEFORMED, TARGET, GT_SRC, GT_TGT) == pytest.approx(2.0, abs=1e-12)
    # Rows pair by position: swapping the target rows of the last two gives (5 + sqrt(201) + sqrt(200)) / 3.
    swapped = deformation_error(DEFORMED, TARGET, GT_SRC, np.array([0, 2, 1]))
    assert swapped == pytest.approx((5 + np.sqrt(201) + np.sqrt(200)) / 3, abs=1e-12)


def test_projection_error_scores_the_nearest_target_vertex():
    # Each deformed row snaps to its nearest target vertex (0, 1, 2): all three are the right vertex.
    assert nearest_target_vertex(DEFORMED, TARGET).tolist() == [0, 1, 2, 1]
    assert projection_error(DEFORMED, TARGET, GT_SRC, GT_TGT) == 0.0
    # Row 0 now lands nearer vertex 1 (distance 5 against 8.06): its error is |t1 - t0| = 10, the others 0.
    off = DEFORMED.copy()
    off[0] = [7.0, 4.0, 0.0]
    assert projection_error(off, TARGET, GT_SRC, GT_TGT) == pytest.approx(10 / 3, abs=1e-12)


def test_chamfer_error_is_the_mean_of_both_one_sided_means():
    # a -> b: 1 and 3 (nearest of each a); b -> a: 1, 1 (both b nearest a[0]) and 3 -> (2 + 5/3) / 2.
    a = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 4.0]])
    b = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 7.0]])
    assert chamfer_error(a, b) == pytest.approx(0.5 * ((1 + 3) / 2 + (1 + 1 + 3) / 3), abs=1e-12)
    assert chamfer_error(a, a) == 0.0
    with pytest.raises(ValueError, match="non-empty"):
        chamfer_error(a[:0], b)


def test_bad_ground_truth_rows():
    with pytest.raises(ValueError, match="ground truth rows must be two equal non-empty"):
        projection_error(DEFORMED, TARGET, GT_SRC[:0], GT_TGT[:0])
    with pytest.raises(TypeCheckError):  # rows of different lengths: the annotation, checked under the test hook
        deformation_error(DEFORMED, TARGET, GT_SRC, GT_TGT[:2])



def test_a_right_map_onto_a_renumbered_copy_has_no_error_through_the_rows():
    """Two bodies decimated each on its own number their vertices differently: a map that is right scores 0
    through the ground-truth rows, where comparing vertex k with vertex k (the bug of an earlier screen) does
    not (benchmarks/turned_synthetic.py scores maps this way)."""
    verts = np.random.default_rng(1).normal(size=(200, 3))
    perm = np.random.default_rng(0).permutation(len(verts))
    target = verts[perm]  # target vertex m is source vertex perm[m]
    rows_src, rows_tgt = np.arange(len(verts)), np.argsort(perm)  # row k: source k, target argsort(perm)[k]
    right = np.argsort(perm)  # the true map, source vertex -> target vertex
    assert deformation_error(target[right], target, rows_src, rows_tgt) == pytest.approx(0.0)
    assert np.linalg.norm(target[right] - target, axis=1).mean() > 0.1  # vertex k against vertex k
    wrong = np.roll(right, 1)
    assert deformation_error(target[wrong], target, rows_src, rows_tgt) > 0.01
