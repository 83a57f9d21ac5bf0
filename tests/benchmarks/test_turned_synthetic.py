"""The error of benchmarks/turned_synthetic.py goes through the ground-truth rows, not vertex numbers."""

import numpy as np

from benchmarks.turned_synthetic import row_errors, seeded_pairs
from tests.mesh.test_zoomout import bumpy_body


def test_a_right_map_onto_a_renumbered_copy_has_no_error():
    """Two bodies decimated each on its own number their vertices differently: a map that is right scores 0
    through the rows, where comparing vertex k with vertex k (the bug of an earlier screen) does not."""
    verts, _, _ = bumpy_body(2)
    perm = np.random.default_rng(0).permutation(len(verts))
    target = verts[perm]  # target vertex m is source vertex perm[m]
    rows_src = np.arange(len(verts))
    rows_tgt = np.argsort(perm)  # row k: source vertex k, target vertex argsort(perm)[k]
    right = np.argsort(perm)  # the true map, source vertex -> target vertex
    np.testing.assert_allclose(row_errors(rows_src, rows_tgt, right, target), 0.0)
    assert np.linalg.norm(target[right] - target, axis=1).mean() > 0.1  # vertex k against vertex k
    wrong = np.roll(right, 1)
    assert row_errors(rows_src, rows_tgt, wrong, target).mean() > 0.01


def test_pairs_are_seeded_and_distinct():
    pairs = seeded_pairs(20, 5, seed=3)
    assert pairs == seeded_pairs(20, 5, seed=3) and all(i != j for i, j in pairs)
