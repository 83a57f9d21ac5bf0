"""The default route on FAUST pairs whose target is made to look like a real scan, as one table.

Every pair of the draw is matched with its target as it is and as each of these (the source stays the
registration; every error is measured against the target registration's true vertices, so the rows compare):
- dense: the target subdivided twice (about 110,000 vertices, its own vertices first), and a second row with
  the source subdivided twice too (the Done-when's 100k-vertex pair);
- point cloud: 10,000 points drawn by area from the target's surface, no faces;
- noise: the target's vertices moved by Gaussian noise of 3 mm per axis;
- holes: the target's faces within 8 cm of three seeded surface points removed;
- extra parts: three small spheres (5 cm) beside the target's feet;
- single views (`ud2e.mesh.scan_cuts.single_view`): what a camera sees from the front, the back and 45 degrees
  to each side, + 2 mm of noise;
- holes + noise (`cut_holes`): 10% of the area removed in 8 seeded patches, + 3 mm of noise.
Error: the mean distance (cm) from each source vertex's mapped target position to its true target vertex
(registrations: vertex k <-> vertex k; a point cloud's mapped position is the point's; a noisy or cut target's,
the clean position of the target vertex it was cut from). For the dense rows only the source's original
vertices count; for the cut rows only those whose true vertex the cut kept (the visible part), beside the
"as it is" row's error on the same vertices ("x full": the ratio of the two means). Marking: of the source
vertices whose true vertex the cut removed, the share the result marks as without a counterpart
(`MatchResult.visible` False, -1 in correspondence.txt), and of the others the share marked all the same. Also
per row: the pairs that printed a warning ("degenerate" or "may be wrong" separately; "right warned": "may be
wrong" on maps under 5 cm), the share of distinct target positions the map reaches, and seconds a pair.

    .venv/bin/python benchmarks/scan_robustness.py [--pairs 10] [--seed 0] [--threads 1] [--rows "as it is,point cloud"]
    .venv/bin/python benchmarks/scan_robustness.py --pairs 40 --rows "as it is,view,holes 10%" [--whole]   # scans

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
from ud2e.mesh.scan_cuts import cut_holes, single_view, view_direction

FAUST = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "faust" / "registrations"
VIEWS = {"front": 0.0, "back": 180.0, "45 left": 45.0, "45 right": -45.0}  # azimuths (the body faces +Z)
RIGHT = 5.0  # cm: a map under this is right (the "may be wrong" warning should not fire on it)


def subdivided(verts: np.ndarray, faces: np.ndarray, times: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint subdivision, `times` over: the original vertices keep their indices (they come first)."""
    for _ in range(times):
        verts, faces = trimesh.remesh.subdivide(verts, faces)
    return np.asarray(verts), np.asarray(faces)


def cuts(verts: np.ndarray, faces: np.ndarray, rng: np.random.Generator) -> dict:
    """name -> (the cut target (verts, faces) with noise, its vertices' indices in the whole target)."""
    out = {}
    for name, azimuth in VIEWS.items():
        view = single_view(verts, faces, view_direction(azimuth), seed=int(rng.integers(1 << 31)))
        out[f"view from the {name} + 2 mm noise"] = (
            (view.verts + rng.normal(scale=0.002, size=view.verts.shape), view.faces), view.kept)
    holed = cut_holes(verts, faces, share=0.1, patches=8, seed=int(rng.integers(1 << 31)))
    out["holes 10% in 8 patches + 3 mm noise"] = (
        (holed.verts + rng.normal(scale=0.003, size=holed.verts.shape), holed.faces), holed.kept)
    return out


