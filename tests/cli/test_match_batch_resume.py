"""`ud2e match --pairs` resumes by content (issue 33 items 4 and 5): a pair is "done earlier" only when its
files' bytes, the checkpoint's bytes and every option that changes a written file are those of its earlier
result; and `--shard-from-env` turns a job array's task id (from 0, from 1, in steps) into a 0-based shard.

Tiny spheres and an untrained checkpoint, `--network-only --frame given --no-picture`: the tests are about
which pairs run, not about their maps.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import ud2e.cli.match_batch
from tests.synthetic_pairs import match_config
from ud2e.cli import main
from ud2e.cli.match_batch import shard_from_env
from ud2e.core.checkpoint import save_checkpoint
from ud2e.mesh.io import save_mesh
from ud2e.nn.model import UD2ENet

TINY = match_config(decimate_to=200)
SLURM = ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_MIN", "SLURM_ARRAY_TASK_MAX", "SLURM_ARRAY_TASK_COUNT",
         "SLURM_ARRAY_TASK_STEP")
SGE = ("SGE_TASK_ID", "SGE_TASK_FIRST", "SGE_TASK_LAST", "SGE_TASK_STEPSIZE")
ARRAY_VARIABLES = (*SLURM, *SGE, "PBS_ARRAY_INDEX", "PBS_ARRAYID")


def _tiny_checkpoint(path, seed):
    torch.manual_seed(seed)
    save_checkpoint(path, UD2ENet(TINY.model), None, 0, {}, TINY)


@pytest.fixture
def data(tmp_path):
    """Meshes a, b, c, a checkpoint and a pairs file of three pairs, in a folder of the test's own (the tests
    edit them in place)."""
    root = tmp_path / "data"
    root.mkdir()
    _tiny_checkpoint(root / "tiny.pt", 0)
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.9)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    for name, scale in (("a", [1.0, 1.0, 1.0]), ("b", [1.0, 1.2, 0.9]), ("c", [0.9, 1.1, 1.0])):
        save_mesh(root / f"{name}.ply", verts * scale, faces)
    (root / "pairs.txt").write_text("a.ply b.ply\nb.ply c.ply\nc.ply a.ply\n")
    return root


@pytest.fixture
def no_array(monkeypatch):
    """No job array variables from the environment the tests run in (a test may run inside a SLURM job)."""
    for name in ARRAY_VARIABLES:
        monkeypatch.delenv(name, raising=False)


def _batch(capsys, data, out, *argv):
    code = main(["match", "--pairs", str(data / "pairs.txt"), "-o", str(out), "--checkpoint", str(data / "tiny.pt"),
                 "--network-only", "--frame", "given", "--no-picture", "--threads", "1", *map(str, argv)])
    captured = capsys.readouterr()
    return code, captured.out, [line for line in captured.err.splitlines() if line.strip()]


def _statuses(out, name="index.tsv"):
    return [row.split("\t")[-1] for row in (out / name).read_text().splitlines()[1:]]


def _snapshot(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _pair_files(out):
    return {k: _snapshot(out / f"{k:04d}") for k in range(3)}


def test_an_unchanged_rerun_skips_every_pair_and_touches_nothing(data, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    assert _batch(capsys, data, out)[0] == 0
    report = json.loads((out / "0000" / "report.json").read_text())
    assert set(report["resume"]) == {"source", "target", "checkpoint", "template", "options"}
    assert report["resume"]["template"] == "none" and len(report["resume"]["source"]) == 40
    before = _pair_files(out)
    hashed = []
    real = ud2e.cli.match_batch.file_sha1
    monkeypatch.setattr(ud2e.cli.match_batch, "file_sha1", lambda path: hashed.append(path) or real(path))

    code, stdout, err = _batch(capsys, data, out)
    assert (code, err) == (0, [])
    assert stdout.count("done earlier, skipped") == 3 and "3 of 3 pairs matched (3 done earlier)" in stdout
    assert _statuses(out) == ["done earlier"] * 3
    assert _pair_files(out) == before
    assert sorted(p.name for p in hashed) == ["a.ply", "b.ply", "c.ply", "tiny.pt"]  # each file once a run


def test_a_mesh_edited_in_place_is_matched_again(data, tmp_path, capsys):
    out = tmp_path / "out"
    assert _batch(capsys, data, out)[0] == 0
    before = _pair_files(out)
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.9)
    save_mesh(data / "c.ply", np.asarray(sphere.vertices) * [1.0, 1.3, 0.8], np.asarray(sphere.faces))  # same name

    code, stdout, err = _batch(capsys, data, out)
    assert (code, err) == (0, [])
    assert "0000: done earlier, skipped" in stdout
    assert f"{out / '0001'}: the target changed since the earlier result; matching it again" in stdout
    assert f"{out / '0002'}: the source changed since the earlier result; matching it again" in stdout
    assert _statuses(out) == ["done earlier", "matched", "matched"]
    after = _pair_files(out)
    assert after[0] == before[0]
    keys = [json.loads(files[Path("report.json")])["resume"] for files in (before[1], after[1], before[2], after[2])]
    assert keys[0]["target"] != keys[1]["target"] and keys[0]["source"] == keys[1]["source"]
    assert keys[2]["source"] != keys[3]["source"] and keys[2]["target"] == keys[3]["target"]
    assert _batch(capsys, data, out)[1].count("done earlier, skipped") == 3


def test_a_checkpoint_retrained_under_the_same_path_is_matched_again(data, tmp_path, capsys):
    out = tmp_path / "out"
    assert _batch(capsys, data, out)[0] == 0
    first = json.loads((out / "0000" / "report.json").read_text())["resume"]
    _tiny_checkpoint(data / "tiny.pt", 1)  # other weights, the same file name

    code, stdout, err = _batch(capsys, data, out)
    assert (code, err) == (0, [])
    assert stdout.count("the checkpoint changed since the earlier result; matching it again") == 3
    assert "done earlier" not in stdout and _statuses(out) == ["matched"] * 3
    again = json.loads((out / "0000" / "report.json").read_text())["resume"]
    assert again["checkpoint"] != first["checkpoint"]
    assert {k: v for k, v in again.items() if k != "checkpoint"} == {k: v for k, v in first.items() if k != "checkpoint"}


def test_npy_or_format_added_on_a_rerun_writes_them_and_keeps_the_users_files(data, tmp_path, capsys):
    out = tmp_path / "out"
    assert _batch(capsys, data, out)[0] == 0
    (out / "0001" / "notes.txt").write_text("mine")

    code, stdout, err = _batch(capsys, data, out, "--npy")
    assert (code, err) == (0, [])
    assert stdout.count("the options changed since the earlier result; matching it again") == 3
    for k in range(3):
        found = np.load(out / f"{k:04d}" / "correspondence.npy")
        np.testing.assert_array_equal(found, np.loadtxt(out / f"{k:04d}" / "correspondence.txt", dtype=np.int64))
    assert _batch(capsys, data, out, "--npy")[1].count("done earlier, skipped") == 3

    code, _, err = _batch(capsys, data, out, "--format", "obj")  # and without --npy: ud2e's own .npy goes
    assert (code, err) == (0, [])
    assert sorted(p.name for p in (out / "0001").iterdir()) == [
        "correspondence.txt", "deformed.obj", "notes.txt", "report.json"]
    assert (out / "0001" / "notes.txt").read_text() == "mine"


def test_picture_and_matching_options_are_part_of_the_key(data, tmp_path, capsys):
    out = tmp_path / "out"
    assert _batch(capsys, data, out)[0] == 0
    for argv in (["--seed", "3"], ["--units", "m"]):
        code, stdout, _ = _batch(capsys, data, out, *argv)
        assert code == 0 and stdout.count("the options changed") == 3, argv
    code = main(["match", "--pairs", str(data / "pairs.txt"), "-o", str(out), "--checkpoint", str(data / "tiny.pt"),
                 "--network-only", "--frame", "given", "--threads", "1", "--units", "m"])  # the picture back
    assert code == 0 and capsys.readouterr().out.count("the options changed") == 3
    assert (out / "0000" / "match.png").is_file()


def test_a_result_without_a_resume_key_is_matched_again(data, tmp_path, capsys):
    """A folder an older ud2e wrote (no "resume" in report.json) cannot be trusted to be of these bytes."""
    out = tmp_path / "out"
    assert _batch(capsys, data, out)[0] == 0
    path = out / "0001" / "report.json"
    report = json.loads(path.read_text())
    del report["resume"]
    path.write_text(json.dumps(report))
    code, stdout, err = _batch(capsys, data, out)
    assert (code, err) == (0, []) and stdout.count("done earlier, skipped") == 2
    assert "0001: the earlier result keeps no resume key (an older ud2e); matching it again" in stdout
    assert "resume" in json.loads(path.read_text())


def test_a_mesh_gone_since_the_earlier_run_fails_that_pair_and_keeps_its_result(data, tmp_path, capsys):
    out = tmp_path / "out"
    assert _batch(capsys, data, out)[0] == 0
    before = _pair_files(out)
    (data / "c.ply").unlink()
    code, stdout, err = _batch(capsys, data, out)
    assert code == 2 and stdout.count("done earlier, skipped") == 1
    assert _statuses(out)[0] == "done earlier" and all(s.startswith("failed: ") for s in _statuses(out)[1:])
    assert err[-1].startswith("ud2e match: error: 1 of 3 pairs matched (1 done earlier); failed: 0001 (line 2), 0002")
    assert _pair_files(out) == before


def _task_env(monkeypatch, task, first, count, step=1):
    monkeypatch.setenv("SLURM_ARRAY_TASK_ID", str(task))
    monkeypatch.setenv("SLURM_ARRAY_TASK_MIN", str(first))
    monkeypatch.setenv("SLURM_ARRAY_TASK_MAX", str(first + (count - 1) * step))
    monkeypatch.setenv("SLURM_ARRAY_TASK_COUNT", str(count))
    monkeypatch.setenv("SLURM_ARRAY_TASK_STEP", str(step))


def test_a_job_array_of_task_ids_from_1_covers_every_pair_once(data, tmp_path, capsys, monkeypatch, no_array):
    """`sbatch --array=1-2`: tasks 1 and 2 of 2 take the shards 0/2 and 1/2; the last one no longer exits 2
    and no pair is left out. Run again, every task finds its pairs done."""
    out = tmp_path / "out"
    seen = []
    for task in (1, 2):
        _task_env(monkeypatch, task, first=1, count=2)
        code, stdout, err = _batch(capsys, data, out, "--shard-from-env")
        assert (code, err) == (0, []), (task, err)
        rows = (out / f"index.{task - 1}-of-2.tsv").read_text().splitlines()[1:]
        seen += [row.split("\t")[0] for row in rows]
    assert sorted(seen) == ["0000", "0001", "0002"]  # every pair, each exactly once
    assert sorted(p.name for p in out.iterdir()) == ["0000", "0001", "0002", "index.0-of-2.tsv", "index.1-of-2.tsv"]
    for task in (1, 2):
        _task_env(monkeypatch, task, first=1, count=2)
        code, stdout, _ = _batch(capsys, data, out, "--shard-from-env")
        assert code == 0 and "done earlier" in stdout and "matching it again" not in stdout


@pytest.mark.parametrize("first, step", [(1, 1), (0, 1), (5, 1), (1, 3)])
def test_every_task_of_a_slurm_array_gets_its_own_shard(first, step):
    count = 4
    ids = [first + i * step for i in range(count)]
    shards = [shard_from_env({"SLURM_ARRAY_TASK_ID": str(task), "SLURM_ARRAY_TASK_MIN": str(first),
                              "SLURM_ARRAY_TASK_MAX": str(ids[-1]), "SLURM_ARRAY_TASK_COUNT": str(count),
                              "SLURM_ARRAY_TASK_STEP": str(step)}) for task in ids]
    assert shards == [(k, count) for k in range(count)]
    # without MAX and STEP (older SLURM): a step of 1
    if step == 1:
        assert shard_from_env({"SLURM_ARRAY_TASK_ID": str(first + 3), "SLURM_ARRAY_TASK_MIN": str(first),
                               "SLURM_ARRAY_TASK_COUNT": "4"}) == (3, 4)


def test_every_task_of_an_sge_array_gets_its_own_shard():
    """`qsub -t 2-10:4`: the tasks 2, 6 and 10."""
    env = {"SGE_TASK_FIRST": "2", "SGE_TASK_LAST": "10", "SGE_TASK_STEPSIZE": "4"}
    assert [shard_from_env({**env, "SGE_TASK_ID": str(t)}) for t in (2, 6, 10)] == [(0, 3), (1, 3), (2, 3)]
    assert shard_from_env({"SGE_TASK_ID": "1", "SGE_TASK_FIRST": "1", "SGE_TASK_LAST": "1"}) == (0, 1)


@pytest.mark.parametrize("env, message", [
    ({}, "no job array task in the environment"),
    ({"SLURM_ARRAY_TASK_ID": "3"}, "SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT not set"),
    ({"SLURM_ARRAY_TASK_ID": "3", "SLURM_ARRAY_TASK_MIN": "1", "SLURM_ARRAY_TASK_COUNT": "x"},
     "SLURM_ARRAY_TASK_COUNT must be an integer, got 'x'"),
    ({"SLURM_ARRAY_TASK_ID": "5", "SLURM_ARRAY_TASK_MIN": "1", "SLURM_ARRAY_TASK_COUNT": "4"},
     "task id 5 is not one of the 4 ids from 1"),
    ({"SLURM_ARRAY_TASK_ID": "0", "SLURM_ARRAY_TASK_MIN": "1", "SLURM_ARRAY_TASK_COUNT": "4"},
     "task id 0 is not one of the 4 ids from 1"),
    ({"SLURM_ARRAY_TASK_ID": "4", "SLURM_ARRAY_TASK_MIN": "1", "SLURM_ARRAY_TASK_MAX": "9",
      "SLURM_ARRAY_TASK_COUNT": "3", "SLURM_ARRAY_TASK_STEP": "1"}, "an array of listed ids"),
    ({"SGE_TASK_ID": "undefined", "SGE_TASK_FIRST": "undefined", "SGE_TASK_LAST": "undefined"},
     "SGE_TASK_ID must be an integer, got 'undefined'"),
    ({"SGE_TASK_ID": "3", "SGE_TASK_FIRST": "1"}, "SGE_TASK_LAST not set"),
    ({"PBS_ARRAY_INDEX": "3"}, r"give --shard \$\(\(PBS_ARRAY_INDEX - FIRST\)\)/N"),
])
def test_missing_or_inconsistent_array_variables_are_named(env, message):
    with pytest.raises(ValueError, match=message) as info:
        shard_from_env(env)
    assert str(info.value).startswith("--shard-from-env: ") and "\n" not in str(info.value)


@pytest.mark.parametrize("argv, env, message", [
    (["--shard-from-env"], {}, "--shard-from-env: no job array task in the environment"),
    (["--shard-from-env"], {"SLURM_ARRAY_TASK_ID": "1"}, "SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT not set"),
    (["--shard-from-env", "--shard", "0/2"], {}, "give --shard 0/2 or --shard-from-env, not both"),
    (["--shard", "4/4"], {}, "K is 0-based; for a job array's task id that may start at 1, give --shard-from-env"),
])
def test_a_bad_shard_from_the_environment_is_one_line_exit_2_before_any_work(data, tmp_path, capsys, monkeypatch,
                                                                            no_array, argv, env, message):
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    code, _, err = _batch(capsys, data, tmp_path / "out", *argv)
    assert code == 2 and len(err) == 1 and err[0].startswith("ud2e match: error: ") and message in err[0], err
    assert not (tmp_path / "out").exists()


def test_shard_from_env_needs_a_pairs_file(data, tmp_path, capsys):
    code = main(["match", str(data / "a.ply"), str(data / "b.ply"), "-o", str(tmp_path / "out"), "--shard-from-env"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "need --pairs FILE" in err[0]
