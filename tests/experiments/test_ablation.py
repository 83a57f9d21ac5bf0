"""The ablation: variants as config switches, five runs, a 5 + 1 row table, resume and reuse of runs."""

from __future__ import annotations

import dataclasses
import json

import pytest

from ud2e.cli import main
from ud2e.config import PRESETS, config_to_dict
from ud2e.core.checkpoint import load_checkpoint
from ud2e.experiments.ablation import COLUMNS, VARIANTS, ablation_table, variant_config

TINY_JSON = {
    "name": "cpu",
    "model": {"channels": [8, 8, 8, 8], "global_dim": 16, "intrinsic_hidden": 16, "extrinsic_hidden": [16, 16],
              "decoder_channels": 8, "head_hidden": 8},
    "geometry": {"decimate_to": 400},
    "train": {"steps": 3, "workers": 0, "val_pairs": 1, "val_every": 100, "checkpoint_every": 100,
              "log_every": 1, "cycle_min_steps": 1},
}


def test_each_variant_changes_exactly_one_switch():
    with_lookup = PRESETS["cpu"]
    assert with_lookup.model.lookup
    base = variant_config(with_lookup, "full")  # Table 1 ablates the paper's network: no lookup stage in any row
    assert base == with_lookup.replace(model=dataclasses.replace(with_lookup.model, lookup=False))
    assert variant_config(base, "full") == base
    expected = {
        "ge": ("model", "variant", "ge"),
        "wo_tp": ("geometry", "assignment", "knn"),
        "wo_mmd": ("losses", "mmd", 0.0),
        "3d": ("model", "canonical_dim", 3),
    }
    flat_base = config_to_dict(base)
    for key, (section, field, value) in expected.items():
        flat = config_to_dict(variant_config(base, key))
        assert flat[section][field] == value != flat_base[section][field]
        flat[section][field] = flat_base[section][field]
        assert flat == flat_base  # nothing else differs
    with pytest.raises(ValueError, match="variant must be one of"):
        variant_config(base, "no_cycle")


def test_table_shape():
    rows = [{"method": m, "R_Gt": 1.0, "R_Ch": 2.0, "C_De": 3.0, "C_Pr": None} for m in ("identity", "Ours")]
    lines = ablation_table(rows).strip().splitlines()
    assert lines[0] == "| Method | R_Gt | R_Ch | C_De | C_Pr |"
    assert lines[-1] == "| Ours | 1.00 | 2.00 | 3.00 | n/a |"


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from ud2e.data.synth_store import generate_dataset

    root = tmp_path_factory.mktemp("ablation")
    generate_dataset(root / "synth", 6, resolution="small", workers=1, progress=False)
    (root / "tiny.json").write_text(json.dumps(TINY_JSON))
    return root


def _ablate(capsys, data, *extra):
    code = main(["ablate", "--data", str(data / "synth"), "--out", str(data / "abl"), "--config",
                 str(data / "tiny.json"), "--max-pairs", "2", "--threads", "1", "--quiet", *map(str, extra)])
    out, err = capsys.readouterr()
    return code, out, err


def test_ablation_trains_resumes_and_reuses(data, capsys):
    code, out, err = _ablate(capsys, data, "--steps", 2)
    assert code == 0, err
    summary = json.loads((data / "abl" / "ablation.json").read_text())
    assert {v["status"] for v in summary["variants"].values()} == {"trained"}

    code, out, err = _ablate(capsys, data, "--steps", 3)  # a longer budget continues every partial run
    assert code == 0, err
    summary = json.loads((data / "abl" / "ablation.json").read_text())
    assert {v["status"] for v in summary["variants"].values()} == {"resumed"}
    for key, _ in VARIANTS:
        run = data / "abl" / key
        assert load_checkpoint(run / "checkpoint.pt")["step"] == 3
        assert (run / "eval" / "metrics.json").exists()
    assert load_checkpoint(data / "abl" / "ge" / "checkpoint.pt")["config"].model.variant == "ge"
    assert load_checkpoint(data / "abl" / "wo_tp" / "checkpoint.pt")["config"].geometry.assignment == "knn"

    table = (data / "abl" / "table.md").read_text()
    assert out == table
    rows = [line for line in table.splitlines() if line.startswith("| ") and not line.startswith("| Method")]
    assert [r.split("|")[1].strip() for r in rows] == ["identity", "Ours-GE", "Ours-w/oTP", "Ours-w/oMMD",
                                                       "Ours-3D", "Ours"]
    # Each row is its own run's evaluation, as written in OUT/<key>/eval/metrics.json; the identity row is the
    # baseline, which every variant's evaluation computed alike (same shapes, same pairs).
    reports = {key: json.loads((data / "abl" / key / "eval" / "metrics.json").read_text()) for key, _ in VARIANTS}
    identity = reports["full"]["means"]["identity"]
    assert all(report["means"]["identity"] == identity for report in reports.values())
    expected = [identity] + [reports[key]["means"]["model"] for key, _ in VARIANTS]
    for row, means in zip(rows, expected):
        cells = [c.strip() for c in row.split("|")[2:-1]]
        assert cells == [f"{means[c]:.2f}" for c in COLUMNS], row
        # Chamfer pairs every point with its nearest, R_Gt with a given one (all vertices: one topology).
        assert 0 < means["R_Ch"] <= means["R_Gt"] and means["C_Pr"] > 0

    stamps = {key: (data / "abl" / key / "checkpoint.pt").stat().st_mtime_ns for key, _ in VARIANTS}
    code, out2, err = _ablate(capsys, data, "--steps", 3)  # finished: nothing trains, nothing re-evaluates
    assert code == 0, err
    summary = json.loads((data / "abl" / "ablation.json").read_text())
    assert all(v["status"] == "reused" and v["evaluation_reused"] for v in summary["variants"].values())
    assert stamps == {key: (data / "abl" / key / "checkpoint.pt").stat().st_mtime_ns for key, _ in VARIANTS}
    assert out2 == out

    code, _, err = _ablate(capsys, data, "--steps", 2)
    assert code == 2 and "more than --steps 2" in err and len(err.strip().splitlines()) == 1
    code, _, err = _ablate(capsys, data, "--steps", 3, "--seed", 5)
    assert code == 2 and "another config (train differ)" in err


def test_bad_ablation_inputs(data, capsys):
    code, _, err = _ablate(capsys, data, "--steps", 0)
    assert code == 2 and "--steps must be >= 1" in err
    code = main(["ablate", "--data", str(data / "nowhere"), "--out", str(data / "abl2"), "--quiet"])
    assert code == 2 and "no such path" in capsys.readouterr().err
