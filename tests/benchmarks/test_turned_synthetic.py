"""benchmarks/turned_synthetic.py: its pairs are seeded (its error is ud2e.core.metrics.deformation_error)."""

from benchmarks.turned_synthetic import seeded_pairs


def test_pairs_are_seeded_and_distinct():
    pairs = seeded_pairs(20, 5, seed=3)
    assert pairs == seeded_pairs(20, 5, seed=3) and all(i != j for i, j in pairs)
