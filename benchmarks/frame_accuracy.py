"""Angular error and time of the canonical-frame estimator on shapes in seeded random 3D orientations, as a table.

Each shape is rotated by `--rotations` seeded uniform random rotations (SO(3)); the true answer is the
inverse of the applied rotation, relative to the file's own frame (FAUST registrations, FAUST_r: Y up,
facing +Z, except pose 8, which the files hold turned about 80 degrees about the vertical: those rows are
also given apart, and without them). Rows:
- error: angle in degrees between the estimated and the true rotation (median, 90th percentile, share within
  5 and 20 degrees);
- consistency: the angle between the estimate for a rotated shape, carried back by the rotation, and the
  estimate for the unrotated shape (the same answer whatever the orientation; pose 8 counts here too);
- ms/shape: the whole `estimate` call (points drawn, both networks), the median over all calls.

    python benchmarks/frame_accuracy.py [--estimator FILE] [--rotations 10] [--seed 0] [--threads 2] [--synth DIR]
        [--synth-hard DIR]

Needs ../shared/data (research use only; read in place) for the FAUST rows; `--synth` adds a row for a
`ud2e synth` folder of held-out bodies (canonical by construction).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from ud2e.core.frame_estimator import FrameEstimator
from ud2e.data.shape import read_mesh_file
from ud2e.mesh.principal_axes import random_rotations, rotation_angle

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SETS = {"FAUST registrations": (SHARED / "faust" / "registrations", "tr_reg_{:03d}.ply"),
        "FAUST_r": (SHARED / "faust_r" / "train", "tr_reg_{:03d}.off")}


def faust_shapes(folder: Path, pattern: str) -> list[tuple[str, np.ndarray, np.ndarray, bool]]:
    out = []
    for n in range(80):
        path = folder / pattern.format(n)
        if path.is_file():
            verts, faces = read_mesh_file(path)
            out.append((path.stem, np.asarray(verts, dtype=np.float64), np.asarray(faces), n % 10 == 8))
    return out


def synth_shapes(root: Path, count: int = 80, hard: bool = False) -> list[tuple[str, np.ndarray, np.ndarray, bool]]:
    from ud2e.data.synthetic import SyntheticHumans

    data = SyntheticHumans(root)
    pool = np.array([int(r["index"]) for r in data.index["samples"] if not hard or r.get("pose_mode") == "hard"])
    rows = pool[np.linspace(0, len(pool) - 1, min(count, len(pool))).astype(int)]
    return [(f"synth_{i}", np.asarray(data[int(i)].verts, dtype=np.float64), data[int(i)].faces, False) for i in rows]


def measure(estimator: FrameEstimator, shapes, rotations: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    errors, consistency, turned, millis, confidence = [], [], [], [], []
    for _, verts, faces, is_turned in shapes:
        base = estimator.estimate(verts, faces).rotation
        for rot in random_rotations(rng, rotations):
            clock = time.perf_counter()
            answer = estimator.estimate(verts @ rot.T, faces)
            estimate = answer.rotation
            millis.append(1000 * (time.perf_counter() - clock))
            confidence.append(answer.confidence)
            errors.append(rotation_angle(estimate, rot.T))
            consistency.append(rotation_angle(estimate @ rot, base))
            turned.append(is_turned)
    return {"error": np.array(errors), "consistency": np.array(consistency), "turned": np.array(turned),
            "ms": np.array(millis), "confidence": np.array(confidence)}


SURE = 0.9  # ud2e.match.frames.FRAME_SURE


def row(name: str, values: np.ndarray, ms: np.ndarray, confidence: np.ndarray | None = None) -> str:
    if len(values) == 0:
        return f"| {name} | 0 | - | - | - | - | - | - | - |"
    sure = "-" if confidence is None else f"{100 * np.mean(confidence >= SURE):.1f}"
    wrong = "-" if confidence is None else f"{int(np.sum((confidence >= SURE) & (values > 45)))}"
    return (f"| {name} | {len(values)} | {np.median(values):.2f} | {np.percentile(values, 90):.2f} | "
            f"{100 * np.mean(values <= 5):.1f} | {100 * np.mean(values <= 20):.1f} | {sure} | {wrong} | "
            f"{np.median(ms):.1f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--estimator", default=None, help="a frame-estimator file (default: the bundled one)")
    parser.add_argument("--rotations", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--synth", type=Path, default=None, help="a `ud2e synth` folder of held-out bodies")
    parser.add_argument("--synth-hard", type=Path, default=None,
                        help="a `ud2e synth --poses mixed|hard` folder: a row for its bodies in hard poses")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    try:
        estimator = FrameEstimator.from_file(args.estimator)
    except ValueError as err:
        parser.error(f"{err} (train one with `ud2e train-frame` and pass --estimator RUN/best.pt)")
    sets = {name: faust_shapes(*where) for name, where in SETS.items()}
    if args.synth is not None:
        sets[f"synthetic ({args.synth.name})"] = synth_shapes(args.synth)
    if args.synth_hard is not None:
        sets[f"synthetic hard poses ({args.synth_hard.name})"] = synth_shapes(args.synth_hard, hard=True)
    print(f"frame estimator {args.estimator or 'bundled'}: {args.rotations} seeded SO(3) rotations per shape "
          f"(seed {args.seed}), {args.threads} threads\n")
    print(f"| shapes, measure | rotated inputs | median deg | p90 deg | % within 5 | % within 20 | % sure (>= {SURE}) "
          "| sure and > 45 deg off | ms/shape |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, shapes in sets.items():
        if not shapes:
            print(f"| {name} | 0 (not found) | - | - | - | - | - | - | - |")
            continue
        m = measure(estimator, shapes, args.rotations, args.seed)
        print(row(f"{name}, error", m["error"], m["ms"], m["confidence"]))
        if m["turned"].any():
            keep = ~m["turned"]
            print(row(f"{name}, error without pose 8", m["error"][keep], m["ms"], m["confidence"][keep]))
            print(row(f"{name}, error of pose 8 (turned in the file)", m["error"][~keep], m["ms"],
                      m["confidence"][~keep]))
        print(row(f"{name}, consistency", m["consistency"], m["ms"]))


if __name__ == "__main__":
    main()
