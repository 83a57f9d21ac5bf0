"""Geodesic distances: flat grid (geodesic = Euclidean), sphere (great circle), pair look-ups, sqrt(area)."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import trimesh

from ud2e.mesh.geodesic import (
    GeodesicSolver,
    edge_graph,
    heat_available,
    mesh_area,
    normalized_pair_distances,
    require_potpourri3d,
)

needs_heat = pytest.mark.skipif(not heat_available(), reason="potpourri3d (ud2e[geodesic]) not installed")


def grid(n: int = 31, size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A flat n x n vertex grid over [0, size]^2, each square split along one diagonal."""
    x, y = np.meshgrid(np.linspace(0, size, n), np.linspace(0, size, n), indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return verts, faces


def sphere() -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_area_of_grid_and_sphere():
    verts, faces = grid(11, size=2.0)
    assert mesh_area(verts, faces) == pytest.approx(4.0)
    verts, faces = sphere()
    assert mesh_area(verts, faces) == pytest.approx(4 * np.pi, rel=0.01)  # inscribed polyhedron, slightly less


def test_edge_graph_holds_each_edge_once_with_its_length():
    verts, faces = grid(3)
    graph = edge_graph(verts, faces)
    assert graph.nnz == 16  # 3x3 grid: 6 + 6 axis edges and 4 diagonals
    rows, cols = graph.nonzero()
    assert np.all(rows < cols)
    np.testing.assert_allclose(graph.data, np.linalg.norm(verts[rows] - verts[cols], axis=1))


def test_dijkstra_on_flat_grid_bounds_and_exact_axes():
    verts, faces = grid()
    centre = 15 * 31 + 15
    d = GeodesicSolver(verts, faces, "dijkstra").distances_from(np.array([centre]))[0]
    e = np.linalg.norm(verts - verts[centre], axis=1)
    assert np.all(d >= e - 1e-12)  # a path on the plane is never shorter than the straight line
    assert np.all(d <= np.sqrt(2) * e + 1e-12)  # axis steps cover any direction within sqrt(2)
    on_axis = (verts[:, 0] == verts[centre, 0]) | (verts[:, 1] == verts[centre, 1])
    np.testing.assert_allclose(d[on_axis], e[on_axis], atol=1e-12)


@needs_heat
def test_heat_on_flat_grid_is_euclidean_within_its_error():
    verts, faces = grid()
    solver = GeodesicSolver(verts, faces, "heat")
    for source in (15 * 31 + 15, 0):
        d = solver.distances_from(np.array([source]))[0]
        e = np.linalg.norm(verts - verts[source], axis=1)
        assert np.abs(d - e).max() < 0.05  # 5% of sqrt(area) = 1
        far = e > 0.3
        assert np.median(np.abs(d[far] / e[far] - 1)) < 0.03


@pytest.mark.parametrize(
    "method, low, high, typical",
    [("heat", 0.93, 1.01, 0.03), ("dijkstra", 0.99, 1.25, 0.1)],  # edges are chords: slightly shorter than arcs
)
def test_sphere_matches_great_circle(method, low, high, typical):
    if method == "heat" and not heat_available():
        pytest.skip("potpourri3d not installed")
    verts, faces = sphere()
    sources = np.array([0, 7, 100])
    d = GeodesicSolver(verts, faces, method).distances_from(sources)
    unit = verts / np.linalg.norm(verts, axis=1, keepdims=True)
    great = np.arccos(np.clip(unit[sources] @ unit.T, -1, 1))
    far = great > 0.3
    ratio = d[far] / great[far]
    assert low < ratio.min() and ratio.max() < high
    assert np.median(np.abs(ratio - 1)) < typical


@pytest.mark.parametrize("method", ["dijkstra", pytest.param("heat", marks=needs_heat)])
def test_pair_distances_match_naive_lookup(method):
    verts, faces = sphere()
    solver = GeodesicSolver(verts, faces, method)
    rng = np.random.default_rng(0)
    a = rng.integers(len(verts), size=40)
    b = np.stack([rng.integers(len(verts), size=40), a.copy()])
    b[1, :5] = rng.integers(len(verts), size=5)  # map 2: mostly exact hits
    got = solver.pair_distances(a, b)
    assert got.shape == (2, 40)
    naive = np.array([[solver.distances_from(np.array([a[k]]))[0][b[m, k]] for k in range(40)] for m in range(2)])
    same = b == a[None]
    assert np.all(got[same] == 0)
    tol = 1e-9 if method == "dijkstra" else 0.05  # the heat method is only nearly symmetric
    np.testing.assert_allclose(got[~same], naive[~same], rtol=tol, atol=tol)
    # one row and the cheaper side chosen the other way round give the same answer
    np.testing.assert_allclose(solver.pair_distances(b[0], a), got[0], rtol=tol, atol=tol)


def test_sqrt_area_normalization_is_scale_free():
    verts, faces = grid(11)
    a, b = np.array([0, 5, 60]), np.array([120, 5, 3])
    one, method = normalized_pair_distances(verts, faces, a, b, "dijkstra")
    three, _ = normalized_pair_distances(3.0 * verts, faces, a, b, "dijkstra")
    assert method == "dijkstra"
    np.testing.assert_allclose(one, three, rtol=1e-12)
    raw = GeodesicSolver(3.0 * verts, faces, "dijkstra").pair_distances(a, b)
    np.testing.assert_allclose(three, raw / 3.0)  # area 9: divide by 3
    assert one[1] == 0 and one[0] == pytest.approx(np.sqrt(2))  # corner to corner along the diagonal


def test_missing_potpourri3d_names_the_extra_and_auto_falls_back(monkeypatch):
    monkeypatch.setitem(sys.modules, "potpourri3d", None)  # makes `import potpourri3d` raise ImportError
    with pytest.raises(ImportError, match=r"ud2e\[geodesic\]"):
        require_potpourri3d()
    verts, faces = grid(5)
    assert GeodesicSolver(verts, faces, "auto").method == "dijkstra"
    with pytest.raises(ImportError, match="potpourri3d"):
        GeodesicSolver(verts, faces, "heat")


def test_bad_inputs():
    verts, faces = grid(5)
    with pytest.raises(ValueError, match="method must be one of"):
        GeodesicSolver(verts, faces, "exact")
    with pytest.raises(ValueError, match="triangle mesh"):
        GeodesicSolver(verts, np.zeros((0, 3), dtype=np.int64), "dijkstra")
    solver = GeodesicSolver(verts, faces, "dijkstra")
    with pytest.raises(ValueError, match="vertex ids"):
        solver.pair_distances(np.array([0]), np.array([25]))
