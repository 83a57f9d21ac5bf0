"""PlainAdam against torch.optim.Adam."""

import torch

from ud2e.core.optim import PlainAdam


def test_adam_matches_torch_adam():
    torch.manual_seed(0)
    x0 = torch.randn(5, 3, dtype=torch.float64)
    ours, theirs = x0.clone().requires_grad_(True), x0.clone().requires_grad_(True)
    mine, reference = PlainAdam([ours], lr=0.05), torch.optim.Adam([theirs], lr=0.05)
    for _ in range(20):
        for x, opt in ((ours, mine), (theirs, reference)):
            opt.zero_grad()
            ((x**3).sum() + (x * x0).square().sum()).backward()
            opt.step()
    assert torch.allclose(ours, theirs, atol=1e-12)
