"""The README's first command, `ud2e demo`, run for real with the bundled model on the bundled pair."""

import json

import numpy as np

from ud2e.checkpoint import load_checkpoint
from ud2e.cli import main
from ud2e.config import load_config
from ud2e.match import default_checkpoint
from ud2e.mesh.io import load_mesh


def test_bundled_checkpoint_loads_and_is_the_cpu_network():
    state = load_checkpoint(default_checkpoint())
    assert state["config"].model == load_config("cpu").model
    assert state["step"] > 0 and state["optimizer"] == {}


def test_demo_writes_a_match_and_reports_its_error(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "C_De" in printed and "centred on the target" in printed
    for name in ("deformed.ply", "correspondence.txt", "report.json", "match.png"):
        assert (out / name).stat().st_size > 0
    deformed = load_mesh(out / "deformed.ply")
    assert deformed.verts.shape == (13348, 3)
    corr = np.loadtxt(out / "correspondence.txt", dtype=np.int64)
    assert corr.shape == (13348,) and corr.min() >= 0 and corr.max() < 6000
    report = json.loads((out / "report.json").read_text())
    assert report["chamfer"]["after"] < report["chamfer"]["before"]
    # A second run over its own earlier result replaces it (the folder holds a ud2e result).
    assert main(["demo", "--out", str(out)]) == 0
