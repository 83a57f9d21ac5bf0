"""Partial targets (`ud2e.match.partial`) with the bundled models: a small body matched onto one view of another
pose of it (the partial route) and onto a holed copy (the default route), each error asserted on the visible
part. Measured: one view 2.47 cm against 6.14 with the code before the partial route (then warned "may be
wrong"); holes 1.24 cm (2.17 before the bases and the frame saw the holes closed); onto the whole target the
same vertices score 0.78 and 0.70."""

import numpy as np
import pytest

from ud2e.data.posed import one_person_poses
from ud2e.match import Matcher, MatchOptions
from ud2e.match.partial import PARTIAL_BOUNDARY, boundary_ratio, is_partial
from ud2e.mesh.checks import component_labels
from ud2e.mesh.io import Mesh
from ud2e.mesh.scan_cuts import cut_holes, single_view, view_direction

DOUBT = "the map may be wrong"


@pytest.fixture(scope="module")
def bodies():
    source, target = one_person_poses(2, seed=0)
    return ((np.asarray(source.verts, dtype=np.float64), np.asarray(source.faces)),
            (np.asarray(target.verts, dtype=np.float64), np.asarray(target.faces)))


@pytest.fixture(scope="module")
def matcher():
    return Matcher.from_checkpoint()


def _visible_error_cm(result, cut, target_verts) -> float:
    seen = np.zeros(len(target_verts), dtype=bool)
    seen[cut.kept] = True  # source vertex k's counterpart is target vertex k
    mapped = target_verts[cut.kept[result.correspondence]]
    return 100 * float(np.linalg.norm(mapped - target_verts, axis=1)[seen].mean())


def test_one_view_of_a_small_body(matcher, bodies):
    source, (verts, faces) = bodies
    cut = single_view(verts, faces, view_direction(0))
    result = matcher.match(source, (cut.verts, cut.faces), MatchOptions(picture=False))
    assert result.report["partial"]["route"] == "partial" and result.report["partial"]["detected"]
    assert _visible_error_cm(result, cut, verts) < 3.2  # measured 2.47 (before: 6.14)
    assert not any(w.startswith(DOUBT) for w in result.report["warnings"])
    assert sum(w.startswith("the target is partial") for w in result.report["warnings"]) == 1
    seen = np.isin(np.arange(len(verts)), cut.kept)
    # marked without a counterpart: what the target's camera would not see of the deformed source (measured 0.83
    # of the hidden vertices and 0.08 of the visible ones; by where the map landed, before: 0.66 and 0.24)
    assert (~result.visible[~seen]).mean() > 0.75 and (~result.visible[seen]).mean() < 0.15
    assert result.correspondence.min() >= 0 and result.target_to_source.shape == (len(cut.verts),)


@pytest.mark.parametrize(("seed", "pieces", "most"), [(0, 1, 1.6), (6, 3, 2.7)])
def test_a_holed_copy_of_a_small_body_takes_the_whole_route(matcher, bodies, seed, pieces, most):
    """Holes leave a boundary well below a view's (PARTIAL_BOUNDARY): the default route matches them, on bases
    of the target closed (`ud2e.mesh.hole_filling`). Measured: seed 0 1.24 cm (before hole filling 2.17), seed 6,
    whose holes cut off a piece of 191 vertices, 2.10 (before 3.95)."""
    source, (verts, faces) = bodies
    cut = cut_holes(verts, faces, share=0.1, patches=8, seed=seed)
    assert len(np.unique(component_labels(cut.faces, len(cut.verts))[0])) == pieces
    result = matcher.match(source, (cut.verts, cut.faces), MatchOptions(picture=False))
    assert result.report["partial"]["route"] == "whole" and result.visible is None
    assert 1.0 < result.report["partial"]["boundary_ratio"] < PARTIAL_BOUNDARY
    assert _visible_error_cm(result, cut, verts) < most


def test_whole_bodies_are_not_partial_and_the_option_decides_when_given(bodies):
    (verts, faces), _ = bodies
    whole = Mesh(verts, faces)
    assert boundary_ratio(verts, faces) == 0.0
    assert is_partial(whole, MatchOptions()) == (False, 0.0)
    assert is_partial(whole, MatchOptions(partial=True))[0]
    view = single_view(verts, faces, view_direction(0))
    partial, ratio = is_partial(Mesh(view.verts, view.faces), MatchOptions())
    assert partial and ratio > PARTIAL_BOUNDARY
    assert not is_partial(Mesh(view.verts, view.faces), MatchOptions(partial=False))[0]


def test_boundary_ratio_of_a_square_by_hand():
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    assert boundary_ratio(verts, faces) == pytest.approx(4.0)  # perimeter 4 over sqrt(area 1)
    assert boundary_ratio(verts, np.zeros((0, 3), dtype=np.int64)) == 0.0
