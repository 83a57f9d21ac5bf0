"""`ud2e ablate`: train and evaluate the full model and its four ablations on one budget (Table 1's rows)."""

from __future__ import annotations

import argparse
import sys

from ud2e.cli.common import UsageError, add_device_argument, add_threads_argument, pick_device, set_threads


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("ablate", help="train + evaluate Ours, Ours-GE, -w/oTP, -w/oMMD, -3D; print the table")
    p.add_argument("--data", required=True, help="training dataset spec (e.g. a synth dir)")
    p.add_argument("--out", required=True, help="ablation folder: one run dir per variant, table.md")
    p.add_argument("--steps", type=int, default=None, help="steps per variant (default: the config's)")
    p.add_argument("--config", default="cpu", help="preset (paper, cpu) or a JSON config file")
    p.add_argument("--eval-data", default=None, help="evaluation spec (default: hold out the last tenth of --data)")
    p.add_argument("--max-pairs", type=int, default=20, help="evaluated pairs (and reconstructions) per variant")
    p.add_argument("--seed", type=int, default=None, help="training seed of every variant (default: the config's)")
    add_threads_argument(p)
    add_device_argument(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def _holdout(dataset):
    """The last tenth (at least 2 shapes) for evaluation, the rest for training."""
    from ud2e.data.spec import subset

    n = len(dataset)
    n_eval = max(2, n // 10)
    if n - n_eval < 2:
        raise UsageError(f"{dataset.name} has {n} shapes, too few to hold out {n_eval} for evaluation; "
                         "give --eval-data")
    return subset(dataset, range(0, n - n_eval)), subset(dataset, range(n - n_eval, n))


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from ud2e.config import load_config
    from ud2e.data.spec import open_dataset
    from ud2e.evaluate.evaluation import EvaluationOptions
    from ud2e.experiments.ablation import run_ablation

    set_threads(args.threads)
    if args.steps is not None and args.steps < 1:
        raise UsageError(f"--steps must be >= 1, got {args.steps}")
    if args.max_pairs < 1:
        raise UsageError(f"--max-pairs must be >= 1, got {args.max_pairs}")
    config = load_config(args.config)
    if args.seed is not None:
        config = config.replace(train=dataclasses.replace(config.train, seed=args.seed))
    dataset = open_dataset(args.data)
    if args.eval_data:
        eval_dataset = open_dataset(args.eval_data)
    else:
        dataset, eval_dataset = _holdout(dataset)
    options = EvaluationOptions(pairs="all", max_pairs=args.max_pairs, max_targets=args.max_pairs,
                                seed=config.train.seed, geodesic="none")
    result = run_ablation(
        config, dataset, args.out, eval_dataset=eval_dataset, steps=args.steps, options=options,
        device=pick_device(args.device), progress=not args.quiet,
        log=lambda line: print(line, file=sys.stderr),
    )
    print(result["table"], end="")
    return 0
