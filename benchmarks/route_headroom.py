"""Where the default route loses accuracy: its spectral stage seeded by the true map, by the true map blurred, and
by today's seed (the network's deformation), beside pyFM's ZoomOut from the same seeds, as one table.

Seeds (each a target -> source map, as the route's seed is):
- true: the ground truth, filled to every target vertex by its nearest ground-truth vertex (FAUST_r: the .vts
  rows; synthetic bodies: the template vertices each decimation kept);
- true + R cm: each target vertex's true source position moved by Gaussian noise (mean length R) and read back
  as the nearest source vertex;
- network: the bundled network's deformation alone (`MatchOptions(spectral_k=0)`), each target vertex's nearest
  deformed source vertex.
Stages from each seed (the map read from source to target at every vertex):
- seed: the seed itself, as a source -> target map (each source vertex's nearest target vertex under it);
- ZoomOut K (`ud2e.mesh.zoomout.refine_map_spectrally`, the route's own, 1000 samples, step 2, no anchor):
  at K 70 (the route's) and at `--high-k`;
- ZoomOut 70, anchored: the same with the route's anchor (ANCHOR_WEIGHT) to a position field: the true target
  positions for the true seeds, the deformed source for the network's;
- pyFM ZoomOut 20 -> 70 (`pyFM.refine.zoomout.mesh_zoomout_refine_p2p`, step 5, 3000 samples, its own bases);
- the default route (`ud2e match` as it is; for the network's seed only, which is the one it starts from).
Error: mean geodesic distance on the target between the predicted and the true vertex (FAUST_r: over the .vts
rows; synthetic: over the ground-truth rows), over sqrt(area), x100.

    .venv/bin/python benchmarks/route_headroom.py [--pairs 10] [--data faust_r | --data synth:runs/synth_test]

Needs ../shared/data/faust_r for FAUST_r (research use only; read in place) and `pip install pyfmaps`.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from ud2e.data.datasets import FaustRemeshed
from ud2e.data.pairs import sample_pairs
from ud2e.data.spec import open_dataset
from ud2e.match import Matcher, MatchOptions, default_checkpoint
from ud2e.mesh.geodesic import normalized_pair_distances
from ud2e.mesh.zoomout import ANCHOR_WEIGHT, refine_map_spectrally

FAUST_R = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "faust_r"
BLURS = (2.0, 5.0)  # cm of the blurred seeds
ROUTE_K, ROUTE_SAMPLES, ROUTE_STEP = 70, 1000, 2


def shapes(spec: str):
    """(dataset, loader): loader(i) -> (verts float64, faces, ground-truth rows: row k of two shapes is one body
    point)."""
    data = FaustRemeshed(FAUST_R) if spec == "faust_r" else open_dataset(spec)

    def load(i: int) -> tuple:
        shape = data[i]
        return np.asarray(shape.verts, dtype=np.float64), np.asarray(shape.faces), np.asarray(shape.gt_index)
    return data, load


def true_map(src: tuple, tgt: tuple) -> tuple[np.ndarray, np.ndarray]:
    """The true target -> source map at every target vertex (each target vertex takes its nearest ground-truth
    row), and each source vertex's true target position (likewise)."""
    rows_t, rows_s = tgt[2], src[2]
    t2s = rows_s[cKDTree(tgt[0][rows_t]).query(tgt[0])[1]]
    positions = tgt[0][rows_t[cKDTree(src[0][rows_s]).query(src[0])[1]]]
    return t2s, positions


def blurred(src_verts: np.ndarray, t2s: np.ndarray, cm: float, units: float, rng: np.random.Generator) -> np.ndarray:
    """The map moved on the source by Gaussian noise whose mean length is `cm` (units: metres per shape unit)."""
    sigma = cm / 100.0 / units / np.sqrt(8.0 / np.pi)
    moved = src_verts[t2s] + rng.normal(scale=sigma, size=(len(t2s), 3))
    return cKDTree(src_verts).query(moved)[1]


def to_source_map(src_verts: np.ndarray, t2s: np.ndarray) -> np.ndarray:
    """A target -> source map read the other way: each source vertex takes the target vertex mapped nearest it."""
    return cKDTree(src_verts[t2s]).query(src_verts)[1]


def pyfm_meshes(src: tuple, tgt: tuple) -> tuple:
    """pyFM's meshes of a pair with their own Laplace-Beltrami bases (80 eigenfunctions, intrinsic)."""
    from pyFM.mesh import TriMesh

    return (TriMesh(tgt[0], tgt[1]).process(k=80, intrinsic=True),
            TriMesh(src[0], src[1]).process(k=80, intrinsic=True))


