"""ud2e.losses.oriented_chamfer: against a naive double loop, by hand on two facing sheets, and by a few
optimizer steps: a front view pulls the front of a deformable slab onto itself, not the slab's nearer back."""

import numpy as np
import pytest
import torch

from ud2e.losses.chamfer import chamfer_distance
from ud2e.losses.oriented_chamfer import CANDIDATES, oriented_chamfer_distance, oriented_nearest_indices


def _naive(x, xn, y, yn, min_cosine, candidates=CANDIDATES):
    """Each x point's candidates nearest y points by a full sort; the first that agrees, else the nearest."""
    total = 0.0
    for p, n in zip(x, xn):
        squared = ((y - p) ** 2).sum(axis=1)
        near = np.argsort(squared)[:candidates]
        agree = [q for q in near if float(n @ yn[q]) > min_cosine]
        total += squared[agree[0] if agree else near[0]]
    return total / len(x)


def _unit(v):
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_matches_a_naive_double_loop():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(40, 3)), rng.normal(size=(55, 3))
    xn, yn = _unit(rng.normal(size=(40, 3))), _unit(rng.normal(size=(55, 3)))
    yn[:, 0] = -np.abs(yn[:, 0])  # some x points find no partner at a high threshold: the fallback
    for cosine in (-1.0, 0.0, 0.3, 0.9):
        got = oriented_chamfer_distance(*(torch.as_tensor(a) for a in (x, xn, y, yn)), min_cosine=cosine)
        assert float(got) == pytest.approx(_naive(x, xn, y, yn, cosine), rel=1e-10)
    every = oriented_nearest_indices(*(torch.as_tensor(a) for a in (x, xn, y, yn)), min_cosine=0.9, candidates=55)
    assert every.tolist() == [min((q for q in range(55) if xn[i] @ yn[q] > 0.9), default=int(np.argmin(((y - x[i]) ** 2).sum(axis=1))),
                                  key=lambda q: ((y[q] - x[i]) ** 2).sum()) for i in range(40)]


def test_without_a_constraint_it_is_the_one_sided_chamfer():
    rng = np.random.default_rng(1)
    x, y = torch.as_tensor(rng.normal(size=(30, 3))), torch.as_tensor(rng.normal(size=(20, 3)))
    normals = torch.as_tensor(_unit(rng.normal(size=(30, 3)))), torch.as_tensor(_unit(rng.normal(size=(20, 3))))
    got = oriented_chamfer_distance(x, normals[0], y, normals[1], min_cosine=-1.0)
    assert float(got) == pytest.approx(float(chamfer_distance(x, y, one_sided=True)))


def test_a_point_pulls_the_sheet_that_faces_its_way_not_the_nearer_one():
    """x: a point at z = 0 facing +Z. y: a sheet facing -Z at z = 0.1 (nearer) and one facing +Z at z = -0.3."""
    x, xn = torch.tensor([[0.0, 0.0, 0.0]]), torch.tensor([[0.0, 0.0, 1.0]])
    y = torch.tensor([[0.0, 0.0, 0.1], [0.0, 0.0, -0.3]])
    yn = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    assert oriented_nearest_indices(x, xn, y, yn).tolist() == [1]
    assert float(oriented_chamfer_distance(x, xn, y, yn)) == pytest.approx(0.09)
    assert float(chamfer_distance(x, y, one_sided=True)) == pytest.approx(0.01)


def _fit_slab(term):
    """A thin slab placed 3 cm in front of a view of a front (z = 0, facing +Z): its back (facing -Z) at z = 0.03,
    its front (facing +Z) at 0.05, every point free to move; 60 Adam steps on `term` alone."""
    grid = np.stack(np.meshgrid(np.linspace(-0.1, 0.1, 6), np.linspace(-0.1, 0.1, 6)), axis=-1).reshape(-1, 2)
    view = torch.as_tensor(np.c_[grid, np.zeros(len(grid))])
    view_normals = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64).repeat(len(grid), 1)
    base = torch.as_tensor(np.r_[np.c_[grid, np.full(len(grid), 0.05)], np.c_[grid, np.full(len(grid), 0.03)]])
    normals = torch.as_tensor(np.r_[np.tile([0.0, 0.0, 1.0], (len(grid), 1)), np.tile([0.0, 0.0, -1.0], (len(grid), 1))])
    shift = torch.zeros_like(base, requires_grad=True)
    optimizer = torch.optim.Adam([shift], lr=0.005)
    for _ in range(60):
        optimizer.zero_grad()
        term(view, view_normals, base + shift, normals).backward()
        optimizer.step()
    moved = (base + shift).detach().numpy()
    return moved[:len(grid), 2], moved[len(grid):, 2]


def test_a_few_steps_pull_the_front_of_a_slab_onto_a_front_view_and_leave_its_back():
    front, back = _fit_slab(oriented_chamfer_distance)
    assert np.abs(front).max() < 0.005  # the front is on the view
    np.testing.assert_allclose(back, 0.03)  # the back was never pulled
    front, back = _fit_slab(lambda x, xn, y, yn: chamfer_distance(x, y, one_sided=True))
    assert np.abs(back).max() < 0.005 and np.allclose(front, 0.05)  # the plain term pulls the nearer back instead
