"""`ud2e synth`: generate a synthetic-human training set (the SURREAL stand-in)."""

from __future__ import annotations

import argparse

from ud2e.cli.common import UsageError, summary_line


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("synth", help="generate a synthetic-human training set (the SURREAL stand-in)")
    p.add_argument("--n", type=int, required=True, help="number of bodies")
    p.add_argument("--out", required=True, help="output directory (run the same command again to resume)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bodies' shapes and poses")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: the CPU cores)")
    p.add_argument(
        "--resolution", choices=("full", "small"), default="full",
        help="full: the 13k-vertex body model, QEM-decimated per sample; small: the shipped 2757-vertex model",
    )
    p.add_argument(
        "--poses", choices=("standard", "hard", "mixed"), default="standard",
        help="standard: the standard pose mix; hard: every body in a hard pose (arms up, crouch, kneel, sit, "
        "lie); mixed: a quarter of the bodies in hard poses, the rest standard",
    )
    p.add_argument("--preview", action="store_true", help="write preview.png, a contact sheet of bodies")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def run(args: argparse.Namespace) -> int:
    from ud2e.data.synth_store import generate_dataset

    if args.n <= 0:
        raise UsageError(f"--n must be positive, got {args.n}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    summary = generate_dataset(
        args.out, args.n, seed=args.seed, workers=args.workers, resolution=args.resolution,
        preview=args.preview, progress=not args.quiet, poses=args.poses,
    )
    print(summary_line(summary))
    return 0
