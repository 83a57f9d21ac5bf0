"""Surface points against the vertex map: how far each source vertex's match lies from its true point, as a table.

A vertex map can only name a target vertex, so on a coarse target it is off by up to half an edge even when it
is right; `MatchResult.surface_points` names a point on a triangle (`ud2e.mesh.surface_points`). Pairs: seeded
FAUST registration pairs of different people (`sample_pairs(kind="inter")`); the source at full resolution
(6890 vertices), the target QEM-simplified to each `--target-verts` (6890: unchanged), both in their files'
frames, matched by the default route (`Matcher.match`, frames estimated). The true point of source vertex k is
the target registration's vertex k, which a simplified target does not hold, so the table gives two floors as
well: the distance from the true point to the nearest vertex of the target (the best a vertex map can do) and to
its surface (the best a surface point can do). Errors are the mean Euclidean distance in mm over all source
vertices and pairs; seconds are those of `surface_points` alone (the match excluded).

    .venv/bin/python benchmarks/surface_points.py [--pairs 10] [--seed 0] [--target-verts 6890 3000 1000]
        [--threads 1] [--json OUT]

Needs ../shared/data/faust (research use only; read in place).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from ud2e.data.datasets import FaustRegistrations
from ud2e.data.pairs import sample_pairs
from ud2e.mesh.closest import closest_points_on_mesh
from ud2e.mesh.decimate import decimate_mesh

FAUST = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "faust" / "registrations"
MM = 1000.0  # the registrations are in metres


def run_pair(matcher, options, data, i: int, j: int, size: int) -> dict:
    """Errors (mm) of the vertex map and the surface points of pair (i, j), the target simplified to `size`."""
    source, target = data[i], data[j]
    truth = np.asarray(target.verts, dtype=np.float64)  # (6890, 3): source vertex k's true point is row k
    verts, faces = truth, np.asarray(target.faces)
    if size < len(truth):
        simplified = decimate_mesh(verts, faces, size)
        verts, faces = simplified.verts, simplified.faces
    result = matcher.match((np.asarray(source.verts, dtype=np.float64), np.asarray(source.faces)), (verts, faces),
                           options)
    clock = time.perf_counter()
    points = result.surface_points.points
    seconds = time.perf_counter() - clock
    floor_face, floor_bary = closest_points_on_mesh(truth, verts, faces)
    on_surface = np.einsum("pk,pkd->pd", floor_bary, verts[faces[floor_face]])
    return {
        "pair": [i, j], "target_verts": len(verts), "seconds_surface_points": seconds,
        "vertex_map_mm": MM * float(np.linalg.norm(verts[result.correspondence] - truth, axis=1).mean()),
        "surface_points_mm": MM * float(np.linalg.norm(points - truth, axis=1).mean()),
        "vertex_floor_mm": MM * float(cKDTree(verts).query(truth)[0].mean()),
        "surface_floor_mm": MM * float(np.linalg.norm(on_surface - truth, axis=1).mean()),
        "warnings": result.report["warnings"],
    }


def table(records: list[dict]) -> str:
    lines = ["| target vertices | pairs | vertex map mm | surface points mm | vertex floor mm | surface floor mm | "
             "surface points s |", "|---|---|---|---|---|---|---|"]
    for size in sorted({r["target_verts"] for r in records}, reverse=True):
        rows = [r for r in records if r["target_verts"] == size]
        mean = {key: np.mean([r[key] for r in rows]) for key in (
            "vertex_map_mm", "surface_points_mm", "vertex_floor_mm", "surface_floor_mm", "seconds_surface_points")}
        lines.append(f"| {size} | {len(rows)} | {mean['vertex_map_mm']:.2f} | {mean['surface_points_mm']:.2f} | "
                     f"{mean['vertex_floor_mm']:.2f} | {mean['surface_floor_mm']:.2f} | "
                     f"{mean['seconds_surface_points']:.3f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--target-verts", type=int, nargs="+", default=[6890, 3000, 1000])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from ud2e.match import Matcher, MatchOptions, default_checkpoint

    data = FaustRegistrations(FAUST)
    subjects = [data.subject(k) for k in range(len(data))]
    pairs = sample_pairs(len(data), args.pairs, args.seed, subjects=subjects, kind="inter")
    matcher = Matcher.from_checkpoint(default_checkpoint())
    options = MatchOptions(picture=False)
    records = []
    for size in args.target_verts:
        for i, j in pairs:
            records.append(run_pair(matcher, options, data, i, j, size))
            r = records[-1]
            print(f"{i:03d} -> {j:03d} at {r['target_verts']}: vertex map {r['vertex_map_mm']:.2f} mm, surface "
                  f"points {r['surface_points_mm']:.2f} mm ({r['seconds_surface_points']:.3f} s)", flush=True)
            if args.json:
                Path(args.json).write_text(json.dumps(records, indent=1))
    print(f"\nFAUST registrations, {len(pairs)} inter pairs (seed {args.seed}), source 6890 vertices, default route:")
    print(table(records))


if __name__ == "__main__":
    main()
