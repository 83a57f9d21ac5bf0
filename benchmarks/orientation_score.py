"""Orientation scores of right and mirrored maps on FAUST_r, on the original meshes and on QEM simplifications:
the patch score (`ud2e.mesh.map_orientation.orientation_score`) against the former per-triangle one
(`triangle_orientation_score`), as a table.

Maps, per seeded ordered pair of FAUST_r shapes (`ud2e.data.pairs.sample_pairs` over shapes 000-079):
- right: the ground truth, the .vts rows filled to every source vertex by its nearest row vertex;
- mirrored: the same composed with the bodies' left-right mirror. FAUST's registrations share SMPL's vertex
  order, so the mirror is found once on them: each registration reflected across its left-right axis (the one
  that leaves it most nearly itself), fitted back onto itself by rigid ICP, and every vertex sent to the vertex
  nearest its reflection in the most symmetric poses at once; row k of the .vts files is SMPL vertex
  `sampleID.vts[k]`, so row k mirrors to the row whose SMPL vertex is nearest that vertex's mirror.
Conditions: the original meshes (about 5000 vertices each); the same with map noise (each image moved by
`--hops` random steps along the target's edges: the one-triangle jitter of real maps); both shapes QEM-simplified
to 3000 and to 1000 vertices (`ud2e.mesh.decimate.decimate_mesh`: skinny triangles; a decimated source vertex
is read as its nearest original vertex, an original target vertex as the decimated vertex it collapsed into);
a 1000-vertex source onto the original target (the matcher scores a decimated source so).

Columns: right maps' mean and min, mirrored maps' mean and max, milliseconds per call (one thread, the mean
over all calls of that condition and score).

    python benchmarks/orientation_score.py [--pairs 20] [--seed 0] [--hops 2] [--samples 200] [--json PATH]

Needs ../shared/data/faust_r and ../shared/data/faust/registrations (research use only; read in place).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one thread, before numpy loads its BLAS
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from ud2e.data.datasets import FaustRemeshed  # noqa: E402
from ud2e.data.pairs import sample_pairs  # noqa: E402
from ud2e.data.shape import read_mesh_file  # noqa: E402
from ud2e.mesh.decimate import decimate_mesh  # noqa: E402
from ud2e.mesh.map_orientation import orientation_score, triangle_orientation_score  # noqa: E402

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
FAUST_R = SHARED / "faust_r"
REGISTRATIONS = SHARED / "faust" / "registrations"
SYMMETRIC_POSES = 8  # registrations whose reflection fits them best, read together for the mirror
ICP_STEPS = 5


def _rigid_fit(moving: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """`moving` carried onto its matched points `fixed` by the least-squares rotation and translation."""
    a, b = moving - moving.mean(0), fixed - fixed.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    rotation = (u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt).T
    return a @ rotation.T + fixed.mean(0)


def _reflection_fit(verts: np.ndarray, axis: int) -> tuple[float, np.ndarray, np.ndarray]:
    """Mean distance of a shape's reflection (fitted back by ICP) to the shape, the centred shape and the fit."""
    centred = verts - verts.mean(0)
    reflected = centred * np.where(np.arange(3) == axis, -1.0, 1.0)
    tree = cKDTree(centred)
    for _ in range(ICP_STEPS):
        reflected = _rigid_fit(reflected, centred[tree.query(reflected)[1]])
    return float(tree.query(reflected)[0].mean()), centred, reflected


def registration_mirror() -> tuple[int, np.ndarray, np.ndarray, list[float]]:
    """The registrations' left-right axis, the mirror of every SMPL vertex, the stacked positions it was read in
    (V, 3 SYMMETRIC_POSES) and the chosen poses' ICP residuals."""
    regs = [read_mesh_file(path)[0].astype(np.float64) for path in sorted(REGISTRATIONS.glob("tr_reg_*.ply"))]
    if not regs:
        raise SystemExit(f"no tr_reg_*.ply in {REGISTRATIONS}")
    axis = int(np.argmin([np.median([_reflection_fit(v, a)[0] for v in regs[::10]]) for a in range(3)]))
    fits = sorted((_reflection_fit(v, axis) for v in regs), key=lambda fit: fit[0])[:SYMMETRIC_POSES]
    stacked = np.concatenate([fit[1] for fit in fits], axis=1)
    mirror = cKDTree(stacked).query(np.concatenate([fit[2] for fit in fits], axis=1))[1]
    return axis, mirror, stacked, [fit[0] for fit in fits]


def row_mirror(template_index: np.ndarray, mirror: np.ndarray, stacked: np.ndarray) -> np.ndarray:
    """(R,) the .vts row at the mirror image of every row."""
    return cKDTree(stacked[template_index]).query(stacked[mirror[template_index]])[1]


