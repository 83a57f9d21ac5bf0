"""Correspondence quality and time on remeshed FAUST (FAUST_r): ud2e's routes against ZoomOut from WKS, as a table.

Every shape has its own connectivity (about 5000 vertices), so no method can lean on a shared topology. Rows,
all run and timed in the same process, one pair after another:
- identity: the source centred on the target, nearest target vertex;
- ud2e --network-only: `Matcher.match` with the network alone;
- ud2e (default route): its map refined by ZoomOut anchored to the deformation (`ud2e.mesh.zoomout`), the
  deformation refitted to it, pulled onto the surface and the map read from it (the dense step);
  `--without-dense` adds the same route with `--surface-rounds 0` (the map read from the functional map); `--spectral K` adds a row with K eigenfunctions; `--untrained` adds the default
  route seeded by an untrained network of the same config (its deformation is the identity), to measure what
  the trained network adds to the route;
- WKS + ZoomOut (pyFM): the `pyfmaps` package's functional map from WKS descriptors (100 of them, every 5th
  kept, 50 eigenfunctions, w_descr 1, w_lap 1e-2, w_dcomm 1e-1, no orientation term), refined by its
  ZoomOut to 150 eigenfunctions on 3000 samples: an intrinsic method with no network.
Error: the literature's, mean geodesic distance on the target between the predicted and the true vertex over
the 5000 ground-truth rows of the .vts files, divided by sqrt(area) of the target, x100. Seconds: the whole
call, from the two files to the map (ud2e: loading, decimation, network, refinement).

    python benchmarks/faust_r_matching.py [--pairs 40] [--seed 0] [--spectral K] [--threads 2] [--skip-pyfm]
        [--default-only] [--without-dense]

Needs ../shared/data/faust_r (research use only; read in place); the pyFM row needs `pip install pyfmaps`.
Pairs: seeded ordered pairs of distinct shapes among 000-079 (`ud2e.data.pairs.sample_pairs`).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from ud2e.data.datasets import FaustRemeshed
from ud2e.data.pairs import sample_pairs
from ud2e.mesh.geodesic import normalized_pair_distances
from ud2e.mesh.principal_axes import random_rotations

FAUST_R = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "faust_r"
LIMB_SWAP = 20.0  # a pair above this error has swapped or lost a limb


def load_shape(data: FaustRemeshed, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(verts float64, faces, ground-truth rows) of shape `index`."""
    shape = data[index]
    return shape.verts.astype(np.float64), shape.faces, shape.gt_index


def wks_zoomout(src: tuple, tgt: tuple) -> np.ndarray:
    """pyFM's WKS functional map refined by ZoomOut: for every source vertex, a target vertex."""
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh

    # pyFM maps mesh2 -> mesh1 pointwise, so the target is its mesh1.
    model = FunctionalMapping(TriMesh(tgt[0], tgt[1]), TriMesh(src[0], src[1]))
    model.preprocess(n_descr=100, descr_type="WKS", subsample_step=5, k_process=150)
    model.fit(K=(50, 50), w_descr=1.0, w_lap=1e-2, w_dcomm=1e-1, w_orient=0.0)
    refined = model.zoomout_refine(nit=10, step=10, subsample=3000)
    return np.asarray(model.get_p2p(FM=refined), dtype=np.int64)


def rotated_inputs(paths: tuple, shapes: tuple, rotate: str, seed: list[int]) -> tuple:
    """The pair as ud2e reads it: the two files, or with `rotate` ("target", "both") the target (and the
    source) as arrays in a random 3D orientation seeded by `seed` (the maps' indices are unchanged)."""
    if rotate == "none":
        return paths
    src_rot, tgt_rot = random_rotations(np.random.default_rng(seed), 2)
    (src_verts, src_faces, _), (tgt_verts, tgt_faces, _) = shapes
    target = (tgt_verts @ tgt_rot.T, tgt_faces)
    return ((src_verts @ src_rot.T, src_faces) if rotate == "both" else paths[0]), target


