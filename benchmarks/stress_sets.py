"""The stress sets: every FAUST (or FAUST_r) shape matched onto 4 random shapes of other people, each target in a
random 3D orientation, through `ud2e match`'s default route; errors, wrong maps, flips and warnings as a table.

Pairs: for every shape i of 000-079, PER_SHAPE targets drawn (seeded by [seed, i]) among the shapes of the
other subjects: 320 ordered pairs. Each target is turned by a random SO(3) rotation seeded by [seed, i, j]
and passed as arrays (the maps' indices are unchanged). `--remesh N` QEM-simplifies both shapes of every
pair to N vertices first (fast-simplification, `ud2e.mesh.decimate`): skinny triangles, as on real
remeshes; the truth is then carried through each decimation's vertex map.

Error: geodesic distance on the target between the predicted and the true vertex, over sqrt(area), x100:
FAUST registrations on 500 seeded source vertices (vertex k <-> vertex k), FAUST_r on the .vts rows, a
remeshed pair on 500 seeded decimated source vertices. Per pair the JSON holds the error, the warnings, the
orientation scores of the network's map and of the final map (on the target as matched), the kept frames
and the seconds of `Matcher.match`. Table: mean, median, max, pairs above 10 and 15, wrong maps (> 10)
warned "may be wrong", right maps (< 5) warned, and the route's flips (the final map's orientation score
below 0 where the network's map scored at least 0).

    .venv/bin/python benchmarks/stress_sets.py --data faust|faust_r [--remesh 3000] [--shapes 80]
        [--json OUT] [--save-maps DIR] [--threads 1] [--checkpoint CKPT]

Needs ../shared/data (research use only; read in place).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from ud2e.data.datasets import FaustRegistrations, FaustRemeshed
from ud2e.mesh.decimate import decimate_mesh
from ud2e.mesh.geodesic import normalized_pair_distances
from ud2e.mesh.principal_axes import random_rotations

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
PER_SHAPE = 4
ROWS = 500
DOUBT = "the map may be wrong"
WRONG, RIGHT, LIMIT = 10.0, 5.0, 15.0


def stress_pairs(subjects: list, seed: int, shapes: int) -> list[tuple[int, int]]:
    """PER_SHAPE targets of other subjects for each of the first `shapes` shapes, seeded by [seed, i]."""
    pairs = []
    for i in range(shapes):
        others = [j for j in range(len(subjects)) if subjects[j] != subjects[i]]
        chosen = np.random.default_rng([seed, i]).choice(others, size=PER_SHAPE, replace=False)
        pairs += [(i, int(j)) for j in chosen]
    return pairs


def load_dataset(name: str):
    if name == "faust":
        return FaustRegistrations(SHARED / "faust" / "registrations")
    return FaustRemeshed(SHARED / "faust_r")


def pair_arrays(data, i: int, j: int, remesh: int, rows: int, seed: int):
    """Source and target (verts, faces) and the truth: source rows and the target vertices they map to."""
    a, b = data[i], data[j]
    src = (np.asarray(a.verts, dtype=np.float64), np.asarray(a.faces))
    tgt = (np.asarray(b.verts, dtype=np.float64), np.asarray(b.faces))
    if a.gt_index is None or len(a.verts) == len(b.verts) == 6890:  # registrations: vertex k <-> vertex k
        src_gt = tgt_gt = np.arange(len(a.verts))
    else:
        src_gt, tgt_gt = np.asarray(a.gt_index), np.asarray(b.gt_index)
    if remesh:
        src_dec, tgt_dec = decimate_mesh(*src, remesh), decimate_mesh(*tgt, remesh)
        # a decimated source vertex stands for the original vertex nearest to it; its truth is that vertex's
        from scipy.spatial import cKDTree

        nearest = cKDTree(src[0][src_gt]).query(src_dec.verts)[1]
        src_rows = np.arange(len(src_dec.verts))
        tgt_rows = tgt_dec.vertex_map[tgt_gt[nearest]]
        src, tgt = (src_dec.verts, src_dec.faces), (tgt_dec.verts, tgt_dec.faces)
    else:
        src_rows, tgt_rows = src_gt, tgt_gt
    if len(src_rows) > rows and (remesh or len(src_rows) == len(src[0])):
        pick = np.random.default_rng([seed, i, j]).choice(len(src_rows), size=rows, replace=False)
        src_rows, tgt_rows = src_rows[pick], tgt_rows[pick]
    return src, tgt, src_rows, tgt_rows


def run_pair(matcher, options, data, i: int, j: int, args) -> dict:
    src, tgt, src_rows, tgt_rows = pair_arrays(data, i, j, args.remesh, ROWS, args.seed)
    rotation = random_rotations(np.random.default_rng([args.seed, i, j]), 1)[0]
    turned = (tgt[0] @ rotation.T, tgt[1])
    clock = time.perf_counter()
    result = matcher.match(src, turned, options)
    seconds = time.perf_counter() - clock
    if args.save_maps:  # the final map and the network's alone (the seed), to score them later
        from dataclasses import replace

        alone = matcher.match(src, turned, replace(options, spectral_k=0)).correspondence
        folder = Path(args.save_maps)
        folder.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(folder / f"{i:03d}_{j:03d}.npz", final=result.correspondence, network=alone,
                            source_verts=src[0], source_faces=src[1], target_verts=tgt[0], target_faces=tgt[1])
    geo, _ = normalized_pair_distances(tgt[0], tgt[1], result.correspondence[src_rows], tgt_rows)
    report = result.report
    spectral = report.get("spectral", {})
    return {"pair": [i, j], "geodesic_x100": 100 * float(np.mean(geo)), "seconds": seconds,
            "warned": any(DOUBT in w for w in report["warnings"]), "warnings": report["warnings"],
            "orientation_score": spectral.get("orientation_score"),
            "network_orientation_score": spectral.get("network_orientation_score"),
            "frame": {k: v for k, v in report["frame"].items() if k in ("tries", "candidates", "judge")}}


def table(records: list[dict]) -> str:
    err = np.array([r["geodesic_x100"] for r in records])
    warned = np.array([r["warned"] for r in records])
    final = np.array([np.nan if r["orientation_score"] is None else r["orientation_score"] for r in records])
    seed = np.array([np.nan if r["network_orientation_score"] is None else r["network_orientation_score"]
                     for r in records])
    flips = int(np.sum((final < 0) & (seed >= 0)))
    seconds = np.array([r["seconds"] for r in records])
    head = ("| pairs | mean | median | max | above 10 | above 15 | wrong warned | right warned | route flips | "
            "s / pair |\n|---|---|---|---|---|---|---|---|---|---|\n")
    return head + (f"| {len(err)} | {err.mean():.2f} | {np.median(err):.2f} | {err.max():.2f} | "
                   f"{int((err > WRONG).sum())} | {int((err > LIMIT).sum())} | "
                   f"{int(warned[err > WRONG].sum())} of {int((err > WRONG).sum())} | "
                   f"{int(warned[err < RIGHT].sum())} of {int((err < RIGHT).sum())} | {flips} | "
                   f"{seconds.mean():.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", choices=("faust", "faust_r"), required=True)
    parser.add_argument("--remesh", type=int, default=0, help="QEM-simplify both shapes to this many vertices")
    parser.add_argument("--shapes", type=int, default=80, help="sources: the first this many shapes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--json", default=None, help="write every pair's record here (rewritten after each pair)")
    parser.add_argument("--save-maps", default=None,
                        help="save each pair's final map, the network's map alone and both meshes here (npz)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from ud2e.match import Matcher, MatchOptions, default_checkpoint

    matcher = Matcher.from_checkpoint(args.checkpoint or default_checkpoint())
    data = load_dataset(args.data)
    pairs = stress_pairs([data.subject(k) for k in range(len(data))], args.seed, args.shapes)
    options = MatchOptions(picture=False)
    records = []
    for i, j in pairs:
        records.append(run_pair(matcher, options, data, i, j, args))
        r = records[-1]
        print(f"{i:03d} -> {j:03d}: {r['geodesic_x100']:.2f} warned {r['warned']} orientation "
              f"{r['network_orientation_score']} -> {r['orientation_score']} ({r['seconds']:.2f} s)", flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps({"args": vars(args), "pairs": records}, indent=1))
    print(f"\n{args.data}{f' remeshed to {args.remesh}' if args.remesh else ''}, {len(pairs)} pairs, targets in "
          f"random orientations, torch threads {args.threads}\n")
    print(table(records))


if __name__ == "__main__":
    main()
