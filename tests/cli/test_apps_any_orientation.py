"""The latent-space commands with the bundled model on the demo bodies, one of them in a random 3D orientation
in its file: `--frame estimate` (the default) turns every mesh into the network's frame before it is encoded
and turns outputs back, so the orientation of a file changes nothing; `--frame given` is the control."""

import importlib.resources
import json
from pathlib import Path

import numpy as np
import pytest

from ud2e.cli import main
from ud2e.mesh.io import load_mesh, save_mesh
from ud2e.mesh.principal_axes import random_rotations

ASSETS = Path(str(importlib.resources.files("ud2e") / "assets"))
ROTATION = random_rotations(np.random.default_rng(5), 1)[0]


def _turned(verts):
    center = verts.mean(axis=0)
    return (verts - center) @ ROTATION.T + center


@pytest.fixture(scope="module")
def bodies(tmp_path_factory):
    root = tmp_path_factory.mktemp("bodies")
    source, target = load_mesh(ASSETS / "demo_source.ply"), load_mesh(ASSETS / "demo_target.ply")
    save_mesh(root / "cands" / "turned_copy.ply", _turned(source.verts), source.faces)
    save_mesh(root / "cands" / "other.ply", target.verts, target.faces)
    save_mesh(root / "turned.ply", _turned(source.verts), source.faces)
    return root, source


def _run(*argv):
    return main([str(a) for a in argv] + ["--threads", "1"])


def test_retrieve_finds_a_turned_copy_of_the_query(bodies, tmp_path, capsys):
    root, _ = bodies
    similarity = {}
    for frame in ("estimate", "given"):
        assert _run("retrieve", ASSETS / "demo_source.ply", "--candidates", root / "cands", "-k", 2,
                    "-o", tmp_path / frame, "--frame", frame) == 0
        ranked = json.loads((tmp_path / frame / "retrieval.json").read_text())["results"]
        similarity[frame] = {r["name"]: r["similarity"] for r in ranked}
    assert capsys.readouterr().err.count("warning") == 0
    assert similarity["estimate"]["turned_copy"] > 0.9999  # the same body, encoded in the same frame
    assert similarity["estimate"]["turned_copy"] > similarity["estimate"]["other"]
    assert similarity["given"]["turned_copy"] < 0.999  # without the estimate the network sees another shape


def test_transfer_onto_a_turned_body_is_the_turned_transfer(bodies, tmp_path):
    root, source = bodies
    target = ASSETS / "demo_target.ply"
    assert _run("transfer", ASSETS / "demo_source.ply", target, ASSETS / "demo_source.ply", "-o", tmp_path / "a") == 0
    assert _run("transfer", ASSETS / "demo_source.ply", target, root / "turned.ply", "-o", tmp_path / "b") == 0
    upright = load_mesh(tmp_path / "a" / "B1.ply").verts
    turned = load_mesh(tmp_path / "b" / "B1.ply").verts
    moved = np.linalg.norm(upright - source.verts, axis=1).mean()
    assert moved > 0.02  # the transfer does move the body (so the comparison below means something)
    # B1 comes back in B0's own orientation: the upright result, turned like B0, within 1 mm
    assert np.linalg.norm(turned - _turned(upright), axis=1).mean() < 1e-3
