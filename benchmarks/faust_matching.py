"""Correspondence quality and time on FAUST registration pairs: ud2e against trimesh's registrations, as a table.

Methods (each gives, per source vertex, a target vertex), all run and timed in the same process, one pair
after another:
- identity: the source centred on the target, nearest target vertex;
- rigid ICP: `trimesh.registration.icp` from the centred source with `reflection=False, scale=False` (a
  rotation and a translation; trimesh's defaults, `reflection=True, scale=True`, let the transform shrink
  the source), 50 iterations at most, nearest target vertex. The benchmark checks that the transform found
  is a rotation (orthonormal, determinant +1) before using it;
- nricp_sumner: `trimesh.registration.nricp_sumner` with its documented settings (`steps=None`, trimesh's
  default schedule of four steps wc = 1, 1, 10, 100 with the recommended identity weight wi = 0.001, ws = 1,
  wl = 1000, wn = 0; `distance_threshold=0.1` of the source's bounding-box diagonal; matches on the target's
  faces), no landmarks, from the centred source; nearest target vertex of the result;
- rigid ICP + nricp_sumner: the same non-rigid ICP started from the rigid ICP alignment (its seconds include
  the ICP's), as a registration pipeline would run them;
- ud2e: `ud2e match` with the given checkpoint (the bundled one by default): the network alone
  (`--network-only`), the default route (ZoomOut anchored to the deformation, `--spectral 70`, and the
  deformation refitted to it), and when asked for: the network with `--refine N` (node transforms optimized)
  or `--adapt N` (a copy of the network fine-tuned on the pair), `--spectral K` and `--turns N`.
  Its seconds are the whole `Matcher.match` call from the two files: loading, decimation, network, outputs.
Errors against the ground truth (FAUST registrations share one topology: vertex i <-> vertex i): mean
Euclidean distance between predicted and true target vertex over all vertices (cm), and mean geodesic error /
sqrt(area) x100 over a seeded sample of `--geodesic-rows` vertices per pair.

    python benchmarks/faust_matching.py [--pairs 10] [--seed 0] [--checkpoint CKPT] [--threads 2] [--refine 100]
        [--adapt 300] [--spectral 100] [--turns 8] [--baselines-only] [--skip-nricp] [--json PER_PAIR.json]

`--baselines-only` leaves out the ud2e rows (the `--adapt` row takes about a minute per pair on a CPU).
`--threads` sets torch's threads; run under `OMP_NUM_THREADS=N` to give numpy and scipy the same number.
`--json` also writes every pair's numbers (so that draws with different seeds can be pooled).

Needs ../shared/data/faust (research use only; read in place), and rtree for trimesh's ICP on a mesh
(`pip install -e '.[bench]'`). Pairs: seeded inter-subject pairs.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from ud2e.data.datasets import FaustRegistrations
from ud2e.data.pairs import sample_pairs
from ud2e.mesh.geodesic import normalized_pair_distances
from ud2e.mesh.principal_axes import random_rotations

FAUST = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "faust"
ICP_ITERATIONS = 50


def _nearest(points: np.ndarray, target: np.ndarray) -> np.ndarray:
    return cKDTree(target).query(points)[1]


def centred(src: trimesh.Trimesh, tgt: trimesh.Trimesh) -> np.ndarray:
    """The source's vertices moved so that their centroid is the target's."""
    return src.vertices - src.vertices.mean(0) + tgt.vertices.mean(0)


def check_rigid(matrix: np.ndarray, tol: float = 1e-6) -> None:
    """Raise ValueError unless the (4, 4) homogeneous transform is a rotation plus a translation."""
    rot = matrix[:3, :3]
    if not (np.allclose(rot @ rot.T, np.eye(3), atol=tol) and abs(np.linalg.det(rot) - 1.0) < tol):
        raise ValueError(f"ICP returned a non-rigid transform (determinant {np.linalg.det(rot):.4f})")


def rigid_icp(points: np.ndarray, tgt: trimesh.Trimesh) -> np.ndarray:
    """`points` aligned onto the target's surface by a rigid ICP (no reflection, no scaling)."""
    matrix, aligned, _ = trimesh.registration.icp(points, tgt, max_iterations=ICP_ITERATIONS,
                                                  reflection=False, scale=False)
    check_rigid(matrix)
    return np.asarray(aligned)