def variants(verts: np.ndarray, faces: np.ndarray, rng: np.random.Generator) -> dict:
    """name -> (the target as passed: (verts, faces) or (W, 3) points, whether the source is subdivided too,
    the target vertices' indices in the whole target for a cut, else None)."""
    out = {"as it is": ((verts, faces), False, None)}
    dense = subdivided(verts, faces)
    out["dense target (x2 subdivided)"] = (dense, False, None)
    out["dense pair (both x2 subdivided)"] = (dense, True, None)
    points, _ = trimesh.sample.sample_surface(trimesh.Trimesh(verts, faces, process=False), 10_000, seed=rng.integers(1 << 31))
    out["point cloud, 10k points"] = (np.asarray(points), False, None)
    out["noise 3 mm"] = ((verts + rng.normal(scale=0.003, size=verts.shape), faces), False, None)
    centres = verts[rng.choice(len(verts), 3, replace=False)]
    near = np.min(np.linalg.norm(verts[:, None] - centres[None], axis=2), axis=1) < 0.08
    out["holes (3 x 8 cm)"] = ((verts, faces[~near[faces].any(axis=1)]), False, None)
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.025)
    low = verts[np.argmin(verts[:, 1])]
    extra_v, extra_f = [verts], [faces]
    for k, offset in enumerate(([0.3, 0.03, 0.0], [-0.3, 0.03, 0.0], [0.0, 0.03, 0.35])):
        extra_f.append(np.asarray(ball.faces) + sum(len(v) for v in extra_v))
        extra_v.append(np.asarray(ball.vertices) + low + offset)
    out["extra parts (3 spheres)"] = ((np.concatenate(extra_v), np.concatenate(extra_f)), False, None)
    out.update({name: (target, False, kept) for name, (target, kept) in cuts(verts, faces, rng).items()})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rows", default=None, help="only the rows whose names start with one of these (commas)")
    parser.add_argument("--whole", action="store_true", help="never the partial route (MatchOptions(partial=False))")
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
        whole = None  # the "as it is" row's error at every source vertex, for the cut rows' "x full"
        for name, (target, dense_src, kept) in variants(tgt_v, tgt_f, np.random.default_rng([args.seed, i, j])).items():
            if starts is not None and not name.startswith(starts) and not (name == "as it is" and kept is None):
                continue
            source = dense_source if dense_src else (src_v, src_f)
            clock = time.perf_counter()
            result = matcher.match(source, target, MatchOptions(picture=False, partial=False if args.whole else None))
            seconds = time.perf_counter() - clock
            target_verts = target if isinstance(target, np.ndarray) else target[0]
            row = _row(result, src_v, tgt_v, target_verts, source, kept, seconds)
            if name == "as it is":
                whole = row.pop("per_vertex")
                if starts is not None and not name.startswith(starts):
                    continue
            else:
                row.pop("per_vertex")
                if kept is not None:
                    row["whole_cm"] = 100 * float(whole[row.pop("visible_rows")].mean())
            rows.setdefault(name, []).append(row)
            print(f"{i:03d} -> {j:03d} {name}: {row['error_cm']:.2f} cm, {len(result.report['warnings'])} warnings, "
                  f"{seconds:.1f} s", flush=True)
    route = "the whole route on every target (--whole)" if args.whole else "default route"
    print(f"\nFAUST registrations, {len(pairs)} inter pairs (seed {args.seed}), {route}, torch threads "
          f"{args.threads}\n")
    print("| target | mean error cm | median | x full | hidden marked | visible marked | pairs warned (any) | "
          "degenerate | may be wrong | right warned | reached by the map | by target_to_source | s / pair |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, values in rows.items():
        col = {key: np.array([v.get(key, np.nan) for v in values], dtype=float) for key in values[0] | values[-1]}
        err = col["error_cm"]
        cut = "whole_cm" in col
        ratio = f"{err.mean() / col['whole_cm'].mean():.2f}" if cut else ""
        hidden = f"{100 * np.nanmean(col['hidden_marked']):.0f}%" if cut else ""
        visible = f"{100 * np.nanmean(col['visible_marked']):.0f}%" if cut else ""
        right = err < RIGHT
        print(f"| {name} | {err.mean():.2f} | {np.median(err):.2f} | {ratio} | {hidden} | {visible} | "
              f"{int(col['any_warning'].sum())} | {int(col['degenerate'].sum())} | {int(col['doubt'].sum())} | "
              f"{int(col['doubt'][right].sum())} of {int(right.sum())} | {100 * col['reached'].mean():.0f}% | "
              f"{100 * col['back'].mean():.0f}% | {col['seconds'].mean():.1f} |")
    print("\nreached: distinct vertices (points) the map hits, as a share of the smaller of the two shapes")


def _row(result, src_v: np.ndarray, tgt_v: np.ndarray, target_verts: np.ndarray, source: tuple,
         kept: np.ndarray | None, seconds: float) -> dict:
    """One pair's numbers for one row (errors at the source's original vertices; a cut's on the visible part)."""
    correspondence = result.correspondence[:len(src_v)]
    visible = getattr(result, "visible", None)
    marked = np.zeros(len(src_v), dtype=bool) if visible is None else ~np.asarray(visible)[:len(src_v)]
    if kept is None:
        positions = target_verts[correspondence]
        per_vertex = np.linalg.norm(positions - tgt_v, axis=1)
        row = {"error_cm": 100 * float(per_vertex.mean())}
    else:  # the clean position of the target vertex each cut vertex was cut from
        seen = np.zeros(len(tgt_v), dtype=bool)
        seen[kept] = True  # source vertex k's true vertex is target vertex k
        per_vertex = np.linalg.norm(tgt_v[kept[np.maximum(correspondence, 0)]] - tgt_v, axis=1)
        row = {"error_cm": 100 * float(per_vertex[np.flatnonzero(seen)].mean()),
               "hidden_marked": float(marked[~seen].mean()) if (~seen).any() else np.nan,
               "visible_marked": float(marked[seen].mean()), "visible_rows": np.flatnonzero(seen)}
    warnings = result.report["warnings"]
    both = min(len(source[0]), len(target_verts))
    row.update({"per_vertex": per_vertex, "degenerate": any("degenerate" in w for w in warnings),
                "doubt": any("may be wrong" in w for w in warnings), "any_warning": len(warnings) > 0,
                "reached": len(np.unique(result.correspondence)) / both,
                "back": len(np.unique(result.target_to_source)) / both, "seconds": seconds})
    return row


if __name__ == "__main__":
    main()
