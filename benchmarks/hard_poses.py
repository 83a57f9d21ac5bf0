"""Hard poses: `ud2e match`'s default route on held-out synthetic pairs with a body in a hard pose (arms raised,
crouching, kneeling, sitting, lying), both shapes in random 3D orientations; errors and warnings as a table.

Pairs: `--pairs` seeded ordered pairs of a `ud2e synth --poses mixed|hard` set with at least one hard body
(`judge_calibration.hard_pairs`), each shape turned by a random SO(3) rotation seeded by [seed, i, j]. Error:
the mean distance (cm) between the predicted and the true target vertex over the body model's vertices
(`gt_index`). Table: per pose kind of the pair's hard body (and all), the pairs, mean, median, above 10 cm,
and the right (< 5 cm) and wrong (> 10 cm) maps warned "may be wrong".

    ud2e synth --n 200 --seed 1 --poses mixed --out SYNTH_HARD_TEST   # held out: seed 1 is never trained on
    .venv/bin/python benchmarks/hard_poses.py --data SYNTH_HARD_TEST [--pairs 100] [--seed 0] [--json OUT]
        [--threads 1] [--checkpoint CKPT]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from judge_calibration import error_of, hard_pairs, pose_of
from ud2e.data.synthetic import SyntheticHumans
from ud2e.mesh.principal_axes import random_rotations

DOUBT = "the map may be wrong"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a ud2e synth folder made with --poses mixed or hard")
    parser.add_argument("--pairs", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from ud2e.match import Matcher, MatchOptions, default_checkpoint

    data = SyntheticHumans(args.data)
    matcher = Matcher.from_checkpoint(args.checkpoint or default_checkpoint())
    records = []
    for i, j in hard_pairs(data, args.pairs, args.seed):
        a, b = data[i], data[j]
        rotations = random_rotations(np.random.default_rng([args.seed, i, j]), 2)
        clock = time.perf_counter()
        result = matcher.match((np.asarray(a.verts, dtype=np.float64) @ rotations[0].T, a.faces),
                               (np.asarray(b.verts, dtype=np.float64) @ rotations[1].T, b.faces),
                               MatchOptions(picture=False))
        seconds = time.perf_counter() - clock
        poses = [pose_of(data, i), pose_of(data, j)]
        records.append({"pair": [int(i), int(j)], "poses": poses, "error_cm": error_of(data, "synth", i, j,
                                                                                      result.correspondence),
                        "warned": any(DOUBT in w for w in result.report["warnings"]),
                        "warnings": result.report["warnings"], "seconds": seconds,
                        "seed": result.report["frame"].get("seed")})
        print(f"{i:03d} -> {j:03d} {poses}: {records[-1]['error_cm']:.2f} cm, warned {records[-1]['warned']}",
              flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps({"args": vars(args), "pairs": records}, indent=1))
    print(f"\n{args.data}, {len(records)} pairs with a hard pose, both shapes in random orientations, torch threads "
          f"{args.threads}\n")
    print("| hard pose | pairs | mean cm | median | above 10 cm | right warned | wrong warned | s / pair |\n"
          "|---|---|---|---|---|---|---|---|")
    kinds = sorted({p for r in records for p in r["poses"] if p in ("arms_up", "crouch", "kneel", "sit", "lie")})
    for kind in [*kinds, "all"]:
        rows = [r for r in records if kind == "all" or kind in r["poses"]]
        err = np.array([r["error_cm"] for r in rows])
        warned = np.array([r["warned"] for r in rows])
        print(f"| {kind} | {len(rows)} | {err.mean():.2f} | {np.median(err):.2f} | {int((err > 10).sum())} | "
              f"{int(warned[err < 5].sum())} of {int((err < 5).sum())} | {int(warned[err > 10].sum())} of "
              f"{int((err > 10).sum())} | {np.mean([r['seconds'] for r in rows]):.2f} |")


if __name__ == "__main__":
    main()
