"""`ud2e match` onto a partial target with the bundled models: the source vertices without a counterpart are -1
in correspondence.txt (as many as report.json counts), and --partial / --whole choose the route."""

import json

import numpy as np
import pytest

from ud2e.cli import main
from ud2e.data.posed import one_person_poses
from ud2e.mesh.io import save_mesh
from ud2e.mesh.scan_cuts import single_view, view_direction


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("partial")
    source, target = one_person_poses(2, seed=0)
    save_mesh(root / "source.ply", source.verts, source.faces)
    save_mesh(root / "target.ply", target.verts, target.faces)
    cut = single_view(np.asarray(target.verts, dtype=np.float64), np.asarray(target.faces), view_direction(0))
    save_mesh(root / "view.ply", cut.verts, cut.faces)
    return root


def _match(capsys, root, target, out, *extra):
    code = main(["match", str(root / "source.ply"), str(root / target), "-o", str(out), "--no-picture",
                 "--threads", "1", *extra])
    return code, capsys.readouterr()


def test_the_rows_without_a_counterpart_are_minus_one(files, tmp_path, capsys):
    code, captured = _match(capsys, files, "view.ply", tmp_path / "out")
    assert code == 0
    rows = np.loadtxt(tmp_path / "out" / "correspondence.txt", dtype=np.int64)
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    count = report["partial"]["source_vertices_without_counterpart"]
    assert report["partial"]["route"] == "partial" and 0 < count < len(rows)
    assert int((rows == -1).sum()) == count and rows.max() < report["vertices"]["target"]
    assert f"{count} of {len(rows)} source vertices without a counterpart (-1)" in captured.out


def test_partial_and_whole_choose_the_route(files, tmp_path, capsys):
    code, _ = _match(capsys, files, "view.ply", tmp_path / "whole", "--whole")
    assert code == 0
    assert json.loads((tmp_path / "whole" / "report.json").read_text())["partial"]["route"] == "whole"
    assert np.loadtxt(tmp_path / "whole" / "correspondence.txt", dtype=np.int64).min() >= 0
    code, _ = _match(capsys, files, "target.ply", tmp_path / "forced", "--partial")
    assert code == 0
    report = json.loads((tmp_path / "forced" / "report.json").read_text())
    assert report["partial"]["route"] == "partial" and not report["partial"]["detected"]
    code, captured = _match(capsys, files, "view.ply", tmp_path / "both", "--partial", "--whole")
    assert code == 2 and "not allowed with argument" in captured.err
