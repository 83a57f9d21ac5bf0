"""The default route on FAUST pairs whose target is made to look like a real scan, as one table.

Every pair of the draw is matched with its target as it is and as each of these (the source stays the
registration; every error is measured against the target registration's true vertices, so the rows compare):
- dense: the target subdivided twice (about 110,000 vertices, its own vertices first), and a second row with
  the source subdivided twice too (the Done-when's 100k-vertex pair);
- point cloud: 10,000 points drawn by area from the target's surface, no faces;
- noise: the target's vertices moved by Gaussian noise of 3 mm per axis;
- holes: the target's faces within 8 cm of three seeded surface points removed;
- extra parts: three small spheres (5 cm) beside the target's feet.
Error: the mean distance (cm) from each source vertex's mapped target position to its true target vertex
(registrations: vertex k <-> vertex k; a point cloud's mapped position is the point's). For the dense rows
only the source's original vertices count. Also per row: the pairs that printed a warning ("degenerate" or
"may be wrong" separately), the share of distinct target positions the map reaches, and seconds a pair.

    .venv/bin/python benchmarks/scan_robustness.py [--pairs 10] [--seed 0] [--threads 1] [--rows "as it is,point cloud"]

Needs ../shared/data/faust (research use only; read in place).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
import trimesh

from ud2e.data.datasets import FaustRegistrations
from ud2e.data.pairs import sample_pairs
from ud2e.match import Matcher, MatchOptions, default_checkpoint

FAUST = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "faust" / "registrations"


def subdivided(verts: np.ndarray, faces: np.ndarray, times: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint subdivision, `times` over: the original vertices keep their indices (they come first)."""
    for _ in range(times):
        verts, faces = trimesh.remesh.subdivide(verts, faces)
    return np.asarray(verts), np.asarray(faces)


def variants(verts: np.ndarray, faces: np.ndarray, rng: np.random.Generator) -> dict:
    """name -> (the target as passed: (verts, faces) or (W, 3) points, whether the source is subdivided too)."""
    out = {"as it is": ((verts, faces), False)}
    dense = subdivided(verts, faces)
    out["dense target (x2 subdivided)"] = (dense, False)
    out["dense pair (both x2 subdivided)"] = (dense, True)
    points, _ = trimesh.sample.sample_surface(trimesh.Trimesh(verts, faces, process=False), 10_000, seed=rng.integers(1 << 31))
    out["point cloud, 10k points"] = (np.asarray(points), False)
    out["noise 3 mm"] = ((verts + rng.normal(scale=0.003, size=verts.shape), faces), False)
    centres = verts[rng.choice(len(verts), 3, replace=False)]
    near = np.min(np.linalg.norm(verts[:, None] - centres[None], axis=2), axis=1) < 0.08
    out["holes (3 x 8 cm)"] = ((verts, faces[~near[faces].any(axis=1)]), False)
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.025)
    low = verts[np.argmin(verts[:, 1])]
    extra_v, extra_f = [verts], [faces]
    for k, offset in enumerate(([0.3, 0.03, 0.0], [-0.3, 0.03, 0.0], [0.0, 0.03, 0.35])):
        extra_f.append(np.asarray(ball.faces) + sum(len(v) for v in extra_v))
        extra_v.append(np.asarray(ball.vertices) + low + offset)
    out["extra parts (3 spheres)"] = ((np.concatenate(extra_v), np.concatenate(extra_f)), False)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rows", default=None, help="only the rows whose names start with one of these (commas)")
    args = parser.parse_args()
    starts = None if args.rows is None else tuple(name.strip() for name in args.rows.split(","))
    torch.set_num_threads(args.threads)
    data = FaustRegistrations(FAUST)
    subjects = [data.subject(i) for i in range(len(data))]
    pairs = sample_pairs(len(data), args.pairs, args.seed, subjects=subjects, kind="inter")
    matcher = Matcher.from_checkpoint(default_checkpoint())
    rows: dict[str, list] = {}
    for i, j in pairs:
        a, b = data[i], data[j]
        src_v, src_f = np.asarray(a.verts, dtype=np.float64), np.asarray(a.faces)
        tgt_v, tgt_f = np.asarray(b.verts, dtype=np.float64), np.asarray(b.faces)
        dense_source = subdivided(src_v, src_f)
        for name, (target, dense_src) in variants(tgt_v, tgt_f, np.random.default_rng([args.seed, i, j])).items():
            if starts is not None and not name.startswith(starts):
                continue
            source = dense_source if dense_src else (src_v, src_f)
            clock = time.perf_counter()
            result = matcher.match(source, target, MatchOptions(picture=False))
            seconds = time.perf_counter() - clock
            target_verts = target if isinstance(target, np.ndarray) else target[0]
            positions = target_verts[result.correspondence[:len(src_v)]]
            error = 100 * float(np.linalg.norm(positions - tgt_v, axis=1).mean())
            warnings = result.report["warnings"]
            both = min(len(source[0]), len(target_verts))
            reached = len(np.unique(result.correspondence)) / both
            back = len(np.unique(result.target_to_source)) / both
            rows.setdefault(name, []).append((error, any("degenerate" in w for w in warnings),
                                              any("may be wrong" in w for w in warnings), len(warnings) > 0,
                                              reached, back, seconds))
            print(f"{i:03d} -> {j:03d} {name}: {error:.2f} cm, {len(warnings)} warnings, {seconds:.1f} s", flush=True)
    print(f"\nFAUST registrations, {len(pairs)} inter pairs (seed {args.seed}), default route, torch threads "
          f"{args.threads}\n")
    print("| target | mean error cm | median | pairs warned (any) | degenerate | may be wrong | reached by the map "
          "| by target_to_source | s / pair |\n|---|---|---|---|---|---|---|---|---|")
    for name, values in rows.items():
        err, degenerate, doubt, any_warning, reached, back, seconds = (np.array(c) for c in zip(*values))
        print(f"| {name} | {err.mean():.2f} | {np.median(err):.2f} | {int(any_warning.sum())} | {int(degenerate.sum())} "
              f"| {int(doubt.sum())} | {100 * reached.mean():.0f}% | {100 * back.mean():.0f}% | {seconds.mean():.1f} |")
    print("\nreached: distinct vertices (points) the map hits, as a share of the smaller of the two shapes")


if __name__ == "__main__":
    main()
