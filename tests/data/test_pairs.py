"""Pair lists and the random pair stream, checked against a naive double loop."""

import numpy as np
import pytest

from ud2e.data.pairs import RandomPairSampler, _validate_kind, faust_pairs, sample_pairs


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


def test_sampler_is_seeded_and_covers_every_pair():
    stream = RandomPairSampler(10, seed=5).take(3000)
    assert stream == RandomPairSampler(10, seed=5).take(3000)
    assert stream != RandomPairSampler(10, seed=6).take(3000)
    assert all(i != j for i, j in stream)
    assert set(stream) == set(naive_pairs(list(range(10)), "all"))  # 90 pairs, 3000 draws
    counts = np.bincount([i for i, _ in stream], minlength=10)
    assert counts.min() > 200  # sources uniform: 300 expected each


def test_sampler_resumes_exactly():
    sampler = RandomPairSampler(30, seed=11)
    stream = sampler.take(2500)  # crosses two block boundaries
    state = RandomPairSampler(30, seed=11)
    state.take(1000)
    saved = state.state_dict()
    assert saved == {"seed": 11, "position": 1000}
    resumed = RandomPairSampler(30, seed=0)
    resumed.load_state_dict(saved)
    assert resumed.take(1500) == stream[1000:]
    assert RandomPairSampler(30, seed=11, position=2000).take(500) == stream[2000:]
    with pytest.raises(ValueError, match="state must be"):
        resumed.load_state_dict({"position": 3})


def test_sampler_shards_interleave_the_global_stream():
    world = 3
    whole = RandomPairSampler(12, seed=2).take(600)
    shards = [RandomPairSampler(12, seed=2, rank=r, world_size=world).take(200) for r in range(world)]
    for r in range(world):
        assert shards[r] == whole[r::world]
    resumed = RandomPairSampler(12, seed=2, rank=1, world_size=world, position=150)
    assert resumed.take(50) == shards[1][150:]
    with pytest.raises(ValueError, match="need 0 <= rank < world_size"):
        RandomPairSampler(12, seed=2, rank=3, world_size=3)


def test_sampler_kinds():
    intra = RandomPairSampler(100, seed=0, subjects=FAUST_SUBJECTS, kind="intra").take(500)
    assert all(i // 10 == j // 10 and i != j for i, j in intra)
    inter = RandomPairSampler(100, seed=0, subjects=FAUST_SUBJECTS, kind="inter").take(500)
    assert all(i // 10 != j // 10 for i, j in inter)
    with pytest.raises(ValueError, match="1 shapes have no all pairs"):
        RandomPairSampler(1, seed=0)
    with pytest.raises(ValueError, match="have no intra pairs"):
        RandomPairSampler(3, seed=0, subjects=[0, 1, 2], kind="intra")
