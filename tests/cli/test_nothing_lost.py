"""`ud2e match` never loses a file (issue 12): re-runs, files in the way, read-only places, interrupted batches.

Every refusal is one line on stderr with exit code 2, names the path the user gave, comes before any work
(the model is never loaded), and leaves nothing behind. The file-system failures a root test process
cannot provoke (read-only filesystem, no permission, a busy mount point) are injected at the `os` call.
"""

import errno
import json
import os

import numpy as np
import pytest
import torch
import trimesh

from ud2e.cli import main
from ud2e.core.checkpoint import save_checkpoint
import ud2e.match.matcher
from ud2e.mesh.io import save_mesh
from ud2e.nn.model import UD2ENet
import ud2e.outputs
from tests.synthetic_pairs import match_config

TINY = match_config(decimate_to=200)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("lost")
    torch.manual_seed(0)
    save_checkpoint(root / "tiny.pt", UD2ENet(TINY.model), None, 0, {}, TINY)
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.9)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    save_mesh(root / "a.ply", verts, faces)
    save_mesh(root / "b.ply", verts * [1.0, 1.2, 0.9], faces)
    save_mesh(root / "c.ply", verts * [0.9, 1.1, 1.0], faces)
    return root


def _run(capsys, data, *argv, pair=True):
    inputs = [data / "a.ply", data / "b.ply"] if pair else []
    code = main(["match", *map(str, inputs), *map(str, argv), "--checkpoint", str(data / "tiny.pt"),
                 "--threads", "1", "--no-picture", "--frame", "given"])  # toy shapes: no body's frame
    captured = capsys.readouterr()
    return code, captured.out, [line for line in captured.err.splitlines() if line.strip()]


