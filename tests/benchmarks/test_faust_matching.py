"""The baselines of benchmarks/faust_matching.py: the rigid ICP is rigid, the non-rigid ICP leaves its inputs alone."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.distance import pdist

pytest.importorskip("rtree", reason="trimesh's ICP onto a mesh needs rtree (pip install -e '.[bench]')")

from benchmarks.faust_matching import baselines, check_rigid, nricp, rigid_icp  # noqa: E402


def capsule() -> trimesh.Trimesh:
    return trimesh.creation.capsule(height=1.0, radius=0.3, count=[8, 8])


def test_rigid_icp_neither_scales_nor_reflects():
    """Onto a copy 0.6 times the size, tilted: trimesh's defaults (scale=True) would shrink the source to fit."""
    source = capsule()
    target = capsule()
    target.apply_scale(0.6)
    target.apply_transform(trimesh.transformations.rotation_matrix(0.3, [1.0, 0.0, 0.0]))
    points = np.asarray(source.vertices)
    aligned = rigid_icp(points, target)
    np.testing.assert_allclose(pdist(aligned), pdist(points), rtol=1e-9, atol=1e-12)  # a rigid motion
    assert not np.allclose(aligned, points)  # and it did move


def test_check_rigid_rejects_scale_and_reflection():
    check_rigid(trimesh.transformations.rotation_matrix(0.7, [0.0, 1.0, 0.0]))
    with pytest.raises(ValueError, match="non-rigid"):
        check_rigid(np.diag([0.6, 0.6, 0.6, 1.0]))
    with pytest.raises(ValueError, match="determinant -1"):
        check_rigid(np.diag([-1.0, 1.0, 1.0, 1.0]))


def test_nricp_registers_without_changing_its_inputs():
    source, target = capsule(), capsule()
    target.vertices = target.vertices * np.array([1.0, 1.0, 1.3])
    before_target, before_points = target.vertices.copy(), source.vertices.copy()
    deformed = nricp(source.vertices, source, target)
    assert deformed.shape == source.vertices.shape
    np.testing.assert_array_equal(target.vertices, before_target)  # nricp_sumner rescales in place: copies go in
    np.testing.assert_array_equal(source.vertices, before_points)
    gap = lambda v: target.nearest.on_surface(v)[1].mean()  # noqa: E731
    assert gap(deformed) < 0.5 * gap(before_points)


@pytest.mark.parametrize("with_icp, with_nricp", [(True, True), (False, True), (True, False), (False, False)])
def test_baseline_rows_follow_the_switches(with_icp, with_nricp):
    source, target = capsule(), capsule()
    rows = baselines(source, target, with_icp=with_icp, with_nricp=with_nricp)
    expected = {"identity + nearest"}
    expected |= {"rigid ICP + nearest"} if with_icp else set()
    expected |= {"trimesh nricp_sumner + nearest"} if with_nricp else set()
    expected |= {"rigid ICP + nricp_sumner + nearest"} if with_icp and with_nricp else set()
    assert set(rows) == expected
    n = len(source.vertices)
    assert all(match.shape == (n,) and seconds >= 0 for match, seconds in rows.values())
    assert (rows["identity + nearest"][0] == np.arange(n)).all()  # a copy centred on itself maps onto itself
