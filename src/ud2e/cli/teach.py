"""`ud2e teach`: the default route's maps of training pairs, cached as the teacher of self-training.

    ud2e teach --data SPEC --out CACHE [--checkpoint CKPT] [--pairs N] [--seed S] [--workers W]

Runs what `ud2e match --frame given --units m` runs (no ground truth) on N seeded random pairs of the training
shapes and writes the resumable cache described in ud2e.train.teacher; running the same command again after a
kill makes only the missing shards. `ud2e train --teacher CACHE` then trains with the correspondence term on its maps.
"""

from __future__ import annotations

import argparse

from ud2e.cli.common import UsageError, summary_line


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("teach", help="cache the default route's maps of training pairs (the teacher of self-training)")
    p.add_argument("--data", required=True, help="the training dataset spec (as ud2e train --data)")
    p.add_argument("--val-data", default=None,
                   help="as ud2e train: given, every shape of --data is a training shape (default: the last "
                        "tenth is held out, as ud2e train holds it out, and no pair touches it)")
    p.add_argument("--out", required=True, help="cache folder (run the same command again to resume)")
    p.add_argument("--checkpoint", default=None, help="the network that seeds the route (default: the bundled model)")
    p.add_argument("--pairs", type=int, default=2000, help="ordered pairs of distinct training shapes")
    p.add_argument("--seed", type=int, default=0, help="seed of the pairs and hierarchies (a new round: a new seed)")
    p.add_argument("--spectral", type=int, default=None, metavar="K",
                   help="the route's eigenfunctions (default: ud2e match's)")
    p.add_argument("--spectral-samples", type=int, default=None,
                   help="the route's ZoomOut samples (default: ud2e match's)")
    p.add_argument("--workers", type=int, default=1, help="worker processes, one torch thread each")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def run(args: argparse.Namespace) -> int:
    from ud2e.data.spec import hold_out, open_dataset
    from ud2e.match.matcher import default_checkpoint
    from ud2e.train.teacher import TeacherSettings, generate_teacher

    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    given = (("spectral_k", args.spectral), ("spectral_samples", args.spectral_samples))
    route = {name: value for name, value in given if value is not None}  # the others: ud2e match's defaults
    try:
        settings = TeacherSettings(pairs=args.pairs, seed=args.seed, **route)
    except ValueError as err:
        raise UsageError(f"--{str(err).replace('_', '-')}") from None
    checkpoint = args.checkpoint or str(default_checkpoint())
    dataset = open_dataset(args.data)
    training = dataset if args.val_data else hold_out(dataset)[0]
    summary = generate_teacher(args.out, checkpoint, args.data, len(training), settings, workers=args.workers,
                               progress=not args.quiet)
    print(summary_line(summary))
    return 0
