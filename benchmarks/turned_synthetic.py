"""Held-out synthetic pairs with the target turned about the vertical: ud2e's routes as a table.

The bodies come from our own body model (`ud2e synth`, a seed the bundled model never trained on), each
decimated on its own, so vertex k of two bodies are unrelated points: errors go through the ground-truth rows
(`Shape.gt_index`, row k the same body point on every shape). Rows, per turn of the target (degrees about +Y,
`ud2e.mesh.frame.yaw_rotation`):
- ud2e --network-only: `Matcher.match` with the network alone;
- ud2e (default route): ZoomOut anchored to the deformation, the deformation refitted to it;
- ud2e --turns 4: the target's turn searched first (`MatchOptions.turns`).
C_De: mean distance (cm) between the target point a source row is mapped to and the true one; geo: the same
as geodesic distance on the target / sqrt(area) x100, on 300 seeded rows per pair.

    ud2e synth --n 40 --seed 1 --out synth_test
    python benchmarks/turned_synthetic.py --data synth_test [--pairs 8] [--seed 11] [--turns-deg 0 90] [--threads 2]

Pairs: seeded random ordered pairs of distinct bodies (numpy default_rng(seed)).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ud2e.core.metrics import deformation_error
from ud2e.data.spec import open_dataset
from ud2e.match import Matcher, MatchOptions, default_checkpoint
from ud2e.mesh.frame import yaw_rotation
from ud2e.mesh.geodesic import normalized_pair_distances

GEO_ROWS = 300
LIMB_SWAP = 20.0  # a pair above this C_De (cm) has swapped or lost a limb
ROUTES = {"ud2e --network-only": {"spectral_k": 0}, "ud2e (default route)": {}, "ud2e --turns 4": {"turns": 4}}


def seeded_pairs(count: int, num_shapes: int, seed: int) -> list[tuple[int, int]]:
    rng = np.random.default_rng(seed)
    return [tuple(int(x) for x in rng.choice(num_shapes, 2, replace=False)) for _ in range(count)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a synth directory with ground truth (ud2e synth)")
    parser.add_argument("--pairs", type=int, default=8)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--turns-deg", type=float, nargs="+", default=[0.0, 90.0])
    parser.add_argument("--checkpoint", type=Path, default=None, help="default: the bundled model")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = open_dataset(f"synth:{args.data}")
    matcher = Matcher.from_checkpoint(args.checkpoint or default_checkpoint())
    results: dict[tuple[float, str], list[tuple[float, float]]] = {}
    for i, j in seeded_pairs(args.pairs, len(data), args.seed):
        src, tgt = data[i], data[j]
        rows = np.random.default_rng([i, j]).choice(len(tgt.gt_index), GEO_ROWS, replace=False)
        for turn in args.turns_deg:
            turned = tgt.verts.astype(np.float64) @ yaw_rotation(turn).T
            line = []
            for name, options in ROUTES.items():
                result = matcher.match((src.verts.astype(np.float64), src.faces), (turned, tgt.faces),
                                       MatchOptions(picture=False, **options))
                mapped_verts = tgt.verts[result.correspondence]  # C_De of the map: each source vertex at its match
                cm = 100 * deformation_error(mapped_verts, tgt.verts, src.gt_index, tgt.gt_index)
                mapped = result.correspondence[src.gt_index[rows]]
                geo = 100 * normalized_pair_distances(tgt.verts, tgt.faces, mapped, tgt.gt_index[rows])[0].mean()
                results.setdefault((turn, name), []).append((cm, geo))
                line.append(f"{name} {cm:.1f}")
            print(f"pair {i:03d} -> {j:03d}, turned {turn:g}: " + ", ".join(line), flush=True)
    print(f"\n{args.pairs} pairs of {args.data}, seed {args.seed}; C_De in cm, geo = geodesic / sqrt(area) x100\n")
    print("| turn (deg) | method | C_De mean | C_De median | pairs above 20 cm | geo mean |")
    print("|---|---|---|---|---|---|")
    for (turn, name), values in results.items():
        cm, geo = np.array(values).T
        print(f"| {turn:g} | {name} | {cm.mean():.2f} | {np.median(cm):.2f} | {int((cm > LIMB_SWAP).sum())} | "
              f"{geo.mean():.2f} |")


if __name__ == "__main__":
    main()
