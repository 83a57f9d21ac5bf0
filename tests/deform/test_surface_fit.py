"""Tests of ud2e.deform.surface_fit (the deformation pulled onto a target surface it floats off, onto the part
the map names even where another part passes closer, and not moved where it already lies on the surface) and
of `ud2e.mesh.surface_points.nearest_vertices_near` against a brute-force reference."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ud2e.deform.surface_fit import fit_to_surface
from ud2e.mesh.map_orientation import target_normals
from tests.deform.test_fit import graph, identity
from tests.mesh.test_zoomout import bumpy_body


def test_a_deformation_off_the_surface_is_pulled_onto_it():
    """The target a copy of the source turned by 4 degrees and moved by 3% of its size, the map the identity:
    four rounds bring the source onto the target's surface (the gap along the normals down 5x) and every
    vertex closer to its own counterpart; eight come closer still."""
    verts, faces, _ = bumpy_body(3)
    nodes, anchors, edges = graph(verts)
    size = np.ptp(verts, axis=0).max()
    rotation = Rotation.from_euler("z", 4, degrees=True).as_matrix()
    target = verts @ rotation.T + 0.03 * size * np.array([0.6, 0.0, 0.8])
    normals = target_normals(target, faces)
    near = np.arange(len(verts))
    fit = fit_to_surface(verts, nodes, anchors, edges, identity(len(nodes)), target, faces, normals, near,
                         rounds=4)

    def gap(points):
        return float(np.abs(np.einsum("ij,ij->i", points - target, normals)).mean())

    assert gap(verts) > 0.01 * size
    assert gap(fit.deformed) < 0.2 * gap(verts)
    assert np.linalg.norm(fit.deformed - target, axis=1).mean() < 0.9 * np.linalg.norm(verts - target, axis=1).mean()
    assert fit.residual_before > 2 * fit.residual_after
    more = fit_to_surface(verts, nodes, anchors, edges, identity(len(nodes)), target, faces, normals, near,
                          rounds=8)
    assert gap(more.deformed) < gap(fit.deformed)


def sheet(offset: float, n: int = 15) -> tuple[np.ndarray, np.ndarray]:
    """An n x n grid on the plane z = offset, spanning [0, 1]^2, triangulated."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    verts = np.stack([u.ravel(), v.ravel(), np.full(n * n, offset)], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return verts, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def test_the_goals_stay_on_the_part_the_map_names():
    """The target two parallel sheets, z = 0 and z = 0.1 (two feet side by side); the source a copy of the
    lower one at z = 0.07, nearer the upper sheet, mapped onto the lower one: it lands on the lower sheet
    (z near 0; the nearest surface would have put it at 0.1)."""
    lower, faces = sheet(0.0)
    upper, _ = sheet(0.1)
    target = np.concatenate([lower, upper])
    target_faces = np.concatenate([faces, faces + len(lower)])
    source = lower + [0.0, 0.0, 0.07]
    nodes, anchors, edges = graph(source, num_nodes=30)
    normals = np.tile([0.0, 0.0, 1.0], (len(target), 1))
    fit = fit_to_surface(source, nodes, anchors, edges, identity(len(nodes)), target, target_faces, normals,
                         np.arange(len(source)), rounds=3)
    assert np.abs(fit.deformed[:, 2]).max() < 0.01


def test_a_decimation_onto_its_own_surface_asks_for_no_motion():
    """Vertices standing off the surface by known offsets (a QEM decimation's kept vertices), the deformation
    the identity onto the surface they stand for: with the offsets every goal is the vertex itself and the fit
    does not move it; without, the goals lie on the surface, as far away as the offsets."""
    verts, faces, _ = bumpy_body(3)
    nodes, anchors, edges = graph(verts)
    rng = np.random.default_rng(0)
    offsets = 0.002 * rng.normal(size=verts.shape)
    off = verts + offsets
    normals = target_normals(verts, faces)
    kept = fit_to_surface(off, nodes, anchors, edges, identity(len(nodes)), verts, faces, normals,
                          np.arange(len(verts)), offsets=offsets)
    assert kept.residual_before < 1e-6 and np.abs(kept.deformed - off).max() < 1e-4
    pulled = fit_to_surface(off, nodes, anchors, edges, identity(len(nodes)), verts, faces, normals,
                            np.arange(len(verts)))
    assert pulled.residual_before > 0.5 * np.linalg.norm(offsets, axis=1).mean()


def test_bad_arguments_are_refused():
    verts, faces, _ = bumpy_body(3)
    nodes, anchors, edges = graph(verts)
    near, normals = np.arange(len(verts)), target_normals(verts, faces)
    with pytest.raises(ValueError, match="rounds"):
        fit_to_surface(verts, nodes, anchors, edges, identity(len(nodes)), verts, faces, normals, near, rounds=0)
    with pytest.raises((ValueError, TypeError), match="near"):
        fit_to_surface(verts, nodes, anchors, edges, identity(len(nodes)), verts, faces, normals, near[:10])
    with pytest.raises((ValueError, TypeError), match="normals"):
        fit_to_surface(verts, nodes, anchors, edges, identity(len(nodes)), verts, faces, normals[:10], near)


def test_nearest_vertices_near_equal_a_brute_force_search_within_the_rings():
    """Naive reference: breadth-first search of the mesh's edges to `rings` hops, then the nearest of those."""
    from ud2e.mesh.surface_points import nearest_vertices_near

    verts, faces, _ = bumpy_body(3)
    rng = np.random.default_rng(1)
    points = verts[rng.choice(len(verts), 40)] + rng.normal(scale=0.2, size=(40, 3))
    near = rng.choice(len(verts), 40)
    neighbours = [set() for _ in verts]
    for a, b, c in faces:
        for u, v in ((a, b), (b, c), (c, a)):
            neighbours[u].add(v)
            neighbours[v].add(u)
    for rings in (1, 2):
        got = nearest_vertices_near(points, near, verts, faces, rings=rings)
        for point, start, vertex in zip(points, near, got):
            reached = {int(start)}
            for _ in range(rings):
                reached |= {n for r in reached for n in neighbours[r]}
            reached = sorted(reached)
            assert vertex == reached[int(np.argmin(((verts[reached] - point) ** 2).sum(axis=1)))]
