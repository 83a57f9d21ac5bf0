"""When `ud2e match` tries several frames for an input, and how well its judge picks among them, as two tables.

1. Confidence: the bundled frame estimator on held-out synthetic bodies (canonical by construction), each in
   `--rotations` seeded random rotations: the share of estimates below each confidence threshold, and how
   many of those more than 45 degrees off fall below it (`ud2e.match.frames.FRAME_SURE` is the threshold the
   matcher tries alternatives below).
2. The judge: held-out synthetic pairs with the target turned by 0, 90, 180 and 270 degrees about the vertical
   and matched in the given frame by the default route; the route's ARAP residual after the refit (the
   matcher's criterion, `ud2e.match.frames.best_try`) picks one turn per pair. Counted: pairs where the
   picked turn's map error is within 1 cm of the best turn's, and pairs where 0 degrees beats 180 (front and
   back). Map error: mean distance (cm) between the target vertex the map gives each ground-truth row and the
   true one.

    .venv/bin/python benchmarks/frame_tries.py --data SYNTH_TEST [--pairs 48] [--rotations 3] [--seed 7]

SYNTH_TEST: `ud2e synth --n 200 --seed 1` (never trained on).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from ud2e.core.frame_estimator import FrameEstimator
from ud2e.data.pairs import sample_pairs
from ud2e.data.spec import open_dataset
from ud2e.match import Matcher, MatchOptions, default_checkpoint
from ud2e.mesh.frame import yaw_rotation
from ud2e.mesh.principal_axes import random_rotations, rotation_angle

TURNS = (0.0, 90.0, 180.0, 270.0)
THRESHOLDS = (0.5, 0.7, 0.9, 0.95)


def confidence_table(data, rotations: int, seed: int) -> str:
    estimator = FrameEstimator.from_file()
    rng = np.random.default_rng(seed)
    confidence, error = [], []
    for i in range(len(data)):
        body = data[i]
        for rot in random_rotations(rng, rotations):
            estimate = estimator.estimate(np.asarray(body.verts, dtype=np.float64) @ rot.T, body.faces)
            confidence.append(estimate.confidence)
            error.append(rotation_angle(estimate.rotation, rot.T))
    confidence, error = np.array(confidence), np.array(error)
    wrong = error > 45
    lines = [f"{len(error)} estimates ({len(data)} bodies x {rotations} rotations), {int(wrong.sum())} more than 45 "
             "degrees off\n", "| confidence below | share of estimates | of those more than 45 degrees off |",
             "|---|---|---|"]
    for t in THRESHOLDS:
        below = confidence < t
        lines.append(f"| {t:g} | {100 * below.mean():.1f}% | {int(below[wrong].sum())} of {int(wrong.sum())} |")
    return "\n".join(lines)


def judge_table(data, pairs: int, seed: int) -> str:
    matcher = Matcher.from_checkpoint(default_checkpoint())
    picked_ok = front_ok = 0
    chosen = sample_pairs(len(data), pairs, seed)
    for i, j in chosen:
        a, b = data[i], data[j]
        rows = []
        for turn in TURNS:
            verts = np.asarray(b.verts, dtype=np.float64) @ yaw_rotation(turn).T
            result = matcher.match((a.verts, a.faces), (verts, b.faces), MatchOptions(picture=False, frame="given"))
            wrong = b.verts[result.correspondence[a.gt_index]] - b.verts[b.gt_index]
            rows.append((100 * float(np.linalg.norm(wrong, axis=1).mean()), result.report["fit"]["arap_after"]))
        errors, residuals = np.array(rows).T
        picked = int(np.argmin(residuals))
        picked_ok += errors[picked] <= errors.min() + 1.0
        front_ok += residuals[0] < residuals[2]
        print(f"pair {i} -> {j}: errors {np.round(errors, 1).tolist()} cm, picked {TURNS[picked]:g}", flush=True)
    return ("| pairs | picked turn within 1 cm of the best turn | 0 degrees judged better than 180 |\n|---|---|---|\n"
            f"| {len(chosen)} | {picked_ok} | {front_ok} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="held-out synthetic bodies (ud2e synth --seed 1)")
    parser.add_argument("--pairs", type=int, default=48)
    parser.add_argument("--rotations", type=int, default=3)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = open_dataset(args.data)
    clock = time.perf_counter()
    confidence = confidence_table(data, args.rotations, args.seed)
    judge = judge_table(data, args.pairs, args.seed)
    print(f"\n{args.data}, seed {args.seed}, {time.perf_counter() - clock:.0f} s\n\n{confidence}\n\n{judge}")


if __name__ == "__main__":
    main()
