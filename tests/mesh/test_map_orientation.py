"""Tests of ud2e.mesh.map_orientation: +1 for maps that keep the orientation, -1 for mirrored ones."""

import numpy as np
import pytest
import trimesh

from ud2e.mesh.map_orientation import orientation_score


@pytest.fixture(scope="module")
def body():
    mesh = trimesh.creation.capsule(height=1.0, radius=0.3, count=[16, 16])
    verts = np.asarray(mesh.vertices) * [1.0, 1.0, 0.6] + [0.0, 0.0, 0.05] * np.asarray(mesh.vertices)[:, :1]
    return verts, np.asarray(mesh.faces)


def test_the_identity_keeps_the_orientation(body):
    verts, faces = body
    moved = verts @ trimesh.transformations.rotation_matrix(0.7, [0, 1, 0])[:3, :3].T + 2.0
    assert orientation_score(verts, faces, moved, faces, np.arange(len(verts))) == pytest.approx(1.0)


def test_a_mirrored_map_reverses_it(body):
    verts, faces = body
    mirror = verts * [-1.0, 1.0, 1.0]
    mirror_faces = faces[:, ::-1]  # rewound so that the mirror image faces outwards too
    assert trimesh.Trimesh(mirror, mirror_faces).volume > 0
    assert orientation_score(verts, faces, mirror, mirror_faces, np.arange(len(verts))) == pytest.approx(-1.0)


def test_a_collapsed_map_scores_zero_and_point_clouds_are_refused(body):
    verts, faces = body
    assert orientation_score(verts, faces, verts, faces, np.zeros(len(verts), dtype=np.int64)) == 0.0
    with pytest.raises(ValueError, match="faces"):
        orientation_score(verts, faces, verts, np.zeros((0, 3), dtype=np.int64), np.arange(len(verts)))
