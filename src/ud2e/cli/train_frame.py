"""`ud2e train-frame`: train the canonical-frame estimator on synthetic bodies (no labels: random rotations).

    ud2e train-frame --data SYNTH --val-data SYNTH_VAL --out RUN [--steps N] [--resume | --init FILE]

See ud2e.train.frame_training. The run folder's `best.pt` is the file `scripts/bundle_frame_estimator.py`
copies into the package; `--resume` continues a killed run exactly, and may raise `--steps`.
"""

from __future__ import annotations

import argparse

from ud2e.cli.common import UsageError, add_threads_argument, set_threads


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("train-frame", help="train the canonical-frame estimator (any orientation in)")
    p.add_argument("--data", required=True, help="a `ud2e synth` folder of training bodies")
    p.add_argument("--val-data", required=True, help="a `ud2e synth` folder of held-out bodies")
    p.add_argument("--out", required=True, help="run folder (checkpoint.pt, best.pt, history.json)")
    p.add_argument("--steps", type=int, default=3000, help="optimizer steps (cosine schedule to zero)")
    p.add_argument("--batch", type=int, default=32, help="bodies per step")
    p.add_argument("--normals", action="store_true", help="every point also carries its unit normal (estimated "
                   "for point clouds)")
    p.add_argument("--seed", type=int, default=0, help="seeds the weights, the samples and the validation rotations")
    start = p.add_mutually_exclusive_group()
    start.add_argument("--resume", action="store_true", help="continue the run in --out")
    start.add_argument("--init", default=None, help="start from the weights of this frame-estimator file (default: fresh weights)")
    add_threads_argument(p)
    return p


def run(args: argparse.Namespace) -> int:
    from ud2e.data.synthetic import SyntheticHumans
    from ud2e.nn.frame_net import FrameNetConfig
    from ud2e.train.frame_training import FrameTrainConfig, train_frame_estimator

    set_threads(args.threads)
    try:
        config = FrameTrainConfig(steps=args.steps, batch=args.batch, seed=args.seed)
    except ValueError as err:
        raise UsageError(str(err)) from None
    data, val = SyntheticHumans(args.data), SyntheticHumans(args.val_data)
    best = train_frame_estimator(data, val, args.out, config, net_config=FrameNetConfig(normals=args.normals),
                                 resume=args.resume, init=args.init)
    print(f"{args.out}: best median {best['median_deg']:.2f} deg, {100 * best['within_20']:.1f}% within 20 "
          f"deg at step {best['step']}")
    return 0