def nricp(points: np.ndarray, src: trimesh.Trimesh, tgt: trimesh.Trimesh) -> np.ndarray:
    """The source mesh with vertices `points`, registered non-rigidly onto the target (documented settings).

    nricp_sumner rescales its two inputs in place while it runs, so it gets copies.
    """
    moved = trimesh.Trimesh(points, src.faces, process=False)
    deformed = trimesh.registration.nricp_sumner(moved, tgt.copy(), steps=None, distance_threshold=0.1,
                                                 use_faces=True, use_vertex_normals=True)
    return np.asarray(deformed)


def baselines(
    src: trimesh.Trimesh, tgt: trimesh.Trimesh, *, with_nricp: bool = True, with_icp: bool = True
) -> dict[str, tuple[np.ndarray, float]]:
    """Every baseline's map (source vertex -> target vertex) and its seconds on one pair, nearest search included;
    `with_icp=False` leaves out the rows that start with a rigid ICP."""
    clock = time.perf_counter()
    start = centred(src, tgt)
    out = {"identity + nearest": (_nearest(start, tgt.vertices), time.perf_counter() - clock)}
    runs = [("trimesh nricp_sumner + nearest", start, 0.0)]
    if with_icp:
        clock = time.perf_counter()
        aligned = rigid_icp(start, tgt)
        icp_s = time.perf_counter() - clock
        out["rigid ICP + nearest"] = (_nearest(aligned, tgt.vertices), time.perf_counter() - clock)
        runs.append(("rigid ICP + nricp_sumner + nearest", aligned, icp_s))
    if with_nricp:
        for name, points, before in runs:
            clock = time.perf_counter()
            match = _nearest(nricp(points, src, tgt), tgt.vertices)
            out[name] = (match, before + time.perf_counter() - clock)
    return out


def _write_json(path: str, pairs: list, results: dict, args: argparse.Namespace) -> None:
    """Per-pair results so far (rewritten after every pair, atomically: a killed run keeps what it finished)."""
    done = len(next(iter(results.values())))
    record = {"seed": args.seed, "threads": args.threads, "pairs": [list(p) for p in pairs[:done]],
              "methods": {name: [{"mean_error_cm": e, "geodesic_x100": g, "seconds": t} for e, g, t in rows]
                          for name, rows in results.items()}}
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(record, f, indent=1)
    os.replace(tmp, path)


