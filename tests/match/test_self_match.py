"""What a user expects first: a body matched onto itself comes back as the identity, by the default route and
by the network alone.

Issue 21: at least 95% of the vertices map to themselves and the deformed source stays within 2 mm of the
source (mean over vertices). The network alone does so because its prediction is self-referenced
(`ud2e.core.inference`) and both inputs are prepared alike; its raw prediction does not (the self-trained
model: 31% of the demo source's vertices to themselves, 11 mm mean motion), which the last test checks, so
that the first cannot pass without the self-reference.
"""

import importlib.resources
from pathlib import Path

import numpy as np
import pytest

from ud2e.match.matcher import Matcher
from ud2e.match.options import MatchOptions
from ud2e.mesh.io import load_mesh

SOURCE = Path(str(importlib.resources.files("ud2e") / "assets" / "demo_source.ply"))


@pytest.fixture(scope="module")
def result():
    return Matcher.from_checkpoint().match(SOURCE, SOURCE, MatchOptions(picture=False, spectral_k=0))


def test_the_default_route_matches_a_body_onto_itself():
    """The default route (anchored ZoomOut, the deformation refitted, the map read again anchored to it)
    returns the body: measured 98.9% of the vertices to themselves, 0.09 mm mean motion."""
    default = Matcher.from_checkpoint().match(SOURCE, SOURCE, MatchOptions(picture=False))
    verts = load_mesh(SOURCE).verts
    assert (default.correspondence == np.arange(len(verts))).mean() >= 0.95
    assert np.linalg.norm(default.deformed - verts, axis=1).mean() <= 0.002


def test_the_self_match_is_a_well_formed_map(result):
    n = len(load_mesh(SOURCE).verts)
    assert result.correspondence.shape == (n,) and result.deformed.shape == (n, 3)
    assert np.isfinite(result.deformed).all()


def test_a_body_matched_onto_itself_maps_to_itself(result):
    verts = load_mesh(SOURCE).verts
    own = (result.correspondence == np.arange(len(verts))).mean()
    moved = np.linalg.norm(result.deformed - verts, axis=1).mean()
    print(f"self-match: {100 * own:.1f}% of the vertices map to themselves, mean move {1000 * moved:.2f} mm")
    assert own >= 0.95 and moved <= 0.002


def test_without_the_self_reference_the_network_moves_the_body():
    from scipy.spatial import cKDTree

    from ud2e.core.inference import predict_pair

    matcher = Matcher.from_checkpoint()
    verts = load_mesh(SOURCE).verts
    shape = matcher._prepare(load_mesh(SOURCE), verts, 0, "source")
    raw, _ = predict_pair(matcher.model, shape, shape, self_reference=False)
    referenced, _ = predict_pair(matcher.model, shape, shape, self_reference=True)
    assert np.linalg.norm(referenced - verts, axis=1).mean() < 1e-5
    assert np.linalg.norm(raw - verts, axis=1).mean() > 0.004
    assert (cKDTree(verts).query(raw)[1] == np.arange(len(verts))).mean() < 0.9
