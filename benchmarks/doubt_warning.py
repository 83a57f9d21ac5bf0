"""How well the doubt warning ("the map may be wrong") tells wrong maps from right ones on FAUST, as a table.

Populations: the README's FAUST pairs (35 inter pairs: the four draws) and FAUST_r pairs (40, seed 0), matched
by the default route (frames estimated), and their turned variants: the target turned by 90 and by 180
degrees about the vertical and matched in the given frame (`--frame given`), which makes wrong maps. For each
match: the geodesic error x100 (as in `faust_matching.py` / `faust_r_matching.py`), whether the warning
fired, and the route's signals (orientation score, ARAP residual after the refit, Chamfer after, the given
frames' check) in the JSON. The table: per population, the pairs above 10 and how many of them were warned;
the pairs below 5 and how many of them were warned.

    .venv/bin/python benchmarks/doubt_warning.py --data faust|faust_r [--json OUT] [--threads 1]

Needs ../shared/data (research use only; read in place).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from ud2e.data.datasets import FaustRegistrations, FaustRemeshed
from ud2e.data.pairs import sample_pairs
from ud2e.match import Matcher, MatchOptions, default_checkpoint
from ud2e.mesh.frame import yaw_rotation
from ud2e.mesh.geodesic import normalized_pair_distances

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
FAUST_DRAWS = ((10, 0), (5, 0), (10, 1), (10, 2))  # the README's 35 pairs
VARIANTS = {"default route": (0.0, "estimate"), "target turned 90, given frame": (90.0, "given"),
            "target turned 180, given frame": (180.0, "given")}
DOUBT = "the map may be wrong"


def pairs_of(name: str):
    if name == "faust":
        data = FaustRegistrations(SHARED / "faust" / "registrations")
        subjects = [data.subject(i) for i in range(len(data))]
        pairs = []
        for count, seed in FAUST_DRAWS:
            pairs += [p for p in sample_pairs(len(data), count, seed, subjects=subjects, kind="inter") if p not in pairs]
        return data, pairs
    data = FaustRemeshed(SHARED / "faust_r")
    return data, sample_pairs(len(data), 40, 0)


def geodesic_error(data, i: int, j: int, correspondence: np.ndarray, rows: int = 500) -> float:
    a, b = data[i], data[j]
    if a.gt_index is None or len(a.verts) == len(b.verts) == 6890:  # registrations: vertex k <-> vertex k
        truth = np.arange(len(a.verts))
        pick = np.random.default_rng([0, i, j]).choice(len(truth), size=rows, replace=False)
        src_rows, tgt_rows = pick, truth[pick]
    else:
        src_rows, tgt_rows = a.gt_index, b.gt_index
    geo, _ = normalized_pair_distances(b.verts, b.faces, correspondence[src_rows], tgt_rows)
    return 100 * float(np.mean(geo))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", choices=("faust", "faust_r"), required=True)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default=None, help="write every match's error, warning and signals here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data, pairs = pairs_of(args.data)
    matcher = Matcher.from_checkpoint(default_checkpoint())
    records = []
    for i, j in pairs:
        b = data[j]
        for name, (turn, frame) in VARIANTS.items():
            target = (np.asarray(b.verts, dtype=np.float64) @ yaw_rotation(turn).T, b.faces)
            result = matcher.match(data.path(i), target, MatchOptions(picture=False, frame=frame))
            report = result.report
            records.append({
                "pair": [int(i), int(j)], "variant": name, "geodesic_x100": geodesic_error(data, i, j, result.correspondence),
                "warned": any(DOUBT in w for w in report["warnings"]),
                "orientation_score": report.get("spectral", {}).get("orientation_score"),
                "arap_after": report.get("fit", {}).get("arap_after"), "chamfer_after": report["chamfer"]["after"],
                "unit_scale": report["units"]["target_scale"], "given_check": report["frame"].get("given_check")})
            print(f"{i:03d} -> {j:03d} {name}: {records[-1]['geodesic_x100']:.2f}, warned {records[-1]['warned']}",
                  flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps(records, indent=1))
    print(f"\n{args.data}, {len(pairs)} pairs, the bundled model\n")
    print("| population | pairs | above 10 | of them warned | below 5 | of them warned |\n|---|---|---|---|---|---|")
    for name in [*VARIANTS, "all"]:
        rows = [r for r in records if name == "all" or r["variant"] == name]
        err = np.array([r["geodesic_x100"] for r in rows])
        warned = np.array([r["warned"] for r in rows])
        print(f"| {name} | {len(rows)} | {int((err > 10).sum())} | {int(warned[err > 10].sum())} | "
              f"{int((err < 5).sum())} | {int(warned[err < 5].sum())} |")


if __name__ == "__main__":
    main()
