"""Tests for ud2e.viz.match_picture: the target is coloured through the saved map, never by its own search."""

import numpy as np
import trimesh

from ud2e.mesh.io import Mesh
from ud2e.viz.match_picture import error_colors, match_colors, render_match_picture
from ud2e.viz.render import position_colors


def _sphere():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_the_identity_map_gives_the_target_the_source_colours():
    verts, _ = _sphere()
    src, tgt, reached = match_colors(verts, np.arange(len(verts)), verts.copy())
    np.testing.assert_allclose(tgt, src)
    assert reached == 1.0


def test_a_collapsed_map_shows_as_one_flat_colour():
    """Before: nearest-deformed-vertex colours looked plausible while the saved map was one vertex."""
    verts, _ = _sphere()
    _, tgt, reached = match_colors(verts, np.zeros(len(verts), dtype=np.int64), verts)
    np.testing.assert_allclose(tgt, np.broadcast_to(position_colors(verts).mean(axis=0), tgt.shape))
    assert reached == 1 / len(verts)


def test_unreached_target_vertices_take_the_colour_of_the_nearest_reached_one():
    target = np.array([[0.0, 0, 0], [0.1, 0, 0], [5.0, 0, 0], [5.1, 0, 0]])
    source = np.array([[0.0, 0, 0], [1.0, 1, 1]])
    src, tgt, reached = match_colors(source, np.array([0, 2]), target)
    np.testing.assert_allclose(tgt[[0, 1]], src[[0, 0]])
    np.testing.assert_allclose(tgt[[2, 3]], src[[1, 1]])
    assert reached == 0.5


def test_error_colours_and_the_picture_with_front_and_side_views(tmp_path):
    verts, faces = _sphere()
    colors, top = error_colors(np.linspace(0.0, 2.0, len(verts)))
    assert colors.shape == (len(verts), 3) and top == np.percentile(np.linspace(0.0, 2.0, len(verts)), 95)
    mesh = Mesh(verts, faces)
    path = render_match_picture(tmp_path / "m.png", mesh, mesh, verts, np.arange(len(verts)),
                                frame={"source_up_axis": "z", "target_up_axis": "y"},
                                errors=np.linspace(0, 1, len(verts)), error_unit="cm")
    import matplotlib.image

    image = matplotlib.image.imread(path)
    assert image.shape[0] > image.shape[1] / 2  # two rows (front and side) of four panels
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.png"]
