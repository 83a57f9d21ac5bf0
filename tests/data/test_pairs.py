"""Pair lists, checked against a naive double loop."""

import numpy as np
import pytest

from ud2e.data.pairs import _validate_kind, faust_pairs, sample_pairs


class People:
    """A dataset stand-in: only `len` and `subject(i)` matter for pair lists."""

    name = "people"

    def __init__(self, subjects):
        self.subjects = list(subjects)

    def __len__(self):
        return len(self.subjects)

    def subject(self, i):
        return self.subjects[i]


class NoSubjects:
    name = "folder"

    def __len__(self):
        return 4


def naive_pairs(subjects, kind):
    n = len(subjects)
    keep = {"intra": lambda a, b: a == b, "inter": lambda a, b: a != b, "all": lambda a, b: True}[kind]
    return [(i, j) for i in range(n) for j in range(n) if i != j and keep(subjects[i], subjects[j])]


FAUST_SUBJECTS = [k // 10 for k in range(100)]


def test_faust_counts_and_subjects():
    ds = People(FAUST_SUBJECTS)
    intra, inter, every = (faust_pairs(ds, kind) for kind in ("intra", "inter", "all"))
    assert (len(intra), len(inter), len(every)) == (10 * 10 * 9, 100 * 90, 100 * 99)
    assert all(i != j and ds.subject(i) == ds.subject(j) for i, j in intra)
    assert all(ds.subject(i) != ds.subject(j) for i, j in inter)
    assert sorted(intra + inter) == every
    assert intra == naive_pairs(FAUST_SUBJECTS, "intra")


@pytest.mark.parametrize("kind", ["intra", "inter", "all"])
def test_uneven_subjects_match_naive(kind):
    subjects = ["b", "a", "b", "c", "a", "a", "d", "b"]  # unsorted groups of sizes 3, 3, 1, 1
    assert faust_pairs(People(subjects), kind) == naive_pairs(subjects, kind)


def test_indices_restrict_to_a_split():
    ds = People(FAUST_SUBJECTS)
    pairs = faust_pairs(ds, "intra", indices=range(60, 80))
    assert len(pairs) == 2 * 10 * 9 and all(60 <= i < 80 and 60 <= j < 80 for i, j in pairs)
    assert faust_pairs(ds, "inter", indices=np.array([5, 15, 16])) == [(5, 15), (5, 16), (15, 5), (16, 5)]
    with pytest.raises(ValueError, match="indices repeat shapes"):
        faust_pairs(ds, indices=[1, 1, 2])


def test_pair_list_errors():
    assert len(faust_pairs(NoSubjects(), "all")) == 12
    with pytest.raises(ValueError, match="has no subject"):
        faust_pairs(NoSubjects(), "intra")
    with pytest.raises(ValueError, match="kind must be one of"):
        _validate_kind("cross")  # the public functions reach it when run without the type checker
    with pytest.raises(ValueError, match=r"subject unknown \(None\) for shapes \[1\]"):
        faust_pairs(People([0, None, 0]), "intra")


def test_sample_pairs_seeded_distinct_and_of_the_kind():
    first = sample_pairs(100, 300, seed=7, subjects=FAUST_SUBJECTS, kind="intra")
    assert first == sample_pairs(100, 300, seed=7, subjects=FAUST_SUBJECTS, kind="intra")
    assert first != sample_pairs(100, 300, seed=8, subjects=FAUST_SUBJECTS, kind="intra")
    assert len(set(first)) == 300 and set(first) <= set(naive_pairs(FAUST_SUBJECTS, "intra"))
    every = sample_pairs(20, 380, seed=0)
    assert every == naive_pairs(list(range(20)), "all")
    inter = sample_pairs(100, 50, seed=1, subjects=np.array(FAUST_SUBJECTS), kind="inter")
    assert all(i // 10 != j // 10 for i, j in inter)
    with pytest.raises(ValueError, match="asked for 901 intra pairs, but 100 shapes have only 900"):
        sample_pairs(100, 901, seed=0, subjects=FAUST_SUBJECTS, kind="intra")
    with pytest.raises(ValueError, match="needs the subject of every shape"):
        sample_pairs(10, 5, seed=0, kind="inter")
    with pytest.raises(ValueError, match="one entry per shape"):
        sample_pairs(10, 5, seed=0, subjects=[0, 1], kind="inter")


def test_sample_pairs_large_dataset_needs_no_pair_list():
    pairs = sample_pairs(100_000, 10, seed=3)  # 10^10 pairs: sampling works on pair numbers
    assert len(pairs) == 10 and all(i != j for i, j in pairs)
