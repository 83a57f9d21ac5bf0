"""A point-cloud target (issue 23, item 2): the default route refines the network's map onto it, with both
shapes' bases from the point-cloud Laplacian, instead of spoiling it (the bundled model on the demo target)."""

import importlib.resources
from pathlib import Path

import numpy as np
import pytest

from ud2e.match.matcher import Matcher
from ud2e.match.options import MatchOptions
from ud2e.mesh.io import load_mesh

TARGET = Path(str(importlib.resources.files("ud2e") / "assets" / "demo_target.ply"))


@pytest.fixture(scope="module")
def body():
    return load_mesh(TARGET)


def _self_error(result, verts) -> float:
    """Mean distance (cm) from each vertex's mapped vertex to itself, on a shape matched onto its own copy."""
    return 100 * float(np.linalg.norm(verts[result.correspondence] - verts, axis=1).mean())


def test_a_mesh_matched_onto_its_own_point_cloud(body):
    matcher = Matcher.from_checkpoint()
    cloud = (body.verts, np.zeros((0, 3), dtype=np.int64))
    routed = matcher.match((body.verts, body.faces), cloud, MatchOptions(picture=False))
    alone = matcher.match((body.verts, body.faces), cloud, MatchOptions(picture=False, spectral_k=0))
    routed_cm, alone_cm = _self_error(routed, body.verts), _self_error(alone, body.verts)
    print(f"onto its own point cloud: default route {routed_cm:.2f} cm, network alone {alone_cm:.2f} cm")
    # measured: 1.71 cm (3.66 when the source kept its mesh Laplacian against the cloud's), network alone 3.15
    assert routed_cm < 2.5 and routed_cm < alone_cm


def test_the_anchor_weighs_more_onto_a_point_cloud(body):
    """A point-cloud target takes POINT_CLOUD_ANCHOR_WEIGHT (its basis is less faithful than a mesh's), a mesh
    ANCHOR_WEIGHT; a weight the caller gives is used for both."""
    from ud2e.core.route import POINT_CLOUD_ANCHOR_WEIGHT, SpectralSettings
    from ud2e.mesh.zoomout import ANCHOR_WEIGHT

    assert POINT_CLOUD_ANCHOR_WEIGHT > ANCHOR_WEIGHT
    assert SpectralSettings().anchor_weight(point_cloud=True) == POINT_CLOUD_ANCHOR_WEIGHT
    assert SpectralSettings().anchor_weight(point_cloud=False) == ANCHOR_WEIGHT
    assert SpectralSettings(anchor=2.0).anchor_weight(point_cloud=True) == 2.0
    matcher = Matcher.from_checkpoint()
    cloud = (body.verts, np.zeros((0, 3), dtype=np.int64))
    onto_cloud = matcher.match((body.verts, body.faces), cloud, MatchOptions(picture=False, spectral_k=20))
    onto_mesh = matcher.match((body.verts, body.faces), (body.verts, body.faces),
                              MatchOptions(picture=False, spectral_k=20))
    assert onto_cloud.report["spectral"]["anchor_weight"] == POINT_CLOUD_ANCHOR_WEIGHT
    assert onto_mesh.report["spectral"]["anchor_weight"] == ANCHOR_WEIGHT


def test_the_demo_pair_onto_a_sampled_point_cloud():
    """The demo source onto 10,000 points drawn from the demo target's surface, against the known map: measured
    4.47 cm with the point-cloud weight (5.61 at the mesh's weight 4, 30.5 at 2; onto the mesh 2.10)."""
    import trimesh

    assets = Path(str(importlib.resources.files("ud2e") / "assets"))
    source, target = load_mesh(assets / "demo_source.ply"), load_mesh(assets / "demo_target.ply")
    truth = np.load(assets / "demo_truth.npz")["target_of_source"]
    points, _ = trimesh.sample.sample_surface(trimesh.Trimesh(target.verts, target.faces, process=False), 10_000,
                                              seed=0)
    points = np.asarray(points)
    result = Matcher.from_checkpoint().match((source.verts, source.faces), points, MatchOptions(picture=False))
    error = 100 * float(np.linalg.norm(points[result.correspondence] - target.verts[truth], axis=1).mean())
    assert error < 5.0, f"{error:.2f} cm"
