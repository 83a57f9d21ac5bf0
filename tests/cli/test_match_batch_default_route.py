"""What users run: a `--pairs` batch in two worker processes through the default route with the bundled models
(frames estimated, candidates judged), checked against the demo pair's known correspondence; and a real wrong
map (the seed mirrored on purpose) handed over with the doubt warning on stderr."""

import importlib.resources
import json
from pathlib import Path

import numpy as np

from ud2e.cli import main
from ud2e.mesh.io import load_mesh, save_mesh
from ud2e.mesh.principal_axes import random_rotations

ASSETS = Path(str(importlib.resources.files("ud2e") / "assets"))
DOUBT = "the map may be wrong"


def _error_cm(target, found, truth) -> float:
    return 100 * float(np.linalg.norm(target.verts[found] - target.verts[truth], axis=1).mean())


def test_a_batch_in_two_workers_runs_the_default_route_with_estimated_frames(tmp_path, capsys):
    """Two pairs (the demo target upright and in a random 3D orientation), `--workers 2`, nothing but the
    defaults: both maps right (measured 2.1 cm each), nothing on stderr, each report lists its candidates."""
    target = load_mesh(ASSETS / "demo_target.ply")
    rotation = random_rotations(np.random.default_rng(5), 1)[0]
    save_mesh(tmp_path / "turned.ply", target.verts @ rotation.T, target.faces)
    source = ASSETS / "demo_source.ply"
    (tmp_path / "pairs.txt").write_text(f"{source} {ASSETS / 'demo_target.ply'}\n{source} turned.ply\n")
    code = main(["match", "--pairs", str(tmp_path / "pairs.txt"), "-o", str(tmp_path / "out"), "--workers", "2",
                 "--no-picture", "--threads", "2"])
    captured = capsys.readouterr()
    assert code == 0 and captured.err.strip() == "" and "2 of 2 pairs matched" in captured.out
    truth = np.load(ASSETS / "demo_truth.npz")["target_of_source"]
    for k in range(2):
        found = np.loadtxt(tmp_path / "out" / f"{k:04d}" / "correspondence.txt", dtype=np.int64)
        assert _error_cm(target, found, truth) < 3.0, k
        frame = json.loads((tmp_path / "out" / f"{k:04d}" / "report.json").read_text())["frame"]
        assert frame["option"] == "estimate" and len(frame["candidates"]) >= 4
        assert sum(bool(c.get("kept")) for c in frame["candidates"]) == 1


def test_a_mirrored_seed_gives_a_wrong_map_that_is_warned(tmp_path, capsys, monkeypatch):
    """The network's seed replaced by the source mirrored left to right (x -> -x about its centre), and the
    identity seed and other frames taken away: the route follows its seed into the mirror, and the map handed
    over is wrong (measured 30.5 cm) with the doubt warning on stderr."""
    import ud2e.match.matcher as matcher_module
    import ud2e.match.tries
    from ud2e.deform.embedded import NodeTransforms

    def mirrored(self, candidate, src, tgt):
        count = src.prepared.nodes.shape[0]
        nodes = src.prepared.nodes.double()
        mirror = torch_diag((-1.0, 1.0, 1.0))
        # each node x -> M (x - g) + g + t with t = M g - g: the whole source mirrored about its centre
        trans = (nodes @ mirror.T - nodes).float()
        return NodeTransforms(mirror.float().repeat(count, 1, 1), trans)

    monkeypatch.setattr(ud2e.match.tries.FramedShapes, "prediction", mirrored)
    monkeypatch.setattr(matcher_module, "frame_variants", lambda estimate, given, up_given=False: [
        matcher_module.FrameCandidate("estimate", estimate.rotation, estimate.confidence)])
    monkeypatch.setattr(matcher_module, "Candidate", _network_only(matcher_module.Candidate))
    code = main(["match", str(ASSETS / "demo_source.ply"), str(ASSETS / "demo_target.ply"), "-o",
                 str(tmp_path / "out"), "--no-picture", "--threads", "2"])
    err = capsys.readouterr().err
    assert code == 0
    target = load_mesh(ASSETS / "demo_target.ply")
    truth = np.load(ASSETS / "demo_truth.npz")["target_of_source"]
    found = np.loadtxt(tmp_path / "out" / "correspondence.txt", dtype=np.int64)
    assert _error_cm(target, found, truth) > 10.0  # a real wrong map
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["spectral"]["orientation_score"] < 0.0
    assert sum(line.startswith(f"warning: {DOUBT}") or DOUBT in line for line in err.splitlines()) == 1


def torch_diag(values):
    import torch

    return torch.diag(torch.tensor(values, dtype=torch.float64))


def _network_only(candidate_class):
    """Candidates whose seed is always the network's (the identity seed taken away)."""

    def make(source, target, seed):
        return candidate_class(source, target, "network")

    return make
