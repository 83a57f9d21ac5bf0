"""The edge and Laplacian terms at the scale they live at: a body in metres, the paper's weights.

In m^2 forms the paper's 0.005 weights gave gradients about 10^4 times weaker than Chamfer's; the regularizers
were effectively off and the network fitted the surface while sliding along it. In 3D-CODED's forms (edge-length
ratio, Laplacian-norm difference, both L1) the same weights give gradients of Chamfer's order.
"""

import numpy as np
import pytest
import torch

from ud2e.config import LossWeights
from ud2e.data.posed import one_person_poses
from ud2e.losses.chamfer import chamfer_distance
from ud2e.losses.edge import edge_length_loss
from ud2e.losses.laplacian import laplacian_loss
from ud2e.mesh.graph import mesh_edge_index

WEIGHTS = LossWeights()


@pytest.fixture(scope="module")
def body():
    shape = one_person_poses(1, decimate_to=2757)[0]
    verts = torch.tensor(np.asarray(shape.decimated.verts), dtype=torch.float32)
    verts = verts - verts.mean(0)
    return verts, mesh_edge_index(torch.as_tensor(shape.decimated.faces), len(verts))


def mean_gradient(loss_fn, deformed):
    deformed = deformed.clone().requires_grad_()
    (grad,) = torch.autograd.grad(loss_fn(deformed), deformed)
    return float(grad.norm(dim=1).mean())


def test_edge_gradient_is_of_chamfers_order_on_a_stretched_body(body):
    verts, edges = body
    stretched = verts * torch.tensor([1.0, 1.1, 1.0])  # 10% taller: a fit that slides along the body
    edge = mean_gradient(lambda d: WEIGHTS.edge * edge_length_loss(d, verts, edges), stretched)
    chamfer = mean_gradient(lambda d: WEIGHTS.chamfer * chamfer_distance(d, verts), stretched)
    assert edge > 0.5 * chamfer  # measured 2.1x; the squared m^2 form gave 1.3e-4x


def test_laplacian_gradient_is_not_negligible_next_to_chamfers(body):
    verts, edges = body
    noisy = verts + 0.005 * torch.randn(verts.shape, generator=torch.Generator().manual_seed(0))  # 5 mm crumpling
    lap = mean_gradient(lambda d: WEIGHTS.laplacian * laplacian_loss(d, verts, edges), noisy)
    chamfer = mean_gradient(lambda d: WEIGHTS.chamfer * chamfer_distance(d, verts), noisy)
    assert lap > 0.05 * chamfer  # measured 0.22x; the squared form gave 0.004x


@pytest.mark.parametrize("term", ["edge", "laplacian"])
def test_steps_on_the_term_alone_restore_the_body(body, term):
    verts, edges = body
    loss_fn = edge_length_loss if term == "edge" else laplacian_loss
    gen = torch.Generator().manual_seed(1)
    start = verts + 0.005 * torch.randn(verts.shape, generator=gen)  # 5 mm crumpling
    deformed = start.clone().requires_grad_()
    optimizer = torch.optim.Adam([deformed], lr=5e-4)  # 0.5 mm steps
    before = float(loss_fn(start, verts, edges))
    for _ in range(60):
        optimizer.zero_grad()
        loss_fn(deformed, verts, edges).backward()
        optimizer.step()
    assert float(loss_fn(deformed.detach(), verts, edges)) < 0.5 * before
