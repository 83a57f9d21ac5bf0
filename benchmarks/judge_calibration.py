"""Every candidate of `ud2e match` routed and scored against the truth: what the judge has to tell apart.

For each pair, every candidate (frames x seeds, `ud2e.match.candidates`) goes through the whole route (the
shortlist is widened to all of them), and the JSON records per candidate the screen's signals, the routed
map's signals (orientation score, ARAP residual), the judge's score and the map's true error. The table:
how often the judge keeps the best candidate, how often a candidate within 1 cm (synthetic) or geodesic 1
(FAUST) of the best, and the mean error of the kept against the best candidate's (the oracle).

Synthetic pairs (the calibration data): `--data synth:DIR` with true maps through `gt_index` (cm); FAUST and
FAUST_r only to check (never to tune): `--data faust|faust_r`, geodesic x100.

    .venv/bin/python benchmarks/judge_calibration.py --data synth:DIR [--pairs 100] [--seed 0]
        [--rotate target|both|none] [--hard] [--json OUT] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

import ud2e.match.matcher as matcher_module
from ud2e.data.pairs import sample_pairs
from ud2e.data.spec import open_dataset
from ud2e.mesh.principal_axes import random_rotations

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def hard_pairs(data, count: int, seed: int) -> list[tuple[int, int]]:
    """`count` seeded ordered pairs of a synthetic set with at least one body in a hard pose (`ud2e synth
    --poses hard|mixed`: arms raised, crouching, kneeling, sitting, lying)."""
    hard = {int(r["index"]) for r in data.index["samples"] if r.get("pose_mode") == "hard"}
    if not hard:
        raise SystemExit(f"{data.root} holds no hard pose: make it with ud2e synth --poses mixed or hard")
    rng, pairs = np.random.default_rng(seed), []
    while len(pairs) < count:
        i, j = (int(x) for x in rng.choice(len(data), size=2, replace=False))
        if (i in hard or j in hard) and (i, j) not in pairs:
            pairs.append((i, j))
    return pairs


def pose_of(data, index: int) -> str:
    record = data.index["samples"][index]
    return record.get("pose_kind") or record.get("pose_mode", "")


def error_of(data, kind: str, i: int, j: int, correspondence: np.ndarray) -> float:
    a, b = data[i], data[j]
    if kind == "synth":
        src_rows, tgt_rows = np.asarray(a.gt_index), np.asarray(b.gt_index)
        return 100 * float(np.linalg.norm(b.verts[correspondence[src_rows]] - b.verts[tgt_rows], axis=1).mean())
    from doubt_warning import geodesic_error

    return geodesic_error(data, i, j, correspondence)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="synth:DIR, faust or faust_r")
    parser.add_argument("--pairs", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rotate", choices=("none", "target", "both"), default="target")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--json", default=None)
    parser.add_argument("--hard", action="store_true", help="only pairs with a body in a hard pose (synthetic)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from ud2e.match import Matcher, MatchOptions, default_checkpoint

    if args.data in ("faust", "faust_r"):
        kind = args.data
        data = open_dataset(f"faust:{SHARED / 'faust'}" if kind == "faust" else f"faust_r:{SHARED / 'faust_r'}")
    else:
        kind, data = "synth", open_dataset(args.data)
    matcher = Matcher.from_checkpoint(args.checkpoint or default_checkpoint())
    routed: list = []
    original_try = matcher_module.Matcher._candidate_try

    def recording_try(self, candidate, *rest):
        outcome = original_try(self, candidate, *rest)
        routed.append((candidate, outcome))
        return outcome

    matcher_module.Matcher._candidate_try = recording_try
    matcher_module.shortlist = lambda candidates, scores, unsure=False: list(range(len(scores)))  # every candidate through the route
    matcher_module.settled = lambda *args, **kwargs: False
    records = []
    pairs = hard_pairs(data, args.pairs, args.seed) if args.hard else sample_pairs(len(data), args.pairs, args.seed)
    for i, j in pairs:
        a, b = data[i], data[j]
        rotations = random_rotations(np.random.default_rng([args.seed, i, j]), 2)
        src = (np.asarray(a.verts, dtype=np.float64) @ (rotations[0].T if args.rotate == "both" else np.eye(3)), a.faces)
        tgt = (np.asarray(b.verts, dtype=np.float64) @ (rotations[1].T if args.rotate != "none" else np.eye(3)), b.faces)
        routed.clear()
        result = matcher.match(src, tgt, MatchOptions(picture=False))
        rows = result.report["frame"]["candidates"]
        errors = {c.key: error_of(data, kind, i, j, t.route.correspondence) for c, t in routed}
        for row in rows:
            row["error"] = errors.get((row["source_frame"], row["target_frame"], row["seed"]))
        kept = error_of(data, kind, i, j, result.correspondence)
        records.append({"pair": [int(i), int(j)], "kept_error": kept, "candidates": rows,
                        "poses": [pose_of(data, i), pose_of(data, j)] if kind == "synth" else None})
        best = min(e for e in errors.values())
        print(f"{i:03d} -> {j:03d}: kept {kept:.2f}, best {best:.2f}, {len(rows)} candidates", flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps({"args": vars(args), "pairs": records}, indent=1))
    kept = np.array([r["kept_error"] for r in records])
    best = np.array([min(c["error"] for c in r["candidates"] if c["error"] is not None) for r in records])
    tolerance = 1.0
    print(f"\n{args.data}, {len(records)} pairs, rotate {args.rotate}\n")
    print("| pairs | kept mean | oracle mean | kept = best | within 1 of best | kept above 10 | oracle above 10 |\n"
          "|---|---|---|---|---|---|---|")
    print(f"| {len(kept)} | {kept.mean():.2f} | {best.mean():.2f} | {int(np.sum(kept <= best + 1e-9))} | "
          f"{int(np.sum(kept <= best + tolerance))} | {int(np.sum(kept > 10))} | {int(np.sum(best > 10))} |")


if __name__ == "__main__":
    main()
