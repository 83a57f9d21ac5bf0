"""The route's dense step (`ud2e.core.route._dense_read`, `ud2e.deform.surface_fit`) with the bundled model: a
small body matched onto another pose of itself (vertex k <-> vertex k) lands closer to the truth with it than
without (`--surface-rounds 0`, the map read from the functional map anchored to the refit)."""

import numpy as np
import pytest

from ud2e.core.route import surface_rings
from ud2e.data.posed import one_person_poses
from ud2e.match import Matcher, MatchOptions


@pytest.fixture(scope="module")
def matcher():
    return Matcher.from_checkpoint()


def _error_cm(result, target_verts) -> float:
    return 100 * float(np.linalg.norm(target_verts[result.correspondence] - target_verts, axis=1).mean())


@pytest.mark.parametrize("seed", [0, 3])
def test_the_dense_step_lands_closer_to_the_truth(matcher, seed):
    """Measured with the defaults (one round, reach 0.07: 3 edges here) 0.72 -> 0.36 cm (seed 0) and 0.62 ->
    0.28 cm (seed 3); seeds 1 and 2: 1.07 -> 0.74, 0.96 -> 0.71."""
    source, target = one_person_poses(2, seed=seed)
    src = (np.asarray(source.verts, dtype=np.float64), np.asarray(source.faces))
    tgt = (np.asarray(target.verts, dtype=np.float64), np.asarray(target.faces))
    assert surface_rings(*tgt) == 3  # the 2757-vertex body: the step is on
    plain = matcher.match(src, tgt, MatchOptions(picture=False, surface_rounds=0))
    dense = matcher.match(src, tgt, MatchOptions(picture=False))
    assert _error_cm(dense, tgt[0]) < 0.8 * _error_cm(plain, tgt[0])
    fit = dense.report["fit"]
    assert fit["surface_rounds"] == 1 and 0 < fit["surface_gap_after"] < 0.01  # metres: under a centimetre
    assert "surface_rounds" not in plain.report["fit"]


def test_surface_rings_span_the_reach_or_nothing():
    """Flat unit grids of known edges: the rings are SURFACE_REACH x sqrt(area) over the mean edge (naive:
    every triangle's three sides), rounded and capped; a grid whose edges exceed the reach gets none."""
    from ud2e.core import route
    from tests.deform.test_surface_fit import sheet

    for n, expected in ((15, 0), (81, 5), (301, route.SURFACE_MAX_RINGS)):
        verts, faces = sheet(0.0, n)
        sides = [np.linalg.norm(verts[a] - verts[b]) for a, b, c in faces for a, b in ((a, b), (b, c), (c, a))]
        span = route.SURFACE_REACH * 1.0 / np.mean(sides)  # the grid's area is 1
        assert surface_rings(verts, faces) == expected == (0 if span < 1 else min(round(span), route.SURFACE_MAX_RINGS))
