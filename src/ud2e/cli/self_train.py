"""`ud2e self-train`: rounds of teacher maps and training on them (ud2e.train.rounds).

    ud2e self-train --data SPEC --out RUNS [--rounds R] [--pairs P] [--steps S] [--config FILE]

Round r caches `ud2e match`'s maps of P new training pairs, seeded by round r - 1's network (round 1:
--checkpoint, the bundled model by default), then trains S steps with the correspondence term on every round's
maps, from round r - 1's weights (round 1: --init, random by default). The same command after a kill resumes
where it stopped; a larger --rounds adds rounds.
"""

from __future__ import annotations

import argparse

from ud2e.cli.common import UsageError, add_device_argument, pick_device, set_threads, summary_line


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("self-train", help="train on ud2e match's own maps, in rounds (self-training)")
    p.add_argument("--data", required=True, help="the training dataset spec (as ud2e train --data)")
    p.add_argument("--val-data", default=None,
                   help="validation dataset spec (default: hold out the last tenth of --data, as ud2e train)")
    p.add_argument("--out", required=True, help="the rounds' folder (run the same command again to resume)")
    p.add_argument("--config", default="self-train",
                   help="preset or JSON config; it must weigh the correspondence term (losses.correspondence > 0)")
    p.add_argument("--rounds", type=int, default=3, help="rounds of teacher maps and training")
    p.add_argument("--pairs", type=int, default=2000, help="teacher pairs made per round")
    p.add_argument("--steps", type=int, default=5000, help="training steps per round")
    p.add_argument("--checkpoint", default=None, help="the network seeding round 1's teacher (default: bundled)")
    p.add_argument("--init", default=None, metavar="CKPT", help="round 1's initial weights (default: random)")
    p.add_argument("--workers", type=int, default=1, help="teacher worker processes, one torch thread each")
    p.add_argument("--threads", type=int, default=None, help="torch threads of the trainer (default: torch's own)")
    add_device_argument(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def run(args: argparse.Namespace) -> int:
    from ud2e.config import load_config
    from ud2e.data.spec import hold_out, open_dataset
    from ud2e.match.matcher import default_checkpoint
    from ud2e.train.rounds import RoundPlan, self_train

    set_threads(args.threads)
    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    try:
        plan = RoundPlan(rounds=args.rounds, pairs=args.pairs, steps=args.steps)
    except ValueError as err:
        raise UsageError(f"--{err}") from None
    config = load_config(args.config)
    dataset = open_dataset(args.data)
    val_dataset = open_dataset(args.val_data) if args.val_data else None
    if val_dataset is None:
        dataset, val_dataset = hold_out(dataset)
    record = self_train(config, dataset, args.data, len(dataset), args.out, plan, val_dataset=val_dataset,
                        teacher_checkpoint=args.checkpoint or default_checkpoint(), init=args.init,
                        workers=args.workers, device=pick_device(args.device), progress=not args.quiet)
    last = record["rounds"][-1]
    summary = {"rounds": len(record["rounds"]), "teacher_pairs": last["teacher"]["pairs"],
               "kept_pairs": last["teacher"]["kept_pairs"]}
    if last["validation"]:
        summary["val_c_de_cm"] = round(100 * last["validation"]["c_de"], 2)
    print(summary_line(summary))
    return 0
