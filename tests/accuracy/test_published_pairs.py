"""A guard on the README's accuracy: a few FAUST and FAUST_r pairs through the default route (`Matcher.match` on
the files, as `benchmarks/faust_matching.py` and `benchmarks/faust_r_matching.py` match them) land near the
errors those benchmarks measured for them. A route that gets worse fails here (with the dense step switched off,
`surface_rounds=0`, every pair below is 25-55% worse); one that gets better fails too, so that the numbers here and
in the README are measured again. Skips when ../shared/data is absent (research use only: read in place)."""

from pathlib import Path

import numpy as np
import pytest

from ud2e.data.datasets import FaustRegistrations, FaustRemeshed
from ud2e.match import Matcher, MatchOptions
from ud2e.mesh.geodesic import normalized_pair_distances

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
TOLERANCE = 0.1  # of the measured error, either way

# (source, target): error measured by the benchmarks' commands (docs/BENCHMARKS.md "The dense step", 2026-12-25),
# and the route before the dense step on the same pair
FAUST_PAIRS = {(0, 25): (1.491, 2.169), (1, 32): (1.424, 2.188)}  # mean error, cm, over all 6890 vertices
FAUST_R_PAIRS = {(0, 18): (1.887, 2.465), (1, 25): (1.889, 2.383)}  # geodesic x100 over the .vts rows


@pytest.fixture(scope="module")
def matcher():
    return Matcher.from_checkpoint()


def _matched(matcher, data, pair: tuple[int, int]):
    """The pair's default-route result on its files, and the target shape."""
    i, j = pair
    return matcher.match(str(data.path(i)), str(data.path(j)), MatchOptions(picture=False)), data[j]


@pytest.mark.skipif(not (DATA / "faust").is_dir(), reason="FAUST registrations (../shared/data) absent")
@pytest.mark.parametrize("pair", sorted(FAUST_PAIRS))
def test_faust_pairs_keep_their_error(matcher, pair):
    result, target = _matched(matcher, FaustRegistrations(DATA / "faust"), pair)
    verts = np.asarray(target.verts, dtype=np.float64)
    error = 100 * float(np.linalg.norm(verts[result.correspondence] - verts, axis=1).mean())
    assert error == pytest.approx(FAUST_PAIRS[pair][0], rel=TOLERANCE)


@pytest.mark.skipif(not (DATA / "faust_r").is_dir(), reason="FAUST_r (../shared/data) absent")
@pytest.mark.parametrize("pair", sorted(FAUST_R_PAIRS))
def test_faust_r_pairs_keep_their_error(matcher, pair):
    data = FaustRemeshed(DATA / "faust_r")
    result, target = _matched(matcher, data, pair)
    rows = result.correspondence[np.asarray(data[pair[0]].gt_index)]
    geo, _ = normalized_pair_distances(np.asarray(target.verts, dtype=np.float64), np.asarray(target.faces), rows,
                                       np.asarray(target.gt_index))
    assert 100 * float(np.mean(geo)) == pytest.approx(FAUST_R_PAIRS[pair][0], rel=TOLERANCE)
