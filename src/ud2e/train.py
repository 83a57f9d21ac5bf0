"""Unsupervised training of UD2E-Net: random pairs, two phases, exact resume, optional DDP.

Phase "cycle" minimizes Chamfer + cycle consistency (+ regularizers and bounded MMD); once the cycle term
stops improving on validation (or after `cycle_max_fraction` of the steps) phase "chamfer" drops it
(section 4.2). Checkpoints are written atomically and hold weights, optimizer, step, phase and the phase
tracker; the data stream is a pure function of (seed, rank, pair number), so `--resume` continues exactly.
Under `torchrun` the same code runs DistributedDataParallel (NCCL on GPUs, gloo on CPUs).
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from ud2e.checkpoint import load_checkpoint, save_checkpoint
from ud2e.config import RunConfig, save_config
from ud2e.data.pair_stream import PairStream, identity_collate, worker_init
from ud2e.nn.model import UD2ENet
from ud2e.objective import TERMS, compute_objective
from ud2e.validation import ValidationSet, validate

LOG_COLUMNS = ("step", "phase", "time_s", *TERMS, "total")


@dataclass
class PhaseTracker:
    """Decides when the cycle phase ends: no improvement of the validation cycle term for `patience` checks."""

    phase: str = "cycle"
    best: float = math.inf
    bad_checks: int = 0

    def update(self, step: int, cycle_value: float, config: RunConfig) -> None:
        train = config.train
        if self.phase != "cycle":
            return
        if cycle_value < self.best * 0.995:
            self.best, self.bad_checks = cycle_value, 0
        else:
            self.bad_checks += 1
        past_min = step >= train.cycle_min_steps
        if (past_min and self.bad_checks >= train.cycle_patience) or step >= train.cycle_max_fraction * train.steps:
            self.phase = "chamfer"

    def state(self) -> dict:
        return {"phase": self.phase, "best": self.best, "bad_checks": self.bad_checks}


def _distributed() -> tuple[int, int, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if torch.cuda.is_available() else "gloo")
    rank = dist.get_rank()
    if torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        return rank, world, torch.device("cuda", local)
    return rank, world, torch.device("cpu")


def _trim_log(path: Path, step: int) -> None:
    """After a resume, drop log rows past the checkpoint so the CSV never holds a step twice."""
    if not path.exists():
        return
    with path.open() as f:
        rows = [r for r in csv.DictReader(f) if int(r["step"]) <= step]
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=LOG_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(path)


def train(
    config: RunConfig,
    dataset,
    out_dir: str | Path,
    *,
    val_dataset=None,
    steps: int | None = None,
    resume: bool = False,
    device: torch.device | None = None,
    progress: bool = True,
) -> dict:
    """Train (or resume) a run in `out_dir`; returns the last logged terms and validation numbers.

    Args:
        config: the run's configuration (saved as `out_dir/config.json`).
        dataset: shapes to draw random pairs from (the validation split, if any, excluded by the caller).
        out_dir: run directory: `checkpoint.pt`, `config.json`, `log.csv`, `tb/`, `validation.jsonl`.
        val_dataset: shapes with ground truth for the validation metric (None: no validation metric).
        steps: overrides `config.train.steps`.
        resume: continue from `out_dir/checkpoint.pt` (its config wins over `config`).
    """
    out = Path(out_dir)
    rank, world, dist_device = _distributed()
    device = device or dist_device
    ckpt_path = out / "checkpoint.pt"
    state = None
    if resume:
        if not ckpt_path.exists():
            raise ValueError(f"--resume: no checkpoint at {ckpt_path}")
        state = load_checkpoint(ckpt_path)
        config = state["config"]
    if steps is not None:
        config = config.replace(train=type(config.train)(**{**config.train.__dict__, "steps": steps}))
    tc = config.train
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        save_config(config, out / "config.json")

    torch.manual_seed(tc.seed)
    model = UD2ENet(config.model).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=tc.lr)
    tracker = PhaseTracker()
    start = 0
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        start = int(state["step"])
        tracker = PhaseTracker(**state["tracker"])
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    stream = PairStream(
        dataset, config.geometry, seed=tc.seed, rank=rank, world_size=world, network_prepare=UD2ENet.prepare
    )
    pps = tc.pairs_per_step
    loader = DataLoader(
        stream,
        batch_size=None,
        sampler=range(start * pps, tc.steps * pps),
        num_workers=tc.workers,
        collate_fn=identity_collate,
        worker_init_fn=worker_init if tc.workers > 0 else None,
        prefetch_factor=4 if tc.workers > 0 else None,
    )
    val_set = ValidationSet.build(val_dataset, config, seed=tc.seed) if (val_dataset is not None and rank == 0) else None

    log_path = out / "log.csv"
    writer = tb = None
    if rank == 0:
        _trim_log(log_path, start)
        new_log = not log_path.exists()
        log_file = log_path.open("a", newline="")
        writer = csv.DictWriter(log_file, fieldnames=LOG_COLUMNS)
        if new_log:
            writer.writeheader()
        from torch.utils.tensorboard import SummaryWriter

        tb = SummaryWriter(str(out / "tb"), purge_step=start if start > 0 else None)

    bar = None
    if rank == 0 and progress:
        from tqdm import tqdm

        bar = tqdm(total=tc.steps, initial=start, desc="train", unit="step", dynamic_ncols=True)

    t0 = time.perf_counter()
    step = start
    last: dict = {}
    accum = {name: 0.0 for name in (*TERMS, "total")}
    n_accum = 0
    it = iter(loader)
    model.train()
    while step < tc.steps:
        optimizer.zero_grad(set_to_none=True)
        sums = {name: 0.0 for name in (*TERMS, "total")}
        for micro in range(pps):
            src, tgt = next(it)
            src, tgt = src.to(device), tgt.to(device)
            sync = micro == pps - 1 or world == 1
            ctx = net.no_sync() if (world > 1 and not sync) else _null()
            with ctx:
                output = net(src.inputs, tgt.inputs)
                terms = compute_objective(output, src, tgt, config.losses, phase=tracker.phase)
                (terms["total"] / pps).backward()
            for name in sums:
                sums[name] += float(terms[name].detach()) / pps
        optimizer.step()
        step += 1
        for name in accum:
            accum[name] += sums[name]
        n_accum += 1
        if rank == 0 and (step % tc.log_every == 0 or step == tc.steps):
            row = {name: accum[name] / n_accum for name in accum}
            writer.writerow({"step": step, "phase": tracker.phase, "time_s": round(time.perf_counter() - t0, 3), **row})
            log_file.flush()
            for name, value in row.items():
                tb.add_scalar(f"loss/{name}", value, step)
            last = row
            accum = {name: 0.0 for name in accum}
            n_accum = 0
            if bar is not None:
                bar.set_postfix({k: f"{row[k]:.2e}" for k in ("chamfer", "cycle", "arap", "mmd")}, refresh=False)
        if bar is not None:
            bar.update(1)
        if step % tc.val_every == 0 or step == tc.steps:
            cycle_value = last.get("cycle", math.inf)
            if val_set is not None:
                metrics = validate(model, val_set)
                cycle_value = metrics["cycle"]
                tb.add_scalars("val", metrics, step)
                with (out / "validation.jsonl").open("a") as f:
                    f.write(json.dumps({"step": step, "phase": tracker.phase, **metrics}) + "\n")
                last = {**last, **{f"val_{k}": v for k, v in metrics.items()}}
                model.train()
            cycle_value = _broadcast_float(cycle_value, world)
            tracker.update(step, cycle_value, config)
        if rank == 0 and (step % tc.checkpoint_every == 0 or step == tc.steps):
            save_checkpoint(ckpt_path, model, optimizer, step, tracker.state(), config)
    if bar is not None:
        bar.close()
    if rank == 0:
        log_file.close()
        tb.close()
    if world > 1:
        dist.barrier()
    return {"step": step, "phase": tracker.phase, "seconds": time.perf_counter() - t0, **last}


class _null:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _broadcast_float(value: float, world: int) -> float:
    if world <= 1:
        return value
    t = torch.tensor([value if math.isfinite(value) else 1e30], dtype=torch.float64)
    dist.broadcast(t, src=0)
    return float(t.item())