def nearest_rows(verts: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(V,) the ground-truth row nearest every vertex (the rows filled to all vertices)."""
    return cKDTree(verts[rows]).query(verts)[1]


def edge_hops(verts: np.ndarray, faces: np.ndarray, start: np.ndarray, hops: int,
              rng: np.random.Generator) -> np.ndarray:
    """Each vertex of `start` moved by `hops` random steps along the mesh's edges."""
    num = len(verts)
    a, b = faces.ravel(), faces[:, [1, 2, 0]].ravel()
    graph = sp.coo_matrix((np.ones(2 * len(a)), (np.r_[a, b], np.r_[b, a])), shape=(num, num)).tocsr()
    graph.data[:] = 1.0
    degree = np.diff(graph.indptr)
    at = start.copy()
    for _ in range(hops):
        at = graph.indices[graph.indptr[at] + (rng.random(len(at)) * degree[at]).astype(np.int64)]
    return at


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--hops", type=int, default=2, help="random edge steps of the noisy maps")
    parser.add_argument("--samples", type=int, default=None, help="patches of the patch score (default: its own)")
    parser.add_argument("--json", default=None, help="write every score here")
    args = parser.parse_args()
    if not FAUST_R.exists() or not REGISTRATIONS.exists():
        raise SystemExit(f"{FAUST_R} and {REGISTRATIONS} are needed")
    data = FaustRemeshed(FAUST_R)
    if data.template_index is None:
        raise SystemExit("FAUST_r's sampleID.vts (row -> SMPL vertex) is needed for the mirror")
    axis, mirror, stacked, residuals = registration_mirror()
    rows_mirrored = row_mirror(data.template_index, mirror, stacked)
    involution = float(np.mean(rows_mirrored[rows_mirrored] == np.arange(len(rows_mirrored))))
    print(f"left-right axis of the registrations: {'xyz'[axis]}; mirror read on {SYMMETRIC_POSES} poses (ICP "
          f"residual {min(residuals) * 100:.2f}-{max(residuals) * 100:.2f} cm); rows mirrored twice come back: "
          f"{involution:.0%}", flush=True)

    kwargs = {} if args.samples is None else {"samples": args.samples}
    scores = {"patch (new)": lambda *a: orientation_score(*a, **kwargs),
              "per triangle (old)": triangle_orientation_score}
    shapes: dict[int, tuple] = {}
    decimated: dict[tuple[int, int], object] = {}

    def shape(i):
        if i not in shapes:
            s = data[i]
            shapes[i] = (s.verts.astype(np.float64), s.faces, s.gt_index)
        return shapes[i]

    def simplified(i, count):
        if (i, count) not in decimated:
            decimated[i, count] = decimate_mesh(*shape(i)[:2], count)
        return decimated[i, count]

    rng = np.random.default_rng(args.seed)
    records: dict[tuple[str, str, str], list[float]] = {}
    seconds: dict[tuple[str, str], list[float]] = {}
    pairs = sample_pairs(len(data), args.pairs, args.seed)
    for n, (i, j) in enumerate(pairs):
        (sv, sf, s_rows), (tv, tf, t_rows) = shape(i), shape(j)
        row = nearest_rows(sv, s_rows)
        maps = {"right": t_rows[row], "mirrored": t_rows[rows_mirrored[row]]}
        cases = {"original": (sv, sf, tv, tf, maps),
                 f"original, noise {args.hops} hops": (sv, sf, tv, tf, {
                     kind: edge_hops(tv, tf, m, args.hops, rng) for kind, m in maps.items()})}
        for count in (3000, 1000):
            ds, dt = simplified(i, count), simplified(j, count)
            at = cKDTree(sv).query(ds.verts)[1]  # a decimated source vertex read as its nearest original one
            cases[f"QEM {count} both"] = (ds.verts, ds.faces, dt.verts, dt.faces,
                                          {kind: dt.vertex_map[m[at]] for kind, m in maps.items()})
        ds = simplified(i, 1000)
        at = cKDTree(sv).query(ds.verts)[1]
        cases["QEM 1000 source, original target"] = (ds.verts, ds.faces, tv, tf, {k: m[at] for k, m in maps.items()})
        for case, (a, af, b, bf, case_maps) in cases.items():
            for kind, m in case_maps.items():
                for name, score in scores.items():
                    clock = time.perf_counter()
                    value = score(a, af, b, bf, m)
                    seconds.setdefault((case, name), []).append(time.perf_counter() - clock)
                    records.setdefault((case, name, kind), []).append(value)
        print(f"pair {n + 1}/{len(pairs)} ({i:03d} -> {j:03d}) done", flush=True)

    print(f"\n{len(pairs)} FAUST_r pairs, one thread")
    print(f"{'condition':36s} {'score':20s} {'right mean':>10s} {'right min':>10s} {'mirror mean':>12s} "
          f"{'mirror max':>11s} {'ms/call':>8s}")
    for case in cases:
        for name in scores:
            right, mirrored = np.array(records[case, name, "right"]), np.array(records[case, name, "mirrored"])
            print(f"{case:36s} {name:20s} {right.mean():10.3f} {right.min():10.3f} {mirrored.mean():12.3f} "
                  f"{mirrored.max():11.3f} {1e3 * np.mean(seconds[case, name]):8.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"pairs": pairs, "scores": {" | ".join(k): v for k, v in records.items()},
                                               "seconds": {" | ".join(k): v for k, v in seconds.items()}}, indent=1))


if __name__ == "__main__":
    main()