def pyfm_zoomout(meshes: tuple, src: tuple, tgt: tuple, t2s: np.ndarray) -> np.ndarray:
    """pyFM's ZoomOut 20 -> 70 from the seed; for every source vertex, a target vertex."""
    from pyFM.refine.zoomout import mesh_zoomout_refine_p2p

    # pyFM's p2p_21 maps mesh2 -> mesh1: mesh1 the target, mesh2 the source, the seed read source -> target.
    _, s2t = mesh_zoomout_refine_p2p(to_source_map(src[0], t2s), *meshes, 20, nit=10, step=5,
                                     subsample=3000, return_p2p=True, verbose=False)
    return np.asarray(s2t)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data", default="faust_r", help="faust_r, or a dataset spec of bodies in one topology")
    parser.add_argument("--high-k", type=int, default=150)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--skip-pyfm", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data, load = shapes(args.data)
    matcher = Matcher.from_checkpoint(default_checkpoint())
    pairs = sample_pairs(len(data), args.pairs, args.seed)
    table: dict[tuple[str, str], list[float]] = {}
    clock = time.perf_counter()
    for i, j in pairs:
        src, tgt = load(i), load(j)
        rows_s, rows_t = src[2], tgt[2]

        t2s, positions = true_map(src, tgt)
        units = 1.0 if args.data != "faust_r" else 1.7 / np.ptp(tgt[0], axis=0).max()  # FAUST_r: about 1 unit tall
        rng = np.random.default_rng([args.seed, i, j])
        network = matcher.match((src[0], src[1]), (tgt[0], tgt[1]), MatchOptions(picture=False, spectral_k=0))
        seeds = {"true": (t2s, positions)}
        seeds.update({f"true + {cm:g} cm": (blurred(src[0], t2s, cm, units, rng), positions) for cm in BLURS})
        seeds["network"] = (cKDTree(network.deformed).query(tgt[0])[1], network.deformed)  # the route's seed
        meshes = None if args.skip_pyfm else pyfm_meshes(src, tgt)
        reuse: dict[int, tuple] = {}  # K -> (bases, samples) of the pair, computed by the first seed's ZoomOut

        def zoomout(seed: np.ndarray, k: int, field: np.ndarray | None = None) -> np.ndarray:
            bases, samples = reuse.get(k, (None, ROUTE_SAMPLES))
            refined = refine_map_spectrally(src[0], src[1], tgt[0], tgt[1], seed, k=k, samples=samples,
                                            step=ROUTE_STEP, anchor=field, anchor_weight=ANCHOR_WEIGHT,
                                            both_ways=False, bases=bases)
            reuse.setdefault(k, (refined.bases, refined.samples))
            return refined.source_to_target

        maps: dict[tuple[str, str], np.ndarray] = {}
        for name, (seed, field) in seeds.items():
            rows = {"seed": to_source_map(src[0], seed)}
            for k in (ROUTE_K, args.high_k):
                rows[f"ZoomOut {k}"] = zoomout(seed, k)
            rows[f"ZoomOut {ROUTE_K}, anchored"] = zoomout(seed, ROUTE_K, field)
            if meshes is not None:
                rows["pyFM ZoomOut 20 -> 70"] = pyfm_zoomout(meshes, src, tgt, seed)
            if name == "network":
                rows["the default route"] = matcher.match((src[0], src[1]), (tgt[0], tgt[1]),
                                                          MatchOptions(picture=False)).correspondence
            maps.update({(name, stage): s2t for stage, s2t in rows.items()})
        # every map's error in one call: the geodesic solver of the target is built once
        geo, _ = normalized_pair_distances(tgt[0], tgt[1], rows_t, np.stack([m[rows_s] for m in maps.values()]))
        for key, row in zip(maps, geo):
            table.setdefault(key, []).append(100 * float(np.mean(row)))
        print(f"pair {i:03d} -> {j:03d}: " + ", ".join(f"{n}/{s} {v[-1]:.2f}" for (n, s), v in table.items()
                                                       if s in ("seed", f"ZoomOut {ROUTE_K}")), flush=True)
    stages = list(dict.fromkeys(stage for _, stage in table))
    names = list(dict.fromkeys(name for name, _ in table))
    print(f"\n{args.data}, {len(pairs)} seeded pairs (seed {args.seed}), geodesic error x100 (mean over pairs), "
          f"{time.perf_counter() - clock:.0f} s in all, torch threads {args.threads}\n")
    print("| seed | " + " | ".join(stages) + " |\n|---|" + "---|" * len(stages))
    for name in names:
        print(f"| {name} | " + " | ".join(f"{np.mean(table[(name, s)]):.2f}" if (name, s) in table else ""
                                          for s in stages) + " |")


if __name__ == "__main__":
    main()