def summary(errors: np.ndarray) -> str:
    return (f"{errors.mean():.2f} | {np.median(errors):.2f} | {errors.max():.2f} | "
            f"{int((errors > LIMB_SWAP).sum())}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--spectral", type=int, default=0, help="K of an extra `--spectral K` ud2e row (0: none)")
    parser.add_argument("--turns", type=int, default=1, help="N of an extra `--turns N` ud2e row (1: none)")
    parser.add_argument("--skip-pyfm", action="store_true", help="leave out the WKS + ZoomOut row")
    parser.add_argument("--frame-estimate", action="store_true", help="add a `ud2e --frame estimate` row")
    parser.add_argument("--untrained", action="store_true",
                        help="add the default route seeded by an untrained network of the checkpoint's config")
    parser.add_argument("--json", default=None, help="write the per-pair results here")
    parser.add_argument("--rotate", choices=("none", "target", "both"), default="none",
                        help="ud2e rows: match the target (or both shapes) in a seeded random 3D orientation per pair")
    parser.add_argument("--default-only", action="store_true", help="of the ud2e rows, only the default route")
    parser.add_argument("--without-dense", action="store_true",
                        help="add the default route without its dense step (`--surface-rounds 0`: the map read "
                             "from the functional map, as before the step), timed in the same run")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if not FAUST_R.exists():
        raise SystemExit(f"{FAUST_R} is absent: this benchmark needs FAUST_r")
    from ud2e.match import Matcher, MatchOptions, default_checkpoint

    matcher = Matcher.from_checkpoint(args.checkpoint or default_checkpoint())
    # FAUST_r is about 1 unit tall: the default units ("auto") bring each shape to the network's human size.
    variants = {"ud2e --network-only": MatchOptions(picture=False, spectral_k=0),
                "ud2e (default route)": MatchOptions(picture=False)}
    if args.spectral > 0:
        variants[f"ud2e --spectral {args.spectral}"] = MatchOptions(picture=False, spectral_k=args.spectral)
    if args.turns > 1:
        variants[f"ud2e --turns {args.turns}"] = MatchOptions(picture=False, turns=args.turns, frame="given")
    if args.frame_estimate:
        variants["ud2e --frame estimate"] = MatchOptions(picture=False, frame="estimate")
    if args.default_only:
        variants = {"ud2e (default route)": variants["ud2e (default route)"]}
    if args.without_dense:
        variants["ud2e --surface-rounds 0"] = MatchOptions(picture=False, surface_rounds=0)
    # one Matcher (one shape cache) per row, sharing the network: a row never reuses another row's shape work,
    # so rows are timed alike whatever their order
    matchers = {name: Matcher(matcher.model, matcher.config, matcher.checkpoint) for name in variants}
    if args.untrained:
        from ud2e.nn.model import UD2ENet

        torch.manual_seed(0)
        untrained = Matcher(UD2ENet(matcher.config.model).eval(), matcher.config)
        variants["ud2e (default route), untrained network"] = MatchOptions(picture=False)
        matchers["ud2e (default route), untrained network"] = untrained
    data = FaustRemeshed(FAUST_R)
    pairs = sample_pairs(len(data), args.pairs, args.seed)
    results: dict[str, list[tuple[float, float]]] = {}
    per_pair = []
    for i, j in pairs:
        src, tgt = load_shape(data, i), load_shape(data, j)
        clock = time.perf_counter()
        predictions = {"identity": (cKDTree(tgt[0]).query(src[0] - src[0].mean(0) + tgt[0].mean(0))[1],
                                    time.perf_counter() - clock)}
        inputs = rotated_inputs((data.path(i), data.path(j)), (src, tgt), args.rotate, [args.seed, i, j])
        for name, options in variants.items():
            clock = time.perf_counter()
            result = matchers[name].match(*inputs, options)
            predictions[name] = (result.correspondence, time.perf_counter() - clock)
        if not args.skip_pyfm:
            clock = time.perf_counter()
            predictions["WKS + ZoomOut (pyFM)"] = (wks_zoomout(src, tgt), time.perf_counter() - clock)
        line = {"pair": [i, j]}
        for name, (match, seconds) in predictions.items():
            geo, _ = normalized_pair_distances(tgt[0], tgt[1], match[src[2]], tgt[2])
            results.setdefault(name, []).append((100 * float(np.mean(geo)), seconds))
            line[name] = results[name][-1]
        per_pair.append(line)
        if args.json:
            Path(args.json).write_text(json.dumps({"args": vars(args), "pairs": per_pair}, indent=1))
        print(f"pair {i:03d} -> {j:03d}: " + ", ".join(f"{k} {v[-1][0]:.2f}" for k, v in results.items()), flush=True)
    print(f"\nFAUST_r, {len(pairs)} seeded pairs among 000-079 (seed {args.seed}), rotated: {args.rotate}, "
          f"torch threads {args.threads}, "
          f"OMP_NUM_THREADS {os.environ.get('OMP_NUM_THREADS', 'unset')}; every row timed in this run, load "
          f"average {os.getloadavg()[0]:.2f} at its end\n")
    header = f"| method | geodesic x100 mean | median | max | pairs above {LIMB_SWAP:.0f} | seconds per pair |"
    lines = [header, "|---|---|---|---|---|---|"] + [
        f"| {name} | {summary(np.array(rows)[:, 0])} | {np.array(rows)[:, 1].mean():.2f} |"
        for name, rows in results.items()]
    print("\n".join(lines))


if __name__ == "__main__":
    main()
