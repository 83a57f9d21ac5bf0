"""Quiet and clean (issue 12): no third-party banners or raw warnings on the console, no unsafe advice."""

import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
import trimesh

from ud2e.cli import main
from ud2e.config import GeometryConfig
import ud2e.core.inference
from ud2e.core.inference import prepare_shape


@pytest.mark.slow
def test_synth_prints_its_summary_and_nothing_else(tmp_path):
    """Before: Warp's start-up banner on stdout and a missing-CUDA-driver warning on stderr."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-m", "ud2e", "synth", "--n", "1", "--out", str(tmp_path / "synth"), "--workers", "1",
         "--resolution", "small", "--quiet"],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    lines = done.stdout.splitlines()
    assert len(lines) == 1 and lines[0].startswith("out_dir: ") and "Warp" not in done.stdout


def test_a_decimation_warning_is_reported_not_printed(monkeypatch):
    """Before: a raw RuntimeWarning with a source line of inference.py reached the console on remeshed targets."""
    real = ud2e.core.inference.decimate_mesh

    def noisy(*args, **kwargs):
        warnings.warn("decimation left a non-manifold edge; returning it anyway", RuntimeWarning, stacklevel=2)
        return real(*args, **kwargs)

    monkeypatch.setattr(ud2e.core.inference, "decimate_mesh", noisy)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning escaping prepare_shape fails the test
        shape = prepare_shape(np.asarray(sphere.vertices), np.asarray(sphere.faces), GeometryConfig(decimate_to=200))
    assert shape.warnings == ("decimation left a non-manifold edge; returning it anyway",)


def test_a_checkpoint_of_random_bytes_gets_no_unsafe_advice(tmp_path, capsys):
    """Before: torch's advice to load with weights_only=False (which runs any code in the file)."""
    (tmp_path / "random.pt").write_bytes(np.random.default_rng(0).bytes(4096))
    sphere = trimesh.creation.icosphere(subdivisions=1)
    sphere.export(tmp_path / "a.ply")
    code = main(["match", str(tmp_path / "a.ply"), str(tmp_path / "a.ply"), "-o", str(tmp_path / "out"),
                 "--checkpoint", str(tmp_path / "random.pt")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "corrupt or not a torch file" in err[0]
    assert "weights_only" not in err[0] and "False" not in err[0]
