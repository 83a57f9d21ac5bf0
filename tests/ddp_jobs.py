"""Several DistributedDataParallel training runs in one torchrun launch (imported as `tests.ddp_jobs`).

Started by tests/test_distributed.py from the repository root as

    python -m torch.distributed.run --standalone --nproc_per_node 2 -m tests.ddp_jobs JOBS.json

JOBS.json is a list of runs, done in order in one gloo process group (one launch costs far more than a tiny
run): each job has "config" (a RunConfig file), "data" and "val" (dataset specs), "out" (the run directory),
"dump" (a folder) and optionally "until" and "resume" (as `ud2e.train.loop.train` takes them). Every rank saves
`dump/rank<RANK>.pt` with its final weights and the run's summary.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch
import torch.distributed as dist


def run_jobs(jobs_path: str) -> None:
    from ud2e.config import load_config
    from ud2e.data.spec import open_dataset
    from ud2e.train.loop import train

    torch.set_num_threads(1)
    dist.init_process_group(backend="gloo")  # train() joins a group it finds and leaves it open
    try:
        for job in json.loads(Path(jobs_path).read_text()):
            weights: dict[str, torch.Tensor] = {}
            summary = train(
                load_config(job["config"]), open_dataset(job["data"]), job["out"],
                val_dataset=open_dataset(job["val"]), until=job.get("until"), resume=job.get("resume", False),
                device=torch.device("cpu"), progress=False,
                on_finish=lambda model: weights.update({k: v.clone() for k, v in model.state_dict().items()}),
            )
            dump = Path(job["dump"])
            dump.mkdir(parents=True, exist_ok=True)
            torch.save({"weights": weights, "summary": summary}, dump / f"rank{dist.get_rank()}.pt")
            dist.barrier()  # the next job may resume this one: its checkpoint is complete on every rank's disk
    finally:
        dist.destroy_process_group()


if __name__ == "__main__":
    run_jobs(*sys.argv[1:])