def _snapshot(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _leftovers(folder):
    return [p for p in folder.rglob("*") if p.name.startswith((".ud2e-tmp-", ".old-", ".tmp-"))]


@pytest.fixture
def no_model(monkeypatch):
    """Fails the test if the model is loaded: a refusal must come before any work."""
    def refuse(*args, **kwargs):
        raise AssertionError("the model was loaded before the output location was checked")

    monkeypatch.setattr(ud2e.match.matcher.Matcher, "from_checkpoint", classmethod(refuse))


def test_a_rerun_into_an_earlier_result_is_refused_and_overwrite_keeps_the_users_files(data, tmp_path, capsys,
                                                                                       monkeypatch):
    """Before: the re-run deleted the whole folder, including a file the user had put there."""
    out = tmp_path / "out"
    assert _run(capsys, data, "-o", out)[0] == 0
    (out / "notes.txt").write_text("mine")
    before = _snapshot(out)

    code, _, err = _run(capsys, data, "-o", out)
    assert code == 2 and len(err) == 1
    assert err[0].startswith(f"ud2e match: error: -o {out} already holds files") and "--overwrite" in err[0]
    assert _snapshot(out) == before

    code, _, err = _run(capsys, data, "-o", out, "--overwrite", "--npy")
    assert (code, err) == (0, [])
    assert (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == [
        "correspondence.npy", "correspondence.txt", "deformed.ply", "notes.txt", "report.json"]
    code, _, _ = _run(capsys, data, "-o", out, "--overwrite")  # drops its own .npy, keeps the user's file
    assert code == 0
    assert sorted(p.name for p in out.iterdir()) == ["correspondence.txt", "deformed.ply", "notes.txt", "report.json"]
    assert not _leftovers(tmp_path)


@pytest.mark.parametrize("where", ["below", "at"])
def test_a_file_in_the_way_is_refused_before_any_work(data, tmp_path, capsys, no_model, where):
    """Before: `-o` below a regular file raised FileExistsError with a traceback, after the computation."""
    blocker = tmp_path / "blocker"
    blocker.write_text("a file")
    out = blocker / "out" if where == "below" else blocker
    code, _, err = _run(capsys, data, "-o", out)
    assert code == 2 and len(err) == 1 and str(blocker) in err[0] and "is a file" in err[0]
    assert blocker.read_text() == "a file" and sorted(p.name for p in tmp_path.iterdir()) == ["blocker"]


def _failing_mkdir(monkeypatch, code: int):
    real = os.mkdir

    def mkdir(path, *args, **kwargs):
        raise OSError(code, os.strerror(code), str(path))

    monkeypatch.setattr(ud2e.outputs.os, "mkdir", mkdir)
    return real


@pytest.mark.parametrize("code, words", [(errno.EROFS, "Read-only file system"), (errno.EACCES, "Permission denied")])
def test_a_read_only_or_forbidden_place_is_refused_before_any_work(data, tmp_path, capsys, monkeypatch, no_model,
                                                                   code, words):
    """Before: an OSError traceback (errno 30), or a message naming a temporary folder instead of -o."""
    _failing_mkdir(monkeypatch, code)
    out = tmp_path / "place" / "out"
    status, _, err = _run(capsys, data, "-o", out)
    assert status == 2 and len(err) == 1
    assert err[0].startswith(f"ud2e match: error: cannot write {out}: {words}") and ".ud2e-tmp" not in err[0]
    assert list(tmp_path.iterdir()) == []


def test_a_write_failure_after_the_work_names_the_users_folder_and_leaves_nothing(data, tmp_path, capsys,
                                                                                  monkeypatch):
    def rename(src, dst):
        raise OSError(errno.EACCES, os.strerror(errno.EACCES), str(src))

    monkeypatch.setattr(ud2e.outputs.os, "rename", rename)
    out = tmp_path / "deep" / "out"
    code, _, err = _run(capsys, data, "-o", out)
    assert code == 2 and len(err) == 1
    assert err[0] == f"ud2e match: error: cannot write {out}: Permission denied"
    assert list(tmp_path.iterdir()) == []  # neither the folder, its new parent nor a temporary folder


def test_an_existing_empty_folder_such_as_a_mount_point_is_written_in_place(data, tmp_path, capsys, monkeypatch):
    """Before: renaming over a mount point raised EBUSY and left an .old-* folder behind."""
    def rename(src, dst):
        raise OSError(errno.EBUSY, os.strerror(errno.EBUSY), str(dst))

    monkeypatch.setattr(ud2e.outputs.os, "rename", rename)  # a mount point cannot be renamed
    mount = tmp_path / "mnt"
    mount.mkdir()
    code, _, err = _run(capsys, data, "-o", mount)
    assert (code, err) == (0, [])
    assert sorted(p.name for p in mount.iterdir()) == ["correspondence.txt", "deformed.ply", "report.json"]
    assert not _leftovers(tmp_path)


def test_result_folders_get_normal_permissions(data, tmp_path, capsys):
    """Before: result folders were created with mode 0700 (tempfile.mkdtemp)."""
    old = os.umask(0o022)
    try:
        assert _run(capsys, data, "-o", tmp_path / "out")[0] == 0
    finally:
        os.umask(old)
    assert (tmp_path / "out").stat().st_mode & 0o777 == 0o755
    assert (tmp_path / "out" / "report.json").stat().st_mode & 0o777 == 0o644


def _pairs(tmp_path, data, names):
    path = tmp_path / "pairs.txt"
    path.write_text("".join(f"{data / s} {data / t}\n" for s, t in names))
    return path


def _index(out):
    rows = (out / "index.tsv").read_text().splitlines()
    assert rows[0].split("\t") == ["folder", "source", "target", "line", "status"]
    return [row.split("\t") for row in rows[1:]]


def test_an_interrupted_batch_is_resumed_by_running_it_again(data, tmp_path, capsys, monkeypatch):
    pairs = _pairs(tmp_path, data, [("a.ply", "b.ply"), ("b.ply", "c.ply"), ("c.ply", "a.ply")])
    out = tmp_path / "out"
    real = ud2e.match.matcher.Matcher.match
    calls = []

    def interrupted(self, *args, **kwargs):
        calls.append(args)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, *args, **kwargs)

    monkeypatch.setattr(ud2e.match.matcher.Matcher, "match", interrupted)
    code, _, err = _run(capsys, data, "--pairs", pairs, "-o", out, pair=False)
    assert code == 130 and err == ["ud2e match: interrupted"]
    assert [row[-1] for row in _index(out)] == ["matched", "interrupted", "pending"]
    assert sorted(p.name for p in out.iterdir()) == ["0000", "index.tsv"]
    first = _snapshot(out / "0000")

    monkeypatch.setattr(ud2e.match.matcher.Matcher, "match", real)
    code, stdout, err = _run(capsys, data, "--pairs", pairs, "-o", out, pair=False)
    assert (code, err) == (0, [])
    assert "0000: done earlier, skipped" in stdout and "3 of 3 pairs matched (1 done earlier)" in stdout
    assert _snapshot(out / "0000") == first  # untouched
    rows = _index(out)
    assert [row[-1] for row in rows] == ["done earlier", "matched", "matched"]
    assert rows[1][1:3] == [str(data / "b.ply"), str(data / "c.ply")]
    assert not _leftovers(tmp_path)


def test_another_batch_into_the_same_folder_is_refused_before_any_work(data, tmp_path, capsys, monkeypatch):
    """Before: --pairs silently overwrote an earlier batch."""
    out = tmp_path / "out"
    first = _pairs(tmp_path, data, [("a.ply", "b.ply")])
    assert _run(capsys, data, "--pairs", first, "-o", out, pair=False)[0] == 0
    before = _snapshot(out)
    other = tmp_path / "other.txt"
    other.write_text(f"{data / 'c.ply'} {data / 'b.ply'}\n")

    def refuse(*args, **kwargs):
        raise AssertionError("the model was loaded before the batch was checked")

    monkeypatch.setattr(ud2e.match.matcher.Matcher, "from_checkpoint", classmethod(refuse))
    code, _, err = _run(capsys, data, "--pairs", other, "-o", out, pair=False)
    assert code == 2 and len(err) == 1 and "0000" in err[0] and "--overwrite" in err[0]
    assert _snapshot(out) == before
    monkeypatch.undo()
    # the same pairs with other options: matched again (tests/cli/test_match_batch_resume.py), not refused
    code, stdout, err = _run(capsys, data, "--pairs", first, "-o", out, "--refine", "2", pair=False)
    assert (code, err) == (0, []) and "the options changed since the earlier result; matching it again" in stdout
    code, _, err = _run(capsys, data, "--pairs", other, "-o", out, "--overwrite", pair=False)
    assert (code, err) == (0, [])
    assert json.loads((out / "0000" / "report.json").read_text())["source"] == str(data / "c.ply")


def test_a_batch_refuses_a_folder_of_other_files(data, tmp_path, capsys, no_model):
    out = tmp_path / "out"
    out.mkdir()
    (out / "thesis.tex").write_text("years of work")
    code, _, err = _run(capsys, data, "--pairs", _pairs(tmp_path, data, [("a.ply", "b.ply")]), "-o", out, pair=False)
    assert code == 2 and len(err) == 1 and "index.tsv" in err[0]
    assert sorted(p.name for p in out.iterdir()) == ["thesis.tex"]