def rotated_inputs(paths: tuple, shapes: tuple, rotate: str, seed: list[int]) -> tuple:
    """The pair as ud2e reads it: the two files, or with `rotate` ("target", "both") the target (and the
    source) as arrays in a random 3D orientation seeded by `seed` (the maps' indices are unchanged)."""
    if rotate == "none":
        return paths
    src_rot, tgt_rot = random_rotations(np.random.default_rng(seed), 2)
    (a, b) = shapes
    target = (np.asarray(b.verts, dtype=np.float64) @ tgt_rot.T, b.faces)
    source = (np.asarray(a.verts, dtype=np.float64) @ src_rot.T, a.faces) if rotate == "both" else paths[0]
    return source, target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--refine", type=int, default=100, help="steps of the --refine row (0: leave it out)")
    parser.add_argument("--adapt", type=int, default=300, help="steps of the --adapt row (0: leave it out)")
    parser.add_argument("--spectral", type=int, default=0,
                        help="K of a `ud2e --spectral K` row (ZoomOut seeded by the network; 0: leave it out)")
    parser.add_argument("--turns", type=int, default=1, help="N of a `ud2e --turns N` row (1: leave it out)")
    parser.add_argument("--frame-estimate", action="store_true", help="add a `ud2e --frame estimate` row")
    parser.add_argument("--baselines-only", action="store_true", help="leave out every ud2e row")
    parser.add_argument("--skip-nricp", action="store_true", help="leave out the nricp_sumner rows")
    parser.add_argument("--skip-icp", action="store_true",
                        help="leave out the rows that start with a rigid ICP (about 20 s a pair)")
    parser.add_argument("--json", default=None, help="write the per-pair results here")
    parser.add_argument("--rotate", choices=("none", "target", "both"), default="none",
                        help="ud2e rows: match the target (or both shapes) in a seeded random 3D orientation per pair")
    parser.add_argument("--default-only", action="store_true", help="of the ud2e rows, only the default route")
    parser.add_argument("--geodesic-rows", type=int, default=500, help="vertices per pair for the geodesic error")
    parser.add_argument("--without-dense", action="store_true",
                        help="add the default route without its dense step (`--surface-rounds 0`), timed in the "
                             "same run")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if not FAUST.exists():
        raise SystemExit(f"{FAUST} is absent: this benchmark needs the FAUST registrations")
    data = FaustRegistrations(FAUST)
    subjects = [data.subject(i) for i in range(len(data))]
    pairs = sample_pairs(len(data), args.pairs, args.seed, subjects=subjects, kind="inter")
    matcher = variants = matchers = None
    if not args.baselines_only:
        from ud2e.match import Matcher, MatchOptions, default_checkpoint

        matcher = Matcher.from_checkpoint(args.checkpoint or default_checkpoint())
        variants = {"ud2e --network-only": MatchOptions(picture=False, spectral_k=0),
                    "ud2e (default route)": MatchOptions(picture=False)}
        if args.refine > 0:
            variants[f"ud2e --network-only --refine {args.refine}"] = MatchOptions(
                picture=False, spectral_k=0, refine_steps=args.refine)
        if args.spectral > 0:
            variants[f"ud2e --spectral {args.spectral}"] = MatchOptions(picture=False, spectral_k=args.spectral)
        if args.turns > 1:
            variants[f"ud2e --turns {args.turns}"] = MatchOptions(picture=False, turns=args.turns, frame="given")
        if args.frame_estimate:
            variants["ud2e --frame estimate"] = MatchOptions(picture=False, frame="estimate")
        if args.adapt > 0:
            variants[f"ud2e --network-only --adapt {args.adapt}"] = MatchOptions(
                picture=False, spectral_k=0, adapt_steps=args.adapt)
        if args.default_only:
            variants = {"ud2e (default route)": variants["ud2e (default route)"]}
        if args.without_dense:
            variants["ud2e --surface-rounds 0"] = MatchOptions(picture=False, surface_rounds=0)
        # one Matcher (one shape cache) per row, sharing the network, so that rows are timed alike
        matchers = {name: Matcher(matcher.model, matcher.config, matcher.checkpoint) for name in variants}
    results: dict[str, list[tuple[float, float, float]]] = {}
    for i, j in pairs:
        a, b = data[i], data[j]
        src = trimesh.Trimesh(a.verts.astype(np.float64), a.faces, process=False)
        tgt = trimesh.Trimesh(b.verts.astype(np.float64), b.faces, process=False)
        truth = np.arange(len(a.verts))
        rows = np.random.default_rng([args.seed, i, j]).choice(len(truth), size=args.geodesic_rows, replace=False)
        predictions = baselines(src, tgt, with_nricp=not args.skip_nricp, with_icp=not args.skip_icp)
        inputs = rotated_inputs((data.path(i), data.path(j)), (a, b), args.rotate, [args.seed, i, j])
        for name, options in (variants or {}).items():
            t0 = time.perf_counter()
            result = matchers[name].match(*inputs, options)
            predictions[name] = (result.correspondence, time.perf_counter() - t0)
        for name, (match, seconds) in predictions.items():
            euclid = 100 * np.linalg.norm(b.verts[match] - b.verts[truth], axis=1).mean()
            geo, _ = normalized_pair_distances(b.verts, b.faces, match[rows], truth[rows])
            results.setdefault(name, []).append((float(euclid), float(100 * np.mean(geo)), seconds))
        if args.json:
            _write_json(args.json, pairs, results, args)
        print(f"pair {i:03d} -> {j:03d}: " + ", ".join(f"{k} {v[-1][0]:.1f} cm" for k, v in results.items()), flush=True)
    print(f"\nFAUST registrations, {len(pairs)} inter-subject pairs (seed {args.seed}), 6890 vertices each, "
          f"rotated: {args.rotate}, "
          f"torch threads {args.threads}, OMP_NUM_THREADS {os.environ.get('OMP_NUM_THREADS', 'unset')}, "
          f"trimesh {trimesh.__version__}; every row timed in this run, load average {os.getloadavg()[0]:.2f} "
          "at its end\n")
    print("| method | mean error (cm) | geodesic error / sqrt(area) x100 | median geodesic | seconds per pair |")
    print("|---|---|---|---|---|")
    for name, rows in results.items():
        r = np.array(rows)
        print(f"| {name} | {r[:, 0].mean():.2f} | {r[:, 1].mean():.2f} | {np.median(r[:, 1]):.2f} | "
              f"{r[:, 2].mean():.2f} |")


if __name__ == "__main__":
    main()
