"""What the ranks of a distributed training run share (`torch.distributed`; one process: no collective).

Shapes: none (scalars and dicts of scalars, sent as float64 tensors on the rank's device: NCCL only moves CUDA
tensors).
"""

from __future__ import annotations

import math
import os

import torch
import torch.distributed as dist


def setup_distributed(device: torch.device | None) -> tuple[int, int, torch.device, bool]:
    """(rank, world size, device of this rank, whether we created the process group)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if device is None:
        device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if world <= 1:
        return 0, 1, device, False
    created = not dist.is_initialized()
    if device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    if created:
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return dist.get_rank(), dist.get_world_size(), device, created


def broadcast_float(value: float, world: int, device: torch.device) -> float:
    """Rank 0's value on every rank (the tensor lives on `device`: NCCL only moves CUDA tensors)."""
    if world <= 1:
        return value
    t = torch.tensor([value if math.isfinite(value) else math.inf], dtype=torch.float64, device=device)
    dist.broadcast(t, src=0)
    return float(t.item())


def mean_over_ranks(row: dict[str, float], world: int, device: torch.device) -> dict[str, float]:
    """Every value averaged over the ranks (every rank passes the same names, in the same order)."""
    if world <= 1:
        return row
    t = torch.tensor(list(row.values()), dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return {name: float(v) / world for name, v in zip(row, t.tolist())}


def gather_over_ranks(values: dict[str, float], world: int, device: torch.device) -> list[dict[str, float]]:
    """Every rank's values, rank by rank (e.g. the partly filled log windows each must resume with; every rank
    passes the same names, in the same order)."""
    if world <= 1:
        return [dict(values)]
    mine = torch.tensor(list(values.values()), dtype=torch.float64, device=device)
    gathered = [torch.empty_like(mine) for _ in range(world)]
    dist.all_gather(gathered, mine)
    return [{name: float(v) for name, v in zip(values, t.tolist())} for t in gathered]
