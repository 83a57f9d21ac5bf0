"""The trainer: exact resume (in process and after SIGKILL), run-directory outputs, CLI errors."""

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from tests.synthetic_pairs import TINY_MODEL, ShapeList, assert_same_weights, body_dataset, model_weights, tiny_config
from ud2e.cli import main
from ud2e.config import TrainConfig, save_config
from ud2e.core.checkpoint import load_checkpoint
from ud2e.core.objective import TERMS
from ud2e.train.loop import LOG_COLUMNS, learning_rate, train


def log_rows(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "log.csv").open(newline="") as f:
        return [{k: v for k, v in row.items() if k != "time_s"} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def data():
    return body_dataset(6)


@pytest.fixture(scope="module")
def straight(tmp_path_factory, data):
    """An uninterrupted 8-step run, with validation every 4 steps and a phase switch on the way."""
    out = tmp_path_factory.mktemp("straight")
    summary = train(tiny_config(steps=8, val_every=2), data, out, val_dataset=ShapeList(data.shapes[:3]),
                    progress=False)
    return out, summary


def test_run_directory_contents(straight):
    out, summary = straight
    assert summary["step"] == 8 and {f"val_{k}" for k in ("c_de", "c_pr", "identity_c_de")} <= set(summary)
    with (out / "log.csv").open(newline="") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == LOG_COLUMNS == ("step", "pairs", "phase", "time_s", *TERMS, "total")
        rows = list(reader)
    assert [int(r["step"]) for r in rows] == [2, 4, 6, 8]
    assert [int(r["pairs"]) for r in rows] == [2, 4, 6, 8]  # one pair per step, one rank
    assert all(float(r[name]) >= 0 for r in rows for name in TERMS) and float(rows[0]["chamfer"]) > 0
    assert list((out / "tb").glob("events.out.tfevents.*"))
    assert (out / "curves.png").stat().st_size > 10_000  # loss terms and validation errors, drawn at the end
    validation = [json.loads(line) for line in (out / "validation.jsonl").read_text().splitlines()]
    assert [v["step"] for v in validation] == [2, 4, 6, 8] and all("c_de" in v for v in validation)
    assert json.loads((out / "config.json").read_text())["train"]["steps"] == 8
    state = load_checkpoint(out / "checkpoint.pt")
    assert state["step"] == 8 and state["config"] == tiny_config(steps=8, val_every=2)
    assert not list(out.glob(".*.tmp"))


def test_tensorboard_holds_every_term(straight):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(straight[0] / "tb"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {f"loss/{name}" for name in (*TERMS, "total")} <= tags and "val/c_de" in tags
    assert [e.step for e in events.Scalars("loss/chamfer")] == [2, 4, 6, 8]


def test_the_phase_switches_to_chamfer_alone(straight):
    rows = log_rows(straight[0])
    phases = [r["phase"] for r in rows]
    assert phases[0] == "cycle" and phases[-1] == "chamfer" and straight[1]["phase"] == "chamfer"
    assert all(float(r["cycle"]) == 0.0 for r in rows if r["phase"] == "chamfer")
    assert float(rows[0]["cycle"]) > 0


def test_resume_continues_exactly(tmp_path, straight, data):
    config, val = tiny_config(steps=8, val_every=2), ShapeList(data.shapes[:3])
    first = train(config, data, tmp_path, val_dataset=val, until=5, progress=False)
    assert first["step"] == 5 and load_checkpoint(tmp_path / "checkpoint.pt")["step"] == 5
    resumed = train(config, data, tmp_path, val_dataset=val, resume=True, progress=False)
    assert resumed["step"] == 8 and resumed["phase"] == straight[1]["phase"]
    assert_same_weights(model_weights(tmp_path), model_weights(straight[0]))
    assert log_rows(tmp_path) == log_rows(straight[0])  # each step once, same values
    assert (tmp_path / "validation.jsonl").read_text().count('"step"') == 4
    a, b = load_checkpoint(tmp_path / "checkpoint.pt"), load_checkpoint(straight[0] / "checkpoint.pt")
    assert a["tracker"] == b["tracker"] and torch.equal(a["rng"]["torch"], b["rng"]["torch"])
    for x, y in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert torch.equal(x["exp_avg_sq"], y["exp_avg_sq"])


def test_a_time_budget_stops_with_a_checkpoint_that_resumes_exactly(tmp_path, straight, data):
    config, val = tiny_config(steps=8, val_every=2), ShapeList(data.shapes[:3])
    burst = train(config, data, tmp_path, val_dataset=val, max_seconds=0.0, progress=False)
    assert burst["step"] == 1 and load_checkpoint(tmp_path / "checkpoint.pt")["step"] == 1
    resumed = train(config, data, tmp_path, val_dataset=val, resume=True, progress=False)
    assert resumed["step"] == 8
    assert_same_weights(model_weights(tmp_path), model_weights(straight[0]))


def test_batched_pairs_count_every_pair(tmp_path, data):
    summary = train(tiny_config(steps=4, val_every=4, batch_pairs=2), data, tmp_path, progress=False)
    assert summary["step"] == 4 and summary["pairs_per_second"] > 0
    assert [int(r["pairs"]) for r in log_rows(tmp_path)] == [4, 8]


def test_learning_rate_schedules():
    constant = TrainConfig(steps=100, lr=2e-3)
    assert [learning_rate(constant, k) for k in (0, 50, 99)] == [2e-3] * 3
    cosine = TrainConfig(steps=100, lr=2e-3, lr_schedule="cosine", lr_final=2e-5)
    assert learning_rate(cosine, 0) == 2e-3 and learning_rate(cosine, 100) == pytest.approx(2e-5, abs=1e-18)
    assert learning_rate(cosine, 50) == pytest.approx((2e-3 + 2e-5) / 2, rel=1e-12)
    rates = [learning_rate(cosine, k) for k in range(101)]
    assert all(a > b for a, b in zip(rates, rates[1:]))


def test_cosine_run_uses_the_schedule_and_resumes_exactly(tmp_path, data):
    config = tiny_config(steps=4, lr_schedule="cosine", lr_final=1e-5)
    train(config, data, tmp_path / "straight", progress=False)
    state = load_checkpoint(tmp_path / "straight" / "checkpoint.pt")
    assert state["optimizer"]["param_groups"][0]["lr"] == pytest.approx(learning_rate(config.train, 3))
    train(config, data, tmp_path / "split", until=2, progress=False)
    train(config, data, tmp_path / "split", resume=True, progress=False)
    assert_same_weights(model_weights(tmp_path / "split"), model_weights(tmp_path / "straight"))


def test_resume_with_more_steps_extends_the_run(tmp_path, data):
    train(tiny_config(steps=4), data, tmp_path, progress=False)
    summary = train(tiny_config(), data, tmp_path, resume=True, steps=6, progress=False)
    assert summary["step"] == 6 and load_checkpoint(tmp_path / "checkpoint.pt")["config"].train.steps == 6
    with pytest.raises(ValueError, match="past the requested 3 steps"):
        train(tiny_config(), data, tmp_path, resume=True, steps=3, progress=False)


def test_init_starts_a_fresh_run_from_given_weights(tmp_path, straight, data):
    start = model_weights(straight[0])
    lr = 1e-4
    summary = train(tiny_config(steps=1, lr=lr), data, tmp_path / "init", init=straight[0] / "checkpoint.pt",
                    progress=False)
    after = model_weights(tmp_path / "init")
    assert summary["step"] == 1 and load_checkpoint(tmp_path / "init" / "checkpoint.pt")["step"] == 1
    # Adam's first step moves every parameter by at most lr, so the run began at the given weights
    moved = max(float((after[k] - start[k]).abs().max()) for k in start if start[k].is_floating_point())
    assert 0 < moved <= lr * 1.001


def test_init_refusals(tmp_path, straight, data):
    ckpt = straight[0] / "checkpoint.pt"
    with pytest.raises(ValueError, match="cannot be combined with resume"):
        train(tiny_config(), data, straight[0], resume=True, init=ckpt, progress=False)
    with pytest.raises(ValueError, match="does not exist"):
        train(tiny_config(), data, tmp_path / "a", init=tmp_path / "missing.pt", progress=False)
    other = dataclasses.replace(TINY_MODEL, global_dim=24)
    with pytest.raises(ValueError, match="another model configuration .*global_dim"):
        train(tiny_config(model=other), data, tmp_path / "b", init=ckpt, progress=False)


def test_refuses_to_overwrite_or_resume_nothing(tmp_path, straight, data):
    with pytest.raises(ValueError, match="already holds a checkpoint"):
        train(tiny_config(), data, straight[0], progress=False)
    with pytest.raises(ValueError, match="cannot resume: no checkpoint"):
        train(tiny_config(), data, tmp_path / "new", resume=True, progress=False)
    with pytest.raises(ValueError, match="until must be in 1..8"):
        train(tiny_config(), data, tmp_path / "new", until=9, progress=False)


def test_cycle_phase_without_validation_uses_the_training_term(tmp_path, data):
    summary = train(tiny_config(steps=6, val_every=2, cycle_patience=100, cycle_max_fraction=0.5),
                    data, tmp_path, progress=False)
    phases = [r["phase"] for r in log_rows(tmp_path)]
    assert phases == ["cycle", "cycle", "chamfer"] and summary["phase"] == "chamfer"


# --- the command line -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    from ud2e.data.synth_store import generate_dataset

    root = tmp_path_factory.mktemp("synth")
    generate_dataset(root, 6, resolution="small", workers=1, progress=False)
    return root


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "ud2e", "train", *args]


def test_cli_kill_and_resume_gives_the_uninterrupted_weights(tmp_path, synth_dir):
    from ud2e.data.spec import open_dataset

    config = tiny_config(steps=30, checkpoint_every=3, val_every=5, log_every=2, workers=1)
    save_config(config, tmp_path / "tiny.json")
    run = tmp_path / "run"
    args = ["--data", f"{synth_dir}@0:4", "--val-data", f"{synth_dir}@4:6", "--out", str(run), "--threads", "1"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cli("--config", str(tmp_path / "tiny.json"), "--quiet", *args), env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 60
    while not (run / "checkpoint.pt").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.3)
    os.killpg(proc.pid, signal.SIGKILL)  # the trainer and its loader worker, at an arbitrary moment
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
    killed_at = load_checkpoint(run / "checkpoint.pt")["step"]  # loads: never half-written
    assert 0 < killed_at < 30

    done = subprocess.run(cli("--resume", *args), env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "parameters" in done.stderr  # the parameter count, printed at the start
    assert "step: 30" in done.stdout

    reference = tmp_path / "reference"
    torch.set_num_threads(1)
    train(config, open_dataset(f"{synth_dir}@0:4"), reference, val_dataset=open_dataset(f"{synth_dir}@4:6"),
          progress=False)
    assert_same_weights(model_weights(run), model_weights(reference))
    assert log_rows(run) == log_rows(reference)
    assert [int(r["step"]) for r in log_rows(run)] == list(range(2, 31, 2))
    assert (run / "validation.jsonl").read_text() == (reference / "validation.jsonl").read_text()


def one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


@pytest.mark.parametrize("content", [b"\x00garbage" * 100, b"", None], ids=["random", "empty", "foreign"])
def test_cli_corrupt_checkpoint_is_one_line_and_exit_2(tmp_path, capsys, synth_dir, content):
    run = tmp_path / "run"
    run.mkdir()
    if content is None:
        torch.save({"weights": torch.zeros(3)}, run / "checkpoint.pt")
    else:
        (run / "checkpoint.pt").write_bytes(content)
    err = one_line_error(capsys, ["train", "--data", str(synth_dir), "--out", str(run), "--resume"])
    assert err.startswith("ud2e train: error: checkpoint") and ("corrupt" in err or "not a ud2e checkpoint" in err)


def test_cli_truncated_checkpoint(tmp_path, capsys, straight, synth_dir):
    run = tmp_path / "run"
    run.mkdir()
    good = (straight[0] / "checkpoint.pt").read_bytes()
    (run / "checkpoint.pt").write_bytes(good[: len(good) * 2 // 3])
    err = one_line_error(capsys, ["train", "--data", str(synth_dir), "--out", str(run), "--resume"])
    assert "is corrupt or not a torch file" in err


def test_resume_accepts_the_run_own_config(straight):
    """Re-running the training command with --resume appended is fine when the config is the run's own."""
    from ud2e.cli.train import _check_same_run

    _check_same_run(tiny_config(steps=99, val_every=2), straight[0])  # another length is allowed
    with pytest.raises(ValueError, match="differs in train.seed"):
        _check_same_run(tiny_config(steps=8, val_every=2).with_train(seed=5), straight[0])


def test_cli_usage_errors(tmp_path, capsys, straight, synth_dir):
    err = one_line_error(capsys, ["train", "--data", str(synth_dir), "--out", str(tmp_path / "x"), "--resume"])
    assert "cannot resume: no checkpoint" in err
    err = one_line_error(capsys, ["train", "--data", str(synth_dir), "--out", str(straight[0])])
    assert "already holds a checkpoint" in err
    err = one_line_error(capsys, ["train", "--data", str(synth_dir), "--out", str(straight[0]), "--resume",
                                  "--config", "cpu"])
    assert "was trained with another config (differs in model.channels" in err and "drop --config" in err
    err = one_line_error(capsys, ["train", "--data", str(synth_dir), "--out", str(tmp_path), "--config", "nope"])
    assert "neither a preset" in err
    err = one_line_error(capsys, ["train", "--data", str(synth_dir), "--out", str(tmp_path), "--steps", "0"])
    assert "--steps must be >= 1" in err
