"""The baseline of benchmarks/faust_r_matching.py: pyFM's WKS + ZoomOut maps a body onto a permuted copy of itself."""

import numpy as np
import pytest

pytest.importorskip("pyFM", reason="the WKS + ZoomOut baseline needs pyfmaps (pip install -e '.[bench]')")

from benchmarks.faust_r_matching import summary, wks_zoomout  # noqa: E402
from tests.mesh.test_zoomout import bumpy_body  # noqa: E402


def test_wks_zoomout_recovers_a_permutation():
    verts, faces, _ = bumpy_body(4)  # 2562 vertices, no symmetry
    perm = np.random.default_rng(0).permutation(len(verts))
    target = (verts[perm], np.argsort(perm)[faces])
    s2t = wks_zoomout((verts, faces), target)
    assert s2t.shape == (len(verts),)
    edge = np.linalg.norm(verts[faces[:, 0]] - verts[faces[:, 1]], axis=1).mean()
    assert np.linalg.norm(target[0][s2t] - verts, axis=1).mean() < edge


def test_summary_counts_pairs_above_the_limb_swap_threshold():
    assert summary(np.array([1.0, 2.0, 30.0])) == "11.00 | 2.00 | 30.00 | 1"
