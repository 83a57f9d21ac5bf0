"""Correspondence quality and time on FAUST registration pairs: ud2e against two peers, printed as a table.

Methods (each gives, per source vertex, a target vertex):
- identity: the source centred on the target, nearest target vertex;
- rigid ICP: trimesh.registration.icp (from the centred source), nearest target vertex;
- nricp_sumner: trimesh.registration.nricp_sumner (non-rigid ICP, default steps) from the centred source;
- ud2e: `ud2e match` with the given checkpoint (the bundled one by default): the network alone, then with
  `--refine N` (node transforms optimized) and with `--adapt N` (a copy of the network fine-tuned on the pair).
Errors against the ground truth (FAUST registrations share one topology: vertex i <-> vertex i): mean
Euclidean distance between predicted and true target vertex over all vertices (cm), and mean geodesic error /
sqrt(area) x100 over a seeded sample of `--geodesic-rows` vertices per pair.

    python benchmarks/faust_matching.py [--pairs 10] [--seed 0] [--checkpoint CKPT] [--threads 2] [--refine 100]
        [--adapt 300] [--json PER_PAIR.json]

`--json` also writes every pair's numbers (so that draws with different seeds can be pooled).

Needs ../shared/data/faust (research use only; read in place). Pairs: seeded inter-subject pairs.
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
from ud2e.geodesic import normalized_pair_distances
from ud2e.match import Matcher, MatchOptions, default_checkpoint

FAUST = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "faust"


def _nearest(points: np.ndarray, target: np.ndarray) -> np.ndarray:
    return cKDTree(target).query(points)[1]


def identity(src: trimesh.Trimesh, tgt: trimesh.Trimesh) -> np.ndarray:
    moved = src.vertices - src.vertices.mean(0) + tgt.vertices.mean(0)
    return _nearest(moved, tgt.vertices)


def rigid_icp(src: trimesh.Trimesh, tgt: trimesh.Trimesh) -> np.ndarray:
    moved = src.vertices - src.vertices.mean(0) + tgt.vertices.mean(0)
    _, aligned, _ = trimesh.registration.icp(moved, tgt, max_iterations=50)
    return _nearest(aligned, tgt.vertices)


def nricp(src: trimesh.Trimesh, tgt: trimesh.Trimesh) -> np.ndarray:
    moved = trimesh.Trimesh(src.vertices - src.vertices.mean(0) + tgt.vertices.mean(0), src.faces, process=False)
    deformed = trimesh.registration.nricp_sumner(moved, tgt)
    return _nearest(np.asarray(deformed), tgt.vertices)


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--refine", type=int, default=100)
    parser.add_argument("--adapt", type=int, default=300, help="steps of the --adapt row (0: leave it out)")
    parser.add_argument("--skip-nricp", action="store_true")
    parser.add_argument("--json", default=None, help="write the per-pair results here")
    parser.add_argument("--geodesic-rows", type=int, default=500, help="vertices per pair for the geodesic error")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if not FAUST.exists():
        raise SystemExit(f"{FAUST} is absent: this benchmark needs the FAUST registrations")
    data = FaustRegistrations(FAUST)
    subjects = [data.subject(i) for i in range(len(data))]
    pairs = sample_pairs(len(data), args.pairs, args.seed, subjects=subjects, kind="inter")
    matcher = Matcher.from_checkpoint(args.checkpoint or default_checkpoint())
    methods = {"identity + nearest": identity, "rigid ICP + nearest": rigid_icp}
    if not args.skip_nricp:
        methods["trimesh nricp_sumner + nearest"] = nricp
    results: dict[str, list[tuple[float, float, float]]] = {}
    for i, j in pairs:
        a, b = data[i], data[j]
        src = trimesh.Trimesh(a.verts.astype(np.float64), a.faces, process=False)
        tgt = trimesh.Trimesh(b.verts.astype(np.float64), b.faces, process=False)
        truth = np.arange(len(a.verts))
        rows = np.random.default_rng([args.seed, i, j]).choice(len(truth), size=args.geodesic_rows, replace=False)
        predictions = {}
        for name, fn in methods.items():
            t0 = time.perf_counter()
            predictions[name] = (fn(src, tgt), time.perf_counter() - t0)
        variants = {"ud2e": MatchOptions(picture=False),
                    f"ud2e --refine {args.refine}": MatchOptions(picture=False, refine_steps=args.refine)}
        if args.adapt > 0:
            variants[f"ud2e --adapt {args.adapt}"] = MatchOptions(picture=False, adapt_steps=args.adapt)
        for name, options in variants.items():
            t0 = time.perf_counter()
            result = matcher.match(data.path(i), data.path(j), options)
            predictions[name] = (result.correspondence, time.perf_counter() - t0)
        for name, (match, seconds) in predictions.items():
            euclid = 100 * np.linalg.norm(b.verts[match] - b.verts[truth], axis=1).mean()
            geo, _ = normalized_pair_distances(b.verts, b.faces, match[rows], truth[rows])
            results.setdefault(name, []).append((float(euclid), float(100 * np.mean(geo)), seconds))
        if args.json:
            _write_json(args.json, pairs, results, args)
        print(f"pair {i:03d} -> {j:03d}: " + ", ".join(f"{k} {v[-1][0]:.1f} cm" for k, v in results.items()), flush=True)
    print(f"\nFAUST registrations, {len(pairs)} inter-subject pairs (seed {args.seed}), 6890 vertices each, "
          f"torch threads {args.threads}\n")
    print("| method | mean error (cm) | geodesic error / sqrt(area) x100 | seconds per pair |")
    print("|---|---|---|---|")
    for name, rows in results.items():
        r = np.array(rows)
        print(f"| {name} | {r[:, 0].mean():.2f} | {r[:, 1].mean():.2f} | {r[:, 2].mean():.2f} |")


if __name__ == "__main__":
    main()
