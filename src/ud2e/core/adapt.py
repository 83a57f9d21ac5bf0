"""Test-time adaptation: fine-tune a copy of the network on the one pair being matched (beyond the paper).

The trained network's prediction is the starting point. A copy of it is then trained, by Adam, on this pair
alone with the objective it was trained with (`ud2e.core.objective`: Chamfer + cycle consistency, edge, Laplacian,
ARAP and MMD, both directions at once). Unlike `ud2e.match.refine.refine_node_transforms`, which moves every node
transform freely, the deformation stays an output of the network, so its learned structure and the cycle term
between the two directions keep regularizing it. The given model is never modified; the best iterate seen
(by the objective; step 0 is the network as trained) is returned, so the objective never rises.

Shapes: two prepared single-mesh batches (`ud2e.core.prepare.PreparedBatch`), source and target.
"""

from __future__ import annotations

import copy
import math
import sys
from typing import NamedTuple

import torch
from tqdm import tqdm

from ud2e.config import LossWeights
from ud2e.core.objective import compute_objective
from ud2e.core.optim import PlainAdam
from ud2e.core.prepare import PreparedBatch
from ud2e.nn.model import UD2ENet

__all__ = ["AdaptResult", "adapt_network"]


class AdaptResult(NamedTuple):
    """Outcome of `adapt_network`.

    Attributes:
        model: the adapted copy of the network at its best iterate (eval mode, no gradients needed).
        objective_before, objective_after: the weighted objective at step 0 and at the best iterate.
        chamfer_before, chamfer_after: its Chamfer term (mean of both directions) at the same two points.
        history: the objective at every evaluated iterate (steps + 1 values, the first is the initial one).
    """

    model: UD2ENet
    objective_before: float
    objective_after: float
    chamfer_before: float
    chamfer_after: float
    history: tuple[float, ...]


def adapt_network(
    model: UD2ENet,
    src: PreparedBatch,
    tgt: PreparedBatch,
    weights: LossWeights,
    *,
    steps: int,
    lr: float = 1e-3,
    progress: bool = False,
) -> AdaptResult:
    """Fine-tune a copy of `model` on one source/target pair with the training objective.

    Args:
        model: the trained network (left untouched).
        src, tgt: the pair, prepared on the model's device (one mesh each).
        weights: the objective's weights (those the checkpoint was trained with); the cycle term is used
            when its weight is positive.
        steps: Adam steps (0 returns a copy of the network as it is).
        lr: Adam learning rate on the weights.
        progress: show a tqdm bar on stderr (the objective as its postfix).

    Returns:
        AdaptResult with the best copy and the objective and Chamfer before and after.

    Raises:
        ValueError: a negative or non-integer step count, a bad learning rate, or batches of several meshes.
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f"adapt steps must be an int >= 0, got {steps!r}")
    if not (math.isfinite(lr) and lr > 0):
        raise ValueError(f"adapt learning rate must be a positive finite number, got {lr!r}")
    for name, batch in (("source", src), ("target", tgt)):
        if batch.num_graphs != 1:
            raise ValueError(f"adapt_network takes one {name} mesh, got a batch of {batch.num_graphs}")
    phase = "cycle" if weights.cycle > 0 else "chamfer"
    adapted = copy.deepcopy(model).eval()
    params = [p for p in adapted.parameters() if p.requires_grad]
    optimizer = PlainAdam(params, lr=lr)
    history: list[float] = []
    start = (math.nan, math.nan)
    best = (math.inf, math.nan, copy.deepcopy(adapted.state_dict()))
    bar = tqdm(total=steps, desc="adapt", unit="step", leave=False, disable=not progress, file=sys.stderr)
    with torch.enable_grad(), bar:
        for step in range(steps + 1):
            optimizer.zero_grad()
            terms = compute_objective(adapted(src.inputs, tgt.inputs), src, tgt, weights, phase=phase)
            value, chamfer = float(terms["total"].detach()), float(terms["chamfer"].detach())
            history.append(value)
            if step == 0:
                start = (value, chamfer)
            if value < best[0]:
                best = (value, chamfer, copy.deepcopy(adapted.state_dict()))
            if step == steps:
                break
            terms["total"].backward()
            optimizer.step()
            bar.update()
            bar.set_postfix(objective=f"{value:.4g}", best=f"{best[0]:.4g}", refresh=False)
    adapted.load_state_dict(best[2])
    for p in params:
        p.requires_grad_(False)
    return AdaptResult(adapted, start[0], best[0], start[1], best[1], tuple(history))
