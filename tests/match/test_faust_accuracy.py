"""The default route's accuracy on a few FAUST and FAUST_r stress pairs (`benchmarks/stress_sets.py`: the target
in a seeded random 3D orientation), each asserted near the error the final code measured, so that a change that
loses accuracy fails here and not only in a benchmark nobody reran. The pairs: two typical ones per set, a pair
the former judge matched wrong (FAUST 018 -> 031: 44.5, now 2.2) and one whose map the former spectral stage
swapped limbs in (001 -> 044: FAUST 7.39, FAUST_r 5.88). None of these right maps is warned about: 018 has its
arms held forward (FAUST pose 8), which the chest test of a given frame takes for a turned body, and the frame
here is estimated. Reads ../shared/data (research use only); skips without it."""

from pathlib import Path

import numpy as np
import pytest

from ud2e.match import Matcher, MatchOptions
from ud2e.mesh.geodesic import normalized_pair_distances
from ud2e.mesh.principal_axes import random_rotations

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "data"
# (set, source, target): geodesic x100 measured with the final code (benchmarks/stress_sets.py, seed 0)
MEASURED = {("faust", 0, 28): 1.58, ("faust", 1, 70): 1.79, ("faust", 18, 31): 2.2, ("faust", 1, 44): 3.13,
            ("faust_r", 0, 28): 2.15, ("faust_r", 0, 45): 2.08, ("faust_r", 1, 44): 3.21}
SLACK = 1.25  # an error may exceed its measured value by 25% (threads and BLAS round differently) and no more

pytestmark = [pytest.mark.faust, pytest.mark.skipif(not (SHARED / "faust_r").is_dir() or not (SHARED / "faust").is_dir(),
                                                    reason="FAUST data (../shared/data) absent")]


@pytest.fixture(scope="module")
def matcher():
    return Matcher.from_checkpoint()


@pytest.mark.parametrize("which", list(MEASURED), ids=lambda w: f"{w[0]}-{w[1]:03d}-{w[2]:03d}")
def test_a_stress_pair_is_matched_as_accurately_as_measured(matcher, which):
    from benchmarks.stress_sets import ROWS, load_dataset, pair_arrays

    name, i, j = which
    src, tgt, src_rows, tgt_rows = pair_arrays(load_dataset(name), i, j, 0, ROWS, 0)
    rotation = random_rotations(np.random.default_rng([0, i, j]), 1)[0]
    result = matcher.match(src, (tgt[0] @ rotation.T, tgt[1]), MatchOptions(picture=False))
    geo, _ = normalized_pair_distances(tgt[0], tgt[1], result.correspondence[src_rows], tgt_rows)
    error = 100 * float(np.mean(geo))
    assert error <= SLACK * MEASURED[which], f"{which}: {error:.2f} against {MEASURED[which]:.2f} measured"
    assert result.report["warnings"] == []
