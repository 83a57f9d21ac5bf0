"""DistributedDataParallel on CPUs: two gloo ranks under torchrun end with identical replicas, agree with one
process that takes as many pairs per step, and resume exactly."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.synthetic_pairs import assert_same_weights, model_weights, tiny_config
from ud2e.config import save_config
from ud2e.train.ranks import broadcast_float

REPO = Path(__file__).resolve().parents[2]


def torchrun(*args: str) -> None:
    """`python -m torch.distributed.run` with two CPU ranks, from the repository root."""
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", *args]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    """Six small synthetic bodies: shapes 0-3 train, 4-5 validate."""
    from ud2e.data.synth_store import generate_dataset

    root = tmp_path_factory.mktemp("ddp-data") / "synth"
    generate_dataset(root, 6, resolution="small", workers=1, progress=False)
    return root


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory, synth):
    root = tmp_path_factory.mktemp("ddp")
    config = tiny_config(steps=6, val_every=2, checkpoint_every=4, log_every=1, cycle_patience=1)
    save_config(config, root / "tiny.json")
    (root / "dump").mkdir()
    torchrun("-m", "tests.synthetic_pairs", str(root / "tiny.json"), f"{synth}@0:4", f"{synth}@4:6",
             str(root / "run"), str(root / "dump"))
    ranks = [torch.load(root / "dump" / f"rank{r}.pt", weights_only=True) for r in (0, 1)]
    return root, ranks


def test_replicas_end_identical(ddp_run):
    _, (rank0, rank1) = ddp_run
    # state_dict: parameters and buffers (BatchNorm buffers too, where the network keeps running statistics)
    assert_same_weights(rank0["weights"], rank1["weights"])
    assert rank0["summary"]["step"] == rank1["summary"]["step"] == 6
    assert rank0["summary"]["phase"] == rank1["summary"]["phase"]


def test_rank_zero_alone_writes_the_run(ddp_run):
    root, (rank0, _) = ddp_run
    run = root / "run"
    assert_same_weights(model_weights(run), rank0["weights"])
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint.pt", "config.json", "curves.png", "log.csv", "tb",
                                                     "validation.jsonl"]
    steps = [line.split(",")[0] for line in (run / "log.csv").read_text().splitlines()[1:]]
    assert steps == ["1", "2", "3", "4", "5", "6"]
    assert len(list((run / "tb").glob("events.out.tfevents.*"))) == 1
    assert len((run / "validation.jsonl").read_text().splitlines()) == 3


def test_replicas_trained(ddp_run):
    from tests.synthetic_pairs import TINY_MODEL
    from ud2e.nn.model import UD2ENet

    torch.manual_seed(0)
    initial = UD2ENet(TINY_MODEL).state_dict()
    trained = ddp_run[1][0]["weights"]
    assert not torch.equal(initial["decoder.translation_head.3.weight"], trained["decoder.translation_head.3.weight"])


def test_broadcast_float_uses_the_given_device(monkeypatch):
    seen = []
    monkeypatch.setattr(torch.distributed, "broadcast", lambda t, src: seen.append((t.device, t.dtype, src)))
    assert broadcast_float(0.25, 1, torch.device("meta")) == 0.25 and not seen  # one process: no collective
    with pytest.raises(RuntimeError, match="meta"):  # a meta tensor has no value to read back, but it was sent
        broadcast_float(0.25, 2, torch.device("meta"))
    assert seen == [(torch.device("meta"), torch.float64, 0)]


# --- one process with P pairs per step is two ranks with P / 2 each; a DDP run resumes exactly ---------------

STEPS = 4


def equivalence_config(pairs_per_step: int):
    """4 steps, logs and validation every 2; the phase cannot change (a float-level difference in the
    validation cycle term must not be able to flip a phase decision between the runs compared)."""
    return tiny_config(steps=STEPS, pairs_per_step=pairs_per_step, val_every=2, checkpoint_every=STEPS,
                       log_every=2, cycle_patience=100)


@pytest.fixture(scope="module")
def ddp_jobs(tmp_path_factory, synth):
    """In one torchrun launch: 2 ranks x 1 pair per step, 2 ranks x 2 pairs per step (the no_sync path), and
    the latter stopped after step 3 (a checkpoint inside a log window) and resumed to the end."""
    root = tmp_path_factory.mktemp("ddp-jobs")
    for pps in (1, 2):
        save_config(equivalence_config(pps), root / f"pps{pps}.json")
    data = {"data": f"{synth}@0:4", "val": f"{synth}@4:6"}
    jobs = [
        {**data, "config": str(root / "pps1.json"), "out": str(root / "ddp_pps1"), "dump": str(root / "dump_pps1")},
        {**data, "config": str(root / "pps2.json"), "out": str(root / "ddp_pps2"), "dump": str(root / "dump_pps2")},
        {**data, "config": str(root / "pps2.json"), "out": str(root / "resumed"), "dump": str(root / "dump_part"),
         "until": 3},
        {**data, "config": str(root / "pps2.json"), "out": str(root / "resumed"), "dump": str(root / "dump_resumed"),
         "resume": True},
    ]
    (root / "jobs.json").write_text(json.dumps(jobs))
    torchrun("-m", "tests.ddp_jobs", str(root / "jobs.json"))
    return root


@pytest.fixture(scope="module")
def single_runs(tmp_path_factory, synth):
    """The same runs in this process (world size 1) with 2 and 4 pairs per step."""
    from ud2e.data.spec import open_dataset
    from ud2e.train.loop import train

    root = tmp_path_factory.mktemp("single")
    for pps in (2, 4):
        train(equivalence_config(pps), open_dataset(f"{synth}@0:4"), root / f"pps{pps}",
              val_dataset=open_dataset(f"{synth}@4:6"), device=torch.device("cpu"), progress=False)
    return root


def dumped(folder: Path, rank: int = 0) -> dict:
    return torch.load(folder / f"rank{rank}.pt", weights_only=True)


def logged(run_dir: Path) -> list[dict[str, str]]:
    """log.csv without its wall-clock column."""
    with (run_dir / "log.csv").open(newline="") as f:
        return [{k: v for k, v in row.items() if k != "time_s"} for row in csv.DictReader(f)]


def insensitive_parameters(config, data_spec: str, weights: dict[str, torch.Tensor]) -> set[str]:
    """The parameters the objective does not depend on at these weights: biases a normalization subtracts again.

    Their gradient is rounding noise (measured: at most 5e-7 of the largest, against 3e-3 and more for every
    other parameter), and Adam's normalized step turns that noise into updates of up to lr that differ from run
    to run whatever the pairs; the network's outputs do not see them.
    """
    from ud2e.core.objective import compute_objective
    from ud2e.data.spec import open_dataset
    from ud2e.nn.model import UD2ENet
    from ud2e.train.pair_stream import PairStream

    model = UD2ENet(config.model)
    model.load_state_dict(weights)
    src, tgt = PairStream(open_dataset(data_spec), config.geometry, network_prepare=UD2ENet.prepare)[0]
    compute_objective(model(src.inputs, tgt.inputs), src, tgt, config.losses, phase="cycle")["total"].backward()
    largest = {name: 0.0 if p.grad is None else float(p.grad.abs().max()) for name, p in model.named_parameters()}
    scale = max(largest.values())
    return {name for name, g in largest.items() if g < 1e-5 * scale}


def assert_same_training(ddp_run: Path, ddp_dump: Path, single_run: Path, config, data_spec: str) -> None:
    """Two runs that saw the same pairs: weights, logged terms and validation errors equal up to float rounding.

    Four gradients are summed in another order on 2 ranks (1 ulp), and Adam's normalized step lets an element
    with a tiny gradient move by an amount that depends on that rounding: after 4 steps such elements differed
    by up to 1.1e-5 (lr 1e-3) where the pairs were the same, and runs on different pairs by up to 7.7e-3. The
    weights the objective ignores are left out; the logged terms and validation errors show that they do not
    matter.
    """
    ddp, single = dumped(ddp_dump)["weights"], model_weights(single_run)
    assert ddp.keys() == single.keys()
    ignored = insensitive_parameters(config, data_spec, single)
    assert len(ignored) < len(single) // 4, sorted(ignored)
    atol = 0.05 * config.train.lr
    differ = {k: float((ddp[k].double() - single[k].double()).abs().max()) for k in single if k not in ignored
              and not torch.allclose(ddp[k], single[k], rtol=1e-4, atol=atol)}
    assert not differ, f"{len(differ)} tensors differ, the most {max(differ.values()):.3g}: {sorted(differ)[:3]}"
    a, b = logged(ddp_run), logged(single_run)
    assert [(r["step"], r["phase"]) for r in a] == [(r["step"], r["phase"]) for r in b]
    for ra, rb in zip(a, b):
        terms = [k for k in ra if k not in ("step", "phase")]
        np.testing.assert_allclose([float(ra[k]) for k in terms], [float(rb[k]) for k in terms], rtol=1e-5,
                                   atol=1e-9, err_msg=f"log row of step {ra['step']}")
    va, vb = ([json.loads(line) for line in (run / "validation.jsonl").read_text().splitlines()]
              for run in (ddp_run, single_run))
    assert [(r["step"], r["phase"]) for r in va] == [(r["step"], r["phase"]) for r in vb]
    for ra, rb in zip(va, vb):
        metrics = [k for k in ra if k not in ("step", "phase")]
        np.testing.assert_allclose([ra[k] for k in metrics], [rb[k] for k in metrics], rtol=1e-5, atol=1e-9,
                                   err_msg=f"validation at step {ra['step']}")


def test_two_ranks_one_pair_each_equal_one_process_two_pairs(ddp_jobs, single_runs, synth):
    assert_same_training(ddp_jobs / "ddp_pps1", ddp_jobs / "dump_pps1", single_runs / "pps2", equivalence_config(2),
                         f"{synth}@0:4")


def test_two_ranks_two_pairs_each_equal_one_process_four_pairs(ddp_jobs, single_runs, synth):
    """Gradient accumulation under no_sync on 2 ranks, against accumulation alone."""
    assert_same_training(ddp_jobs / "ddp_pps2", ddp_jobs / "dump_pps2", single_runs / "pps4", equivalence_config(4),
                         f"{synth}@0:4")


def test_ddp_replicas_with_accumulation_stay_identical(ddp_jobs):
    for job in ("dump_pps1", "dump_pps2", "dump_resumed"):
        assert_same_weights(dumped(ddp_jobs / job, 0)["weights"], dumped(ddp_jobs / job, 1)["weights"])


def test_ddp_resume_gives_the_uninterrupted_weights(ddp_jobs):
    part = dumped(ddp_jobs / "dump_part")
    assert part["summary"]["step"] == 3
    resumed = dumped(ddp_jobs / "dump_resumed")
    assert resumed["summary"]["step"] == STEPS
    straight = dumped(ddp_jobs / "dump_pps2")["weights"]
    assert_same_weights(resumed["weights"], straight)  # bit for bit
    assert_same_weights(model_weights(ddp_jobs / "resumed"), straight)
    assert any(not torch.equal(part["weights"][k], straight[k]) for k in straight)  # step 4 did train
    assert (ddp_jobs / "resumed" / "validation.jsonl").read_text() == (
        ddp_jobs / "ddp_pps2" / "validation.jsonl").read_text()


def test_ddp_resume_gives_the_uninterrupted_log(ddp_jobs):
    assert logged(ddp_jobs / "resumed") == logged(ddp_jobs / "ddp_pps2")
