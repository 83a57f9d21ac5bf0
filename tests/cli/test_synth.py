"""`ud2e synth` run as a user runs it: a separate process, then the dataset read back; its errors as processes."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from ud2e.data.synthetic import SyntheticHumans


def run_cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "ud2e", *args], env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_synth_process_writes_a_readable_dataset_and_refuses_other_settings(tmp_path):
    out = tmp_path / "bodies"
    done = run_cli("synth", "--n", "3", "--out", str(out), "--resolution", "small", "--seed", "4", "--quiet")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    summary = done.stdout.strip().splitlines()[-1]
    assert summary.startswith(f"out_dir: {out}, n: 3, resolution: small, shards: 1, generated_shards: 1"), summary
    index = json.loads((out / "index.json").read_text())
    assert len(index["samples"]) == 3
    data = SyntheticHumans(out)
    assert len(data) == 3
    shapes = [data[i] for i in range(3)]
    assert all(s.verts.shape == (2757, 3) and np.isfinite(s.verts).all() for s in shapes)
    assert all(np.array_equal(s.gt_index, np.arange(2757)) for s in shapes)  # one topology: row k is vertex k
    assert not np.allclose(shapes[0].verts, shapes[1].verts)  # three different bodies

    again = run_cli("synth", "--n", "4", "--out", str(out), "--resolution", "small", "--seed", "4", "--quiet")
    lines = again.stderr.strip().splitlines()
    assert again.returncode == 2 and len(lines) == 1, again.stderr[-3000:]
    assert lines[0].startswith("ud2e synth: error: ") and str(out) in lines[0] and "other settings" in lines[0]
    assert len(SyntheticHumans(out)) == 3  # the dataset is left as it was


@pytest.mark.slow
def test_synth_hard_poses_are_recorded_and_another_pose_set_is_refused(tmp_path):
    out = tmp_path / "hard"
    common = ("synth", "--n", "2", "--out", str(out), "--resolution", "small", "--seed", "1", "--quiet")
    done = run_cli(*common, "--poses", "hard")
    assert done.returncode == 0, done.stderr[-3000:]
    index = json.loads((out / "index.json").read_text())
    assert index["settings"]["poses"] == "hard"
    assert all(s["pose_mode"] == "hard" and "pose_kind" in s for s in index["samples"])

    again = run_cli(*common)  # the default, --poses standard
    lines = again.stderr.strip().splitlines()
    assert again.returncode == 2 and len(lines) == 1, again.stderr[-3000:]
    assert lines[0].startswith("ud2e synth: error: ") and "poses: existing 'hard' vs requested 'standard'" in lines[0]


def test_synth_bad_option_is_one_line_and_exit_2(tmp_path):
    done = run_cli("synth", "--n", "0", "--out", str(tmp_path / "never"), "--quiet")
    assert done.returncode == 2, done.stderr[-3000:]
    assert done.stderr.strip() == "ud2e synth: error: --n must be positive, got 0"
    assert not (tmp_path / "never").exists()
