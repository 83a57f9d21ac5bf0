"""DistributedDataParallel on CPUs: two gloo ranks under torchrun end with identical replicas."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.synthetic_pairs import assert_same_weights, model_weights, tiny_config
from ud2e.config import save_config
from ud2e.train import _broadcast_float

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory):
    from ud2e.data.synth_store import generate_dataset

    root = tmp_path_factory.mktemp("ddp")
    generate_dataset(root / "synth", 6, resolution="small", workers=1, progress=False)
    config = tiny_config(steps=6, val_every=2, checkpoint_every=4, log_every=1, cycle_patience=1)
    save_config(config, root / "tiny.json")
    (root / "dump").mkdir()
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "tests.synthetic_pairs",
        str(root / "tiny.json"), f"{root / 'synth'}@0:4", f"{root / 'synth'}@4:6",
        str(root / "run"), str(root / "dump"),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-3000:]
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
    assert _broadcast_float(0.25, 1, torch.device("meta")) == 0.25 and not seen  # one process: no collective
    with pytest.raises(RuntimeError, match="meta"):  # a meta tensor has no value to read back, but it was sent
        _broadcast_float(0.25, 2, torch.device("meta"))
    assert seen == [(torch.device("meta"), torch.float64, 0)]
