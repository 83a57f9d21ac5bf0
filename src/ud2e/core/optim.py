"""Adam for the test-time loops (ud2e.match.refine, ud2e.core.adapt), without importing torch.optim."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["PlainAdam"]


class PlainAdam:
    """Adam (Kingma & Ba) on a few tensors, updated in place from their `.grad`.

    Written out rather than `torch.optim.Adam` because the first construction of a torch optimizer imports
    torch._dynamo, about 3 s of every `ud2e match` run on this CPU; the update rule is the same.
    """

    def __init__(self, params: list[Tensor], lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.params, self.lr, self.betas, self.eps, self.t = params, lr, betas, eps, 0
        self.m = [torch.zeros_like(p) for p in params]
        self.v = [torch.zeros_like(p) for p in params]

    @torch.no_grad()
    def step(self) -> None:
        self.t += 1
        b1, b2 = self.betas
        for p, m, v in zip(self.params, self.m, self.v):
            if p.grad is None:
                continue
            m.mul_(b1).add_(p.grad, alpha=1 - b1)
            v.mul_(b2).addcmul_(p.grad, p.grad, value=1 - b2)
            denom = (v / (1 - b2**self.t)).sqrt_().add_(self.eps)
            p.addcdiv_(m, denom, value=-self.lr / (1 - b1**self.t))

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None
