"""`ud2e match` end to end on tiny meshes: outputs, batch form, known answers, and every bad input -> exit 2."""

import json

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from ud2e.cli import main
from ud2e.core.checkpoint import save_checkpoint
from ud2e.mesh.decimate import decimate_mesh
from ud2e.mesh.io import load_mesh, save_mesh
from ud2e.nn.model import UD2ENet
from tests.mesh.test_zoomout import bumpy_body
from tests.synthetic_pairs import match_config

TINY = match_config(decimate_to=300)
REPORT_KEYS = {
    "format", "source", "target", "checkpoint", "vertices", "target_is_point_cloud", "units", "chamfer", "stages",
    "stage_chamfer", "options", "timings_s", "warnings",
}
STAGE_TIMINGS = {"load", "prepare", "network", "adapt", "latent", "refine", "deformation", "screen", "spectral", "fit",
                 "write", "picture", "import", "checkpoint"}  # the last two: the command line's own


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A tiny untrained checkpoint and meshes: a sphere source, an ellipsoid target, a bent capsule pair."""
    root = tmp_path_factory.mktemp("match")
    torch.manual_seed(0)
    save_checkpoint(root / "tiny.pt", UD2ENet(TINY.model), None, 0, {}, TINY)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    save_mesh(root / "sphere.ply", verts, faces)
    save_mesh(root / "ellipsoid.off", verts * [1.0, 1.3, 0.8] + [0.5, 0.0, 0.2], faces)
    capsule = trimesh.creation.capsule(height=1.2, radius=0.25, count=[12, 12])
    c_verts = np.asarray(capsule.vertices)[:, [0, 2, 1]] * [1, 1, -1]  # stood up along Y, as the model expects
    a = np.radians(25.0)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    save_mesh(root / "capsule.ply", c_verts, capsule.faces)
    save_mesh(root / "capsule_rotated.ply", c_verts @ rot.T, capsule.faces)
    (root / "empty.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 0\nproperty list uchar int vertex_indices\nend_header\n"
    )
    (root / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 2 4\nf 2 3 4\n")
    (root / "garbage.ply").write_bytes(b"ply\nthis is not a mesh\x00\x01")
    save_mesh(root / "points.ply", verts, np.zeros((0, 3), dtype=np.int64))
    (root / "corrupt.pt").write_bytes(b"not a torch file at all")
    return root, verts, faces


def _run(capsys, *argv):
    code = main(["match", "--frame", "given", *map(str, argv), "--threads", "1"])  # spheres: no body's frame
    captured = capsys.readouterr()
    return code, captured.out, [line for line in captured.err.splitlines() if line.strip()]


def _center(verts, faces, scale):
    return decimate_mesh(verts * scale, faces, target_verts=300).verts.mean(axis=0) / scale


def test_single_pair_writes_every_output(data, tmp_path, capsys):
    root, verts, faces = data
    out = tmp_path / "out"
    code, stdout, err = _run(capsys, root / "sphere.ply", root / "ellipsoid.off", "-o", out,
                             "--checkpoint", root / "tiny.pt", "--network-only")
    assert (code, err) == (0, [])
    assert "chamfer" in stdout
    deformed = load_mesh(out / "deformed.ply")
    assert deformed.verts.shape == verts.shape
    np.testing.assert_array_equal(deformed.faces, faces)  # the source's own connectivity and vertex order
    correspondence = np.loadtxt(out / "correspondence.txt", dtype=np.int64)
    assert correspondence.shape == (len(verts),) and correspondence.min() >= 0 and correspondence.max() < len(verts)
    report = json.loads((out / "report.json").read_text())
    assert REPORT_KEYS <= set(report)
    assert set(report["timings_s"]) == STAGE_TIMINGS and "spectral" not in report and "fit" not in report
    assert report["checkpoint"] == {"path": str(root / "tiny.pt"), "config_name": "tiny"}
    assert report["vertices"]["source"] == 642 and report["vertices"]["source_decimated"] == 300
    assert (out / "match.png").stat().st_size > 1000
    # Known answer: an untrained model predicts identity transforms, so the deformed source is the centred
    # source moved to the target's centre (centres of the decimated meshes, in the rescaled units).
    target = verts * [1.0, 1.3, 0.8] + [0.5, 0.0, 0.2]
    s, t = report["units"]["source_scale"], report["units"]["target_scale"]
    expected = (s / t) * (verts - _center(verts, faces, s)) + _center(target, faces, t)
    np.testing.assert_allclose(deformed.verts, expected, atol=1e-5)
    nearest = np.argmin(((deformed.verts[:, None] - target[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(correspondence, nearest)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporary folder left


def test_default_route_refines_the_map_and_refits_the_deformation_to_it(data, tmp_path, capsys):
    """The default route: ZoomOut anchored to the deformation, then the deformation refitted to the refined
    map, so that deformed.ply lands on the targets that correspondence.txt names."""
    root, verts, _ = data
    out = tmp_path / "out"
    code, _, err = _run(capsys, root / "sphere.ply", root / "ellipsoid.off", "-o", out, "--checkpoint",
                        root / "tiny.pt", "--no-picture", "--quiet")
    assert (code, err) == (0, [])
    report = json.loads((out / "report.json").read_text())
    assert report["spectral"]["k"] > 0 and report["options"]["spectral_k"] == 70
    fit = report["fit"]
    assert fit["map_gap_after"] < 0.5 * fit["map_gap_before"]
    target = load_mesh(root / "ellipsoid.off").verts
    deformed = load_mesh(out / "deformed.ply").verts
    correspondence = np.loadtxt(out / "correspondence.txt", dtype=np.int64)
    gap = np.linalg.norm(deformed - target[correspondence], axis=1).mean()
    assert gap == pytest.approx(fit["map_gap_after"], rel=1e-4)
    assert gap < 0.05 * np.ptp(target, axis=0).max()


def test_network_only_conflicts_with_a_spectral_k(data, tmp_path, capsys):
    root, _, _ = data
    code, _, err = _run(capsys, root / "sphere.ply", root / "sphere.ply", "-o", tmp_path / "out", "--checkpoint",
                        root / "tiny.pt", "--network-only", "--spectral", "30")
    assert code == 2 and len(err) == 1 and "--network-only" in err[0]
    code, _, err = _run(capsys, root / "sphere.ply", root / "sphere.ply", "-o", tmp_path / "out", "--checkpoint",
                        root / "tiny.pt", "--network-only", "--turns", "4")
    assert code == 2 and len(err) == 1 and "--turns" in err[0]
    code, _, err = _run(capsys, root / "sphere.ply", root / "sphere.ply", "-o", tmp_path / "out", "--checkpoint",
                        root / "tiny.pt", "--turns", "0")
    assert code == 2 and len(err) == 1 and "--turns must be" in err[0]


def test_refine_and_latent_stages_are_reported(data, tmp_path, capsys):
    root, _, _ = data
    out = tmp_path / "out"
    code, _, err = _run(capsys, root / "capsule.ply", root / "capsule_rotated.ply", "-o", out, "--checkpoint",
                        root / "tiny.pt", "--refine", "60", "--refine-lr", "0.01", "--latent-steps", "2",
                        "--no-picture")
    assert (code, err) == (0, [])
    report = json.loads((out / "report.json").read_text())
    stages = report["stages"]["source->target"]
    assert set(stages) == {"network", "latent", "refine"}
    assert stages["latent"]["chamfer_after"] <= stages["latent"]["chamfer_before"]
    assert stages["refine"]["chamfer_after"] < 0.5 * stages["refine"]["chamfer_before"]
    assert report["chamfer"]["after"] < 0.5 * report["chamfer"]["before"]
    assert report["options"]["refine_steps"] == 60 and not (out / "match.png").exists()


def test_spectral_stage_maps_a_shape_onto_itself_and_is_reported(data, tmp_path, capsys):
    """The untrained model is the identity, so the seed of a body onto itself is the identity map; ZoomOut
    keeps it (C = I on one shared basis), both ways, and the map keeps the orientation. The body has no
    symmetry, so no eigenvalue repeats."""
    root, _, _ = data
    out = tmp_path / "out"
    verts, faces, _ = bumpy_body(3)
    save_mesh(tmp_path / "body.ply", verts, faces)
    code, _, err = _run(capsys, tmp_path / "body.ply", tmp_path / "body.ply", "-o", out, "--checkpoint",
                        root / "tiny.pt", "--spectral", "20", "--spectral-samples", "200", "--no-picture")
    assert (code, err) == (0, [])
    report = json.loads((out / "report.json").read_text())
    every = np.arange(report["vertices"]["source"])
    np.testing.assert_array_equal(np.loadtxt(out / "correspondence.txt", dtype=np.int64), every)
    spectral = report["spectral"]
    assert spectral["k"] == 20 and spectral["samples"] == 200
    assert spectral["orientation_score"] == pytest.approx(1.0)
    assert set(spectral["seconds"]) == {"basis", "zoomout", "full_resolution"}
    assert report["timings_s"]["spectral"] > 0
    # The deformation refitted to the identity map stays (nearly) the identity: deformed.ply tells the same story.
    assert report["fit"]["map_gap_after"] < 1e-3 * np.ptp(verts, axis=0).max()
    deformed = load_mesh(out / "deformed.ply").verts
    np.testing.assert_array_equal(cKDTree(verts).query(deformed)[1], every)


def test_adapt_stage_is_reported_before_the_others(data, tmp_path, capsys):
    root, _, _ = data
    out = tmp_path / "out"
    code, _, err = _run(capsys, root / "capsule.ply", root / "capsule_rotated.ply", "-o", out, "--checkpoint",
                        root / "tiny.pt", "--adapt", "30", "--adapt-lr", "3e-3", "--refine", "5", "--no-picture",
                        "--quiet")
    assert (code, err) == (0, [])
    report = json.loads((out / "report.json").read_text())
    stages = report["stages"]["source->target"]
    assert list(stages) == ["network", "adapt", "refine"]
    assert stages["adapt"]["chamfer_before"] == stages["network"]["chamfer_after"]
    assert stages["adapt"]["chamfer_after"] < stages["adapt"]["chamfer_before"]
    assert stages["refine"]["chamfer_before"] == pytest.approx(stages["adapt"]["chamfer_after"], rel=1e-5)
    assert report["options"]["adapt_steps"] == 30 and report["timings_s"]["adapt"] > 0


def test_adapt_shows_a_progress_bar_unless_quiet(data, tmp_path, capsys):
    root, _, _ = data
    args = [root / "capsule.ply", root / "capsule_rotated.ply", "--checkpoint", root / "tiny.pt", "--adapt", "4",
            "--no-picture"]
    code, _, err = _run(capsys, *args[:2], "-o", tmp_path / "shown", *args[2:])
    assert code == 0 and "adapt:" in " ".join(err)
    code, _, err = _run(capsys, *args[:2], "-o", tmp_path / "quiet", *args[2:], "--quiet")
    assert (code, err) == (0, [])
    shown, quiet = (json.loads((tmp_path / name / "report.json").read_text()) for name in ("shown", "quiet"))
    assert shown["stages"] == quiet["stages"]  # the bar does not change the result


def test_batch_with_relative_paths_keeps_line_order(data, tmp_path, capsys):
    root, _, _ = data
    (tmp_path / "meshes").mkdir()
    for name in ("sphere.ply", "ellipsoid.off", "capsule.ply"):
        (tmp_path / "meshes" / name).write_bytes((root / name).read_bytes())
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(
        "# source target\n\nmeshes/sphere.ply meshes/ellipsoid.off\n"
        f"  {root / 'capsule.ply'}   meshes/capsule.ply  # absolute and relative\n"
        "meshes/ellipsoid.off meshes/sphere.ply\n"
    )
    out = tmp_path / "out"
    code, stdout, err = _run(capsys, "--pairs", pairs, "-o", out, "--checkpoint", root / "tiny.pt", "--no-picture")
    assert (code, err) == (0, [])
    assert sorted(p.name for p in out.iterdir()) == ["0000", "0001", "0002", "index.tsv"]
    sources = [json.loads((out / f"{i:04d}" / "report.json").read_text())["source"] for i in range(3)]
    assert [s.split("/")[-1] for s in sources] == ["sphere.ply", "capsule.ply", "ellipsoid.off"]
    assert "3 of 3 pairs matched" in stdout


def test_batch_continues_past_a_bad_pair(data, tmp_path, capsys):
    root, _, _ = data
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{root}/sphere.ply {root}/ellipsoid.off\n{root}/nan.obj {root}/sphere.ply\n"
                     f"{root}/sphere.ply {root}/sphere.ply\n")
    out = tmp_path / "out"
    code, _, err = _run(capsys, "--pairs", pairs, "-o", out, "--checkpoint", root / "tiny.pt", "--no-picture")
    assert code == 2
    assert len(err) == 2
    assert err[0].startswith("ud2e match: error: pair 0001 (line 2): ") and "non-finite" in err[0]
    assert err[1].startswith("ud2e match: error: 2 of 3 pairs matched; failed: 0001 (line 2); run the same command")
    assert sorted(p.name for p in out.iterdir()) == ["0000", "0002", "index.tsv"]


@pytest.mark.parametrize(
    "case, message",
    [
        ("unreadable", "cannot read mesh"),
        ("missing", "no such file"),
        ("empty", "cannot read mesh"),
        ("nan", "non-finite"),
        ("point_cloud_source", "is a point cloud"),
        ("missing_checkpoint", "does not exist"),
        ("corrupt_checkpoint", "corrupt or not a torch file"),
        ("no_bundled_checkpoint", "no bundled checkpoint at"),
        ("malformed_pairs", r"pairs\.txt:3: expected 'SOURCE TARGET', got 3 fields"),
        ("unbalanced_quote", r"pairs\.txt:1: malformed pairs line"),
        ("missing_template", "--template .*: no such file"),
        ("bad_option", "--refine must be >= 0"),
        ("bad_spectral", "--spectral must be 0 .off. or at least 4"),
        ("adapt_partial", "--adapt .* cannot be combined with --partial"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_keeps_earlier_results(data, tmp_path, capsys, monkeypatch, case, message):
    root, _, _ = data
    out = tmp_path / "out"
    good = [root / "sphere.ply", root / "ellipsoid.off"]
    assert _run(capsys, *good, "-o", out, "--checkpoint", root / "tiny.pt", "--no-picture")[0] == 0
    batch_out = tmp_path / "batch"
    (tmp_path / "good_pairs.txt").write_text(f"{good[0]} {good[1]}\n")
    assert _run(capsys, "--pairs", tmp_path / "good_pairs.txt", "-o", batch_out, "--checkpoint", root / "tiny.pt",
                "--no-picture")[0] == 0
    before = {p: p.read_bytes() for p in [*out.iterdir(), *(batch_out / "0000").iterdir()]}

    checkpoint = ["--checkpoint", root / "tiny.pt"]
    pairs = tmp_path / "pairs.txt"
    args = {
        "unreadable": [root / "garbage.ply", good[1]],
        "missing": [root / "nope.ply", good[1]],
        "empty": [good[0], root / "empty.ply"],
        "nan": [root / "nan.obj", good[1]],
        "point_cloud_source": [root / "points.ply", good[1]],
        "missing_checkpoint": [*good],
        "corrupt_checkpoint": [*good],
        "no_bundled_checkpoint": [*good],
        "malformed_pairs": ["--pairs", pairs],
        "unbalanced_quote": ["--pairs", pairs],
        "missing_template": [*good, "--template", root / "nope.ply"],
        "bad_option": [*good, "--refine", "-3"],
        "bad_spectral": [*good, "--spectral", "2"],
        "adapt_partial": [*good, "--adapt", "3", "--partial"],
    }[case]
    if case == "missing_checkpoint":
        checkpoint = ["--checkpoint", root / "nope.pt"]
    elif case == "corrupt_checkpoint":
        checkpoint = ["--checkpoint", root / "corrupt.pt"]
    elif case == "no_bundled_checkpoint":
        import ud2e.match.matcher

        monkeypatch.setattr(ud2e.match.matcher, "default_checkpoint", lambda: tmp_path / "assets" / "ud2e_synth_cpu.pt")
        checkpoint = []
    elif case == "malformed_pairs":
        pairs.write_text(f"# header\n{good[0]} {good[1]}\n{good[0]} {good[1]} extra\n")
    elif case == "unbalanced_quote":
        pairs.write_text(f"'{good[0]} {good[1]}\n")
    target = batch_out if case in ("malformed_pairs", "unbalanced_quote") else out
    overwrite = [] if target == batch_out else ["--overwrite"]  # so that the run gets as far as its error
    code, _, err = _run(capsys, *args, "-o", target, *checkpoint, "--no-picture", *overwrite)
    assert code == 2
    assert len(err) == 1, err
    assert err[0].startswith("ud2e match: error: ")
    assert __import__("re").search(message, err[0]), err[0]
    assert {p: p.read_bytes() for p in before} == before
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in before if p.parent == out)
    assert not [p for p in tmp_path.rglob(".tmp-*")]


def _four_pairs(data, tmp_path):
    root, _, _ = data
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{root}/sphere.ply {root}/ellipsoid.off\n{root}/capsule.ply {root}/capsule_rotated.ply\n"
                     f"{root}/ellipsoid.off {root}/sphere.ply\n{root}/capsule_rotated.ply {root}/capsule.ply\n")
    return pairs


@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_batch_in_two_processes_writes_what_one_process_writes(data, tmp_path, capsys, monkeypatch, start):
    """Forked workers (Linux, CPU: they inherit the loaded matcher) and spawned ones (elsewhere) alike."""
    import ud2e.cli.match_batch

    if start == "spawn":
        monkeypatch.setattr(ud2e.cli.match_batch, "_can_fork", lambda device: False)
    else:
        assert ud2e.cli.match_batch._can_fork("cpu")  # the tests run on Linux
    root, _, _ = data
    pairs = _four_pairs(data, tmp_path)
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    common = ("--checkpoint", root / "tiny.pt", "--no-picture")
    assert _run(capsys, "--pairs", pairs, "-o", serial, *common)[0] == 0
    code, stdout, err = _run(capsys, "--pairs", pairs, "-o", parallel, *common, "--workers", "2")
    assert (code, err) == (0, []) and "4 of 4 pairs matched" in stdout
    for k in range(4):
        names = sorted(p.name for p in (serial / f"{k:04d}").iterdir())
        assert names == sorted(p.name for p in (parallel / f"{k:04d}").iterdir())
        for name in set(names) - {"report.json"}:  # the report holds timings
            assert (serial / f"{k:04d}" / name).read_bytes() == (parallel / f"{k:04d}" / name).read_bytes(), (k, name)
    rows = (parallel / "index.tsv").read_text().splitlines()[1:]
    assert [row.split("\t")[-1] for row in rows] == ["matched"] * 4
    # run again: every pair was done earlier
    code, stdout, _ = _run(capsys, "--pairs", pairs, "-o", parallel, *common, "--workers", "2")
    assert code == 0 and stdout.count("done earlier, skipped") == 4


def test_shards_of_a_job_array_share_one_pairs_file_and_one_folder(data, tmp_path, capsys):
    root, _, _ = data
    pairs = _four_pairs(data, tmp_path)
    out = tmp_path / "out"
    common = ("--checkpoint", root / "tiny.pt", "--no-picture", "--network-only")
    code, stdout, err = _run(capsys, "--pairs", pairs, "-o", out, *common, "--shard", "1/2")
    assert (code, err) == (0, []) and "2 of 2 pairs matched" in stdout
    assert sorted(p.name for p in out.iterdir()) == ["0001", "0003", "index.1-of-2.tsv"]
    assert _run(capsys, "--pairs", pairs, "-o", out, *common, "--shard", "0/2")[0] == 0
    assert sorted(p.name for p in out.iterdir()) == ["0000", "0001", "0002", "0003", "index.0-of-2.tsv",
                                                     "index.1-of-2.tsv"]
    lines = [row.split("\t")[3] for row in (out / "index.0-of-2.tsv").read_text().splitlines()[1:]]
    assert lines == ["1", "3"]  # the pairs of lines 1 and 3 of the file: pairs 0 and 2
    # a shard run again finds its pairs done; the whole file run afterwards finds all four done
    assert _run(capsys, "--pairs", pairs, "-o", out, *common, "--shard", "1/2")[1].count("done earlier, skipped") == 2
    assert _run(capsys, "--pairs", pairs, "-o", out, *common)[1].count("done earlier, skipped") == 4


@pytest.mark.parametrize("argv, message", [
    (["--shard", "2/2"], "--shard K/N needs 0 <= K < N"),
    (["--shard", "a/b"], "--shard must be K/N"),
    (["--workers", "0"], "--workers must be >= 1"),
])
def test_bad_batch_splits_are_one_line_and_exit_2(data, tmp_path, capsys, argv, message):
    root, _, _ = data
    code, _, err = _run(capsys, "--pairs", _four_pairs(data, tmp_path), "-o", tmp_path / "out",
                        "--checkpoint", root / "tiny.pt", *argv)
    assert code == 2 and len(err) == 1 and message in err[0]
    assert not (tmp_path / "out").exists()


def test_workers_without_a_pairs_file_are_refused(data, tmp_path, capsys):
    root, _, _ = data
    code, _, err = _run(capsys, root / "sphere.ply", root / "ellipsoid.off", "-o", tmp_path / "out",
                        "--workers", "2")
    assert code == 2 and "need --pairs FILE" in err[0]


def test_ctrl_c_stops_a_parallel_batch_and_the_same_command_resumes_it(data, tmp_path):
    """SIGINT to the command's process group (what Ctrl-C sends): the workers stop, pairs in flight read
    "interrupted" and the rest "pending" in the index, nothing half-written stays, and the same command again
    finishes the batch."""
    import os
    import signal
    import subprocess
    import sys
    import time

    root, _, _ = data
    pairs = tmp_path / "pairs.txt"
    pairs.write_text("".join(f"{root}/sphere.ply {root}/ellipsoid.off\n" for _ in range(16)))
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "ud2e", "match", "--pairs", str(pairs), "-o", str(out), "--checkpoint",
            str(root / "tiny.pt"), "--workers", "2", "--threads", "2", "--network-only", "--frame", "given"]
    # the command starts with Ctrl-C's default action, as from a terminal: under a shell's background job (a CI
    # script started with & by a shell without job control) pytest's workers inherit SIGINT ignored, and a
    # Python started so never raises KeyboardInterrupt (reproduced: `pytest -n 2` of this test, started so,
    # failed with exit 0 before this line, passes with it)
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        index = out / "index.tsv"
        if index.is_file() and "\tmatched" in index.read_text():
            break
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == "ud2e match: interrupted"
    statuses = [row.split("\t")[-1] for row in (out / "index.tsv").read_text().splitlines()[1:]]
    assert "matched" in statuses and "pending" in statuses and set(statuses) <= {"matched", "interrupted", "pending"}
    assert not list(out.rglob(".ud2e-tmp-*"))
    for k, status in enumerate(statuses):  # a folder exists exactly for the pairs matched
        assert (out / f"{k:04d}").exists() == (status == "matched"), (k, status)
    again = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert f"16 of 16 pairs matched ({statuses.count('matched')} done earlier)" in again.stdout


def test_fewer_samples_than_eigenfunctions_are_refused_before_any_work(data, tmp_path, capsys):
    root, _, _ = data
    code, _, err = _run(capsys, root / "sphere.ply", root / "ellipsoid.off", "-o", tmp_path / "out",
                        "--checkpoint", root / "tiny.pt", "--spectral", "30", "--spectral-samples", "20")
    assert code == 2 and len(err) == 1
    assert "--spectral-samples must be at least --spectral: 30 eigenfunctions need as many samples, got 20" in err[0]
    assert not (tmp_path / "out").exists()


def test_plain_zoomout_without_the_anchor_runs_end_to_end(data, tmp_path, capsys):
    """--spectral-anchor 0: ZoomOut alone from the network's seed (the untrained model's identity, so the map of
    a body onto itself stays the identity), reported with anchor weight 0."""
    root, _, _ = data
    verts, faces, _ = bumpy_body(3)
    save_mesh(tmp_path / "body.ply", verts, faces)
    out = tmp_path / "out"
    code, _, err = _run(capsys, tmp_path / "body.ply", tmp_path / "body.ply", "-o", out, "--checkpoint",
                        root / "tiny.pt", "--spectral", "20", "--spectral-samples", "200", "--spectral-anchor", "0",
                        "--no-picture")
    assert (code, err) == (0, [])
    report = json.loads((out / "report.json").read_text())
    assert report["spectral"]["anchor_weight"] == 0.0 and report["options"]["spectral_anchor"] == 0.0
    correspondence = np.loadtxt(out / "correspondence.txt", dtype=np.int64)
    assert (correspondence == np.arange(len(verts))).mean() > 0.99
