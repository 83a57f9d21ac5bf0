"""Tests of ud2e.data.body_model: the shipped small anny model, its frame, shapes and maps."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import trimesh

from ud2e.data import body_model, poses
from ud2e.data.synthetic import pose_bodies, sample_parameters, sample_seed


@pytest.fixture(scope="module")
def small():
    return body_model.load_body_model("small")


def test_small_asset_loads_without_cache_or_network(tmp_path):
    cache = tmp_path / "anny_cache"
    cache.mkdir()
    script = textwrap.dedent(
        """
        import socket
        def _refuse(*args, **kwargs):
            raise RuntimeError("network access attempted")
        socket.socket.connect = _refuse
        socket.create_connection = _refuse
        import numpy as np
        from ud2e.data import body_model
        body = body_model.load_body_model("small")
        rng = np.random.default_rng(0)
        verts = body.pose([body_model.sample_phenotypes(rng)], body.rest_pose(1))
        print("OK", verts.shape[1], body.faces.shape[0])
        """
    )
    env = {**os.environ, "ANNY_CACHE_DIR": str(cache), "OMP_NUM_THREADS": "1"}
    result = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "OK 2757 5510" in result.stdout
    assert list(cache.iterdir()) == []  # nothing was built or downloaded


def test_small_mesh_is_a_closed_genus0_surface(small):
    assert small.num_verts == 2757 and small.faces.shape == (5510, 3) and small.faces.dtype == np.int64
    rng = np.random.default_rng(3)
    verts = small.pose([body_model.sample_phenotypes(rng)], small.rest_pose(1))[0]
    mesh = trimesh.Trimesh(verts, small.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.euler_number == 2
    assert mesh.volume > 0  # outward normals


def test_frame_is_faust_like_metres_y_up_facing_z(small):
    seeds = [sample_seed(5, i) for i in range(12)]
    phenotypes = [sample_parameters(s)[0] for s in seeds]
    rest = small.pose(phenotypes, small.rest_pose(len(seeds)))
    for verts in rest:
        extent = verts.max(0) - verts.min(0)
        assert 1.4 < extent[1] < 2.1 and extent[1] > extent[0] > extent[2]  # Y up, arms out along X
        np.testing.assert_allclose(small.center_weights @ verts, 0.0, atol=1e-5)
        feet = verts[verts[:, 1] < verts[:, 1].min() + 0.03]
        ankles = verts[(verts[:, 1] > verts[:, 1].min() + 0.08) & (verts[:, 1] < verts[:, 1].min() + 0.12)]
        assert feet[:, 2].max() > ankles[:, 2].max() + 0.05  # toes point to +Z
    _, statures = pose_bodies(small, seeds)
    assert np.all((statures > 1.4) & (statures < 2.1))


def test_bodies_are_seeded(small):
    a, _ = pose_bodies(small, [11, 12])
    b, _ = pose_bodies(small, [11, 12])
    c, _ = pose_bodies(small, [13, 14])
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.01


def test_adult_phenotypes_in_range():
    rng = np.random.default_rng(0)
    draws = [body_model.sample_phenotypes(rng) for _ in range(50)]
    for ph in draws:
        assert set(ph) == set(body_model.PHENOTYPES)
        assert all(0.0 <= v <= 1.0 for v in ph.values())
    ages = np.array([ph["age"] for ph in draws])
    assert ages.min() > 0.3  # anny's age 0.5 is 25 years; babies and children (< 0.3) never appear
    assert 10 < sum(ph["gender"] <= 0.5 for ph in draws) < 40


def test_asset_maps_and_info():
    maps = body_model.load_asset_maps()
    assert maps["full_to_small"].shape == (body_model.FULL_NUM_VERTS,)
    assert maps["full_to_small"].min() == 0 and maps["full_to_small"].max() == 2756
    assert np.unique(maps["full_to_small"]).size > 2700  # nearly every small vertex is someone's nearest
    assert maps["small_to_full"].shape == (2757,) and maps["small_to_full"].max() < body_model.FULL_NUM_VERTS
    np.testing.assert_allclose(maps["reference_weight"].sum(1), 1.0, atol=1e-5)
    np.testing.assert_allclose(maps["center_weights"].sum(), 1.0)
    info = json.loads(body_model.asset_path(body_model.ASSET_INFO).read_text())
    assert info["num_verts"] == 2757 and info["max_vertex_error_m"] < 0.01
    assert body_model.asset_path(body_model.ASSET_MODEL).stat().st_size < 12e6


def test_bad_inputs(small):
    with pytest.raises(ValueError, match="resolution must be"):
        body_model.load_body_model("medium")
    ph = {k: 0.5 for k in body_model.PHENOTYPES}
    with pytest.raises(ValueError, match="phenotype dicts"):
        small.pose([ph, ph], small.rest_pose(1))
    with pytest.raises(ValueError, match="phenotypes must have the keys"):
        small.pose([{"gender": 0.5}], small.rest_pose(1))
    sample = poses.sample_pose(np.random.default_rng(0))
    with pytest.raises(ValueError, match="missing from the model"):
        poses.pose_parameters(sample, small.bone_labels[:10])
