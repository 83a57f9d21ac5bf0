"""Tests for ud2e.losses.functional_map: the soft map, the induced functional map and its three terms."""

import inspect

import numpy as np
import pytest
import torch
from jaxtyping import TypeCheckError
from scipy.spatial import cKDTree

from ud2e.core.prepare import spectral_samples
from ud2e.data.posed import one_person_poses
from ud2e.losses.chamfer import chamfer_distance
from ud2e.losses.functional_map import (
    bijectivity_loss,
    commutativity_loss,
    induced_functional_map,
    orthogonality_loss,
    soft_map,
)
from ud2e.mesh.spectral import laplace_beltrami_basis


def test_soft_map_by_hand():
    x = torch.tensor([[0.0, 0.0, 0.0]])
    y = torch.tensor([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    p = soft_map(x, y, tau=1.0)
    e1, e4 = np.exp(-1.0), np.exp(-4.0)
    np.testing.assert_allclose(p.numpy(), [[e1 / (e1 + e4), e4 / (e1 + e4)]], rtol=1e-6)
    with pytest.raises(ValueError, match="tau must be a positive finite number"):
        soft_map(x, y, tau=0.0)


def naive_commutativity(c, ls, lt):
    scale = max(ls.max(), lt.max())
    k = c.shape[0]
    return sum((c[i, j] * lt[j] / scale - ls[i] / scale * c[i, j]) ** 2 for i in range(k) for j in range(k)) / k**2


def test_terms_by_hand_and_naive_reference():
    gen = torch.Generator().manual_seed(0)
    c = torch.randn(4, 4, generator=gen, dtype=torch.float64)
    ls, lt = torch.tensor([0.0, 1.0, 2.0, 5.0], dtype=torch.float64), torch.tensor([0.0, 1.5, 2.0, 4.0], dtype=torch.float64)
    assert commutativity_loss(c, ls, lt).item() == pytest.approx(naive_commutativity(c, ls, lt).item(), rel=1e-12)
    q, _ = torch.linalg.qr(c)
    assert orthogonality_loss(q).item() < 1e-24  # orthogonal: area-preserving
    assert orthogonality_loss(2 * torch.eye(4, dtype=torch.float64)).item() == pytest.approx(9 * 4 / 16)
    assert bijectivity_loss(c, torch.linalg.inv(c)).item() < 1e-20
    assert bijectivity_loss(c, c).item() > 0.1
    diagonal = torch.diag(torch.tensor([1.0, -1.0, 1.0, 1.0], dtype=torch.float64))
    assert commutativity_loss(diagonal, ls, ls).item() == 0.0  # sign flips commute with the Laplacian


def test_bad_shapes():
    with pytest.raises(TypeCheckError):  # the annotation, checked under the test-suite hook
        orthogonality_loss(torch.zeros(2, 3))
    # The bodies' own checks, for callers without the hook:
    with pytest.raises(ValueError, match="square"):
        inspect.unwrap(orthogonality_loss)(torch.zeros(2, 3))
    with pytest.raises(ValueError, match="eigenvalues must be"):
        inspect.unwrap(commutativity_loss)(torch.zeros(2, 2), torch.zeros(3), torch.zeros(2))
    with pytest.raises(ValueError, match="one shape"):
        inspect.unwrap(bijectivity_loss)(torch.zeros(2, 2), torch.zeros(3, 3))
    with pytest.raises(ValueError, match="must match"):
        inspect.unwrap(induced_functional_map)(torch.zeros(5, 3), torch.zeros(4, 3), torch.zeros(2, 6),
                                               torch.zeros(4, 2), 1.0)


@pytest.fixture(scope="module")
def two_poses():
    """Two poses of one body (one topology: vertex k is the same body point), with bases and samples."""
    a, b = one_person_poses(2, mode="gait", seed=1, decimate_to=500, amplitude=1.0)
    out = []
    for shape in (a, b):
        verts = (shape.verts - shape.verts.mean(0)).astype(np.float64)
        basis = laplace_beltrami_basis(verts, shape.faces, 30)
        out.append((verts, spectral_samples(verts, shape.faces, basis, 300)))
    return out


def test_the_true_map_scores_far_better_than_a_surface_fit_that_slides(two_poses):
    (va, sa), (vb, sb) = two_poses
    y = torch.tensor(vb, dtype=torch.float32)[sb.index]
    tau = sb.spacing2
    truth = torch.tensor(vb, dtype=torch.float32)[sa.index]
    # Each source sample sent to the target vertex nearest to its own rest position: on the surface, wrong.
    nearest = torch.tensor(vb[cKDTree(vb).query(va[sa.index])[1]], dtype=torch.float32)
    comm = [commutativity_loss(induced_functional_map(d, y, sa.pinv, sb.evecs, tau), sa.evals, sb.evals).item()
            for d in (truth, nearest)]
    orth = [orthogonality_loss(induced_functional_map(d, y, sa.pinv, sb.evecs, 0.25 * tau)).item()
            for d in (truth, nearest)]
    assert comm[1] > 5 * comm[0] and orth[1] > 2 * orth[0]


def test_steps_on_chamfer_plus_commutativity_move_a_slid_map_towards_the_truth(two_poses):
    # Chamfer keeps the points on the target surface (it is 0 there and does not move them); the
    # commutativity term slides them back towards the isometric map.
    (va, sa), (vb, sb) = two_poses
    target = torch.tensor(vb, dtype=torch.float32)
    y, truth = target[sb.index], target[sa.index]
    slid = target[cKDTree(va).query(va[sa.index] + np.array([0.0, 0.10, 0.0]))[1]]  # 10 cm up the body

    def descend(weight):
        d = slid.clone().requires_grad_()
        optimizer = torch.optim.Adam([d], lr=2e-3)
        for _ in range(150):
            c = induced_functional_map(d, y, sa.pinv, sb.evecs, sb.spacing2)
            loss = chamfer_distance(d, target, one_sided=True) + weight * commutativity_loss(c, sa.evals, sb.evals)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        return float((d.detach() - truth).norm(dim=1).mean())

    before = float((slid - truth).norm(dim=1).mean())
    assert descend(0.0) == pytest.approx(before, abs=1e-3)
    assert descend(10.0) < 0.85 * before  # measured 9.6 -> 7.3 cm
