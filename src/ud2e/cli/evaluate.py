"""`ud2e evaluate`: the paper's errors (R_Gt, R_Ch, C_De, C_Pr in cm) and the geodesic error of a checkpoint."""

from __future__ import annotations

import argparse

from ud2e.cli.common import UsageError, pick_device, set_threads


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("evaluate", help="evaluate a checkpoint on a dataset with ground-truth correspondences")
    p.add_argument("--checkpoint", required=True, help="checkpoint.pt written by `ud2e train`")
    p.add_argument("--data", required=True, help="dataset spec with ground truth: synth dir, faust:ROOT, faust_r:ROOT")
    p.add_argument("--pairs", default="all", help="intra (same subject), inter (different subjects) or all")
    p.add_argument("--max-pairs", type=int, default=None, help="a seeded subset of this many pairs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--template-index", type=int, default=0, help="dataset index of the reconstruction template")
    p.add_argument("--max-targets", type=int, default=None, help="reconstruct a seeded subset of this many shapes")
    p.add_argument("--geodesic", default="auto", help="auto (heat if potpourri3d is installed), heat, dijkstra, none")
    p.add_argument("--adapt", type=int, default=0, metavar="N",
                   help="also evaluate the model fine-tuned on each pair for N steps (as ud2e match --adapt)")
    p.add_argument("--adapt-lr", type=float, default=1e-3)
    p.add_argument("-o", "--out", required=True, help="output folder: metrics.json, metrics.md, pck.png")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--device", default="auto")
    p.add_argument("--quiet", action="store_true")
    return p


def run(args: argparse.Namespace) -> int:
    from ud2e.data.spec import open_dataset
    from ud2e.evaluate import EvaluationOptions, evaluate_checkpoint, methods_of, write_report

    set_threads(args.threads)
    options = EvaluationOptions(
        pairs=args.pairs, max_pairs=args.max_pairs, seed=args.seed, template_index=args.template_index,
        max_targets=args.max_targets, geodesic=args.geodesic, adapt_steps=args.adapt, adapt_lr=args.adapt_lr,
    )
    try:
        options.validate()
    except ValueError as err:
        message = str(err).replace("max_pairs", "--max-pairs").replace("max_targets", "--max-targets")
        raise UsageError(message.replace("adapt_steps", "--adapt").replace("adapt_lr", "--adapt-lr")) from None
    dataset = open_dataset(args.data)
    report = evaluate_checkpoint(args.checkpoint, dataset, options, device=pick_device(args.device),
                                 progress=not args.quiet)
    report["dataset"]["spec"] = args.data
    paths = write_report(report, args.out)
    means, seconds = report["means"], report["seconds"]
    for who in methods_of(options.adapt_steps):
        m = means[who]
        cells = ", ".join(f"{k} {m[k]:.3f}" if m[k] is not None else f"{k} n/a" for k in m)
        print(f"{who}: {cells}")
    print(f"{report['counts']['pairs']} pairs, {seconds['per_pair']:.2f} s per pair "
          f"(geodesic: {report['geodesic_method'] or 'none'}); wrote {', '.join(str(p) for p in paths.values())}")
    return 0
