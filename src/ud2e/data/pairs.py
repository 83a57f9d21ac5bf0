"""Pair lists for evaluation: every ordered pair, intra- or inter-subject, or a seeded subset.

Training draws its random pairs elsewhere (`ud2e.train.pair_stream.PairStream`, a pure function of the seed,
the rank and the pair number).

An ordered pair (i, j) never has i == j. "intra" pairs share a subject (same person, different pose),
"inter" pairs do not, "all" is both. Pairs are numbered source-major: all targets of source 0 in increasing
order, then source 1, and so on; sampling draws pair numbers, so no list of n^2 pairs is ever built.

Shapes: pair lists are lists of (i, j) int tuples.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from typing import Any, Literal

import numpy as np

PairKind = Literal["intra", "inter", "all"]
_KINDS = ("intra", "inter", "all")


def _validate_kind(kind: str) -> None:
    if kind not in _KINDS:
        raise ValueError(f"kind must be one of {_KINDS}, got {kind!r}")


class _PairNumbering:
    """Bijection between 0..count-1 and the ordered pairs of one kind over n shapes with given subjects."""

    def __init__(self, n_shapes: int, subjects: Sequence[Hashable] | np.ndarray | None, kind: str):
        _validate_kind(kind)
        self.n_shapes, self.kind = n_shapes, kind
        if kind == "all":  # pair number k: source k // (n - 1), the targets skip the source itself
            self.count = n_shapes * (n_shapes - 1) if n_shapes > 1 else 0
            return
        if subjects is None:
            raise ValueError(f"kind={kind!r} needs the subject of every shape; got subjects=None")
        if len(subjects) != n_shapes:
            raise ValueError(f"subjects must have one entry per shape ({n_shapes}), got {len(subjects)}")
        unknown = [i for i, s in enumerate(subjects) if s is None]
        if unknown:
            raise ValueError(f"kind={kind!r}: subject unknown (None) for shapes {unknown[:8]}")
        ids: dict[Hashable, int] = {}
        self.codes = np.array([ids.setdefault(s, len(ids)) for s in subjects], dtype=np.int64)
        order = np.argsort(self.codes, kind="stable")  # members of each group, in increasing index order
        bounds = np.searchsorted(self.codes[order], np.arange(len(ids) + 1))
        self.members = [order[bounds[g] : bounds[g + 1]] for g in range(len(ids))]
        sizes = np.diff(bounds)[self.codes]
        per_source = sizes - 1 if kind == "intra" else n_shapes - sizes
        self.starts = np.concatenate([[0], np.cumsum(per_source)])
        self.count = int(self.starts[-1])

    def pair(self, number: int) -> tuple[int, int]:
        """The ordered pair with this number (0 <= number < count)."""
        if self.kind == "all":
            i, r = divmod(number, self.n_shapes - 1)
            return i, r + (r >= i)
        i = int(np.searchsorted(self.starts, number, side="right")) - 1
        r = number - int(self.starts[i])
        group = self.members[int(self.codes[i])]
        if self.kind == "intra":  # r-th member of i's group other than i
            position = int(np.searchsorted(group, i))
            return i, int(group[r + (r >= position)])
        # r-th shape outside i's group: skip every member m_k with m_k - k <= r
        return i, r + int(np.searchsorted(group - np.arange(len(group)), r, side="right"))


def _subjects_of(dataset: Any, indices: Sequence[int] | np.ndarray) -> list[Hashable]:
    if not hasattr(dataset, "subject"):
        raise ValueError(f"dataset {getattr(dataset, 'name', dataset)!r} has no subject(i); cannot split by person")
    return [dataset.subject(int(i)) for i in indices]


def faust_pairs(
    dataset: Any, kind: PairKind = "all", *, indices: Sequence[int] | np.ndarray | None = None
) -> list[tuple[int, int]]:
    """Every ordered pair of distinct shapes of a dataset with subjects (FAUST, FAUST_r, DFAUST, CoMA ...).

    Args:
        dataset: a dataset with `len()` and `subject(i)`.
        kind: "intra" (same subject, different pose), "inter" (different subjects) or "all".
        indices: restrict to these dataset indices (e.g. a validation split), default all.

    Returns:
        Sorted list of (i, j) dataset indices, i != j; for 10 subjects x 10 poses: 900 intra, 9000 inter.
    """
    _validate_kind(kind)
    chosen = list(range(len(dataset))) if indices is None else [int(i) for i in indices]
    if len(set(chosen)) != len(chosen):
        raise ValueError(f"indices repeat shapes: {len(chosen)} given, {len(set(chosen))} distinct")
    subjects = _subjects_of(dataset, chosen) if kind != "all" else None
    numbering = _PairNumbering(len(chosen), subjects, kind)
    pairs = [numbering.pair(k) for k in range(numbering.count)]
    return sorted((chosen[a], chosen[b]) for a, b in pairs)


def sample_pairs(
    n_shapes: int,
    n_pairs: int,
    seed: int,
    *,
    subjects: Sequence[Hashable] | np.ndarray | None = None,
    kind: PairKind = "all",
) -> list[tuple[int, int]]:
    """A seeded subset of distinct ordered pairs (no self pairs, no repeats), for evaluation.

    Args:
        n_shapes: number of shapes; pairs index 0..n_shapes-1.
        n_pairs: how many pairs; at most the number of pairs of that kind.
        seed: the same seed always gives the same pairs.
        subjects: subject of each shape, needed for kind "intra" or "inter".
        kind: "intra", "inter" or "all".

    Returns:
        Sorted list of `n_pairs` (i, j) tuples.
    """
    if n_shapes < 0 or n_pairs < 0:
        raise ValueError(f"n_shapes and n_pairs must be >= 0, got {n_shapes} and {n_pairs}")
    numbering = _PairNumbering(n_shapes, subjects, kind)
    if n_pairs > numbering.count:
        raise ValueError(f"asked for {n_pairs} {kind} pairs, but {n_shapes} shapes have only {numbering.count}")
    numbers = np.random.default_rng(seed).choice(numbering.count, size=n_pairs, replace=False)
    return sorted(numbering.pair(int(k)) for k in numbers)
