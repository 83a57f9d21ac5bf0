"""`ud2e evaluate`: the paper's errors (R_Gt, R_Ch, C_De, C_Pr in cm) and the geodesic error of a checkpoint."""

from __future__ import annotations

import argparse

from ud2e.cli.common import UsageError, add_device_argument, add_threads_argument, pick_device, set_threads


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("evaluate", help="evaluate a checkpoint on a dataset with ground-truth correspondences")
    p.add_argument("--checkpoint", default=None,
                   help="checkpoint.pt written by `ud2e train` (default: the bundled model)")
    p.add_argument("--data", required=True, help="dataset spec with ground truth: synth dir, faust:ROOT, faust_r:ROOT")
    p.add_argument("--pairs", choices=("intra", "inter", "all"), default="all",
                   help="which ordered pairs: intra (same subject), inter (different subjects) or all")
    p.add_argument("--max-pairs", type=int, default=None,
                   help="a seeded subset of this many pairs, and at most as many reconstructions unless "
                        "--max-targets says otherwise (default: every pair)")
    p.add_argument("--seed", type=int, default=0, help="seed of the pair and reconstruction subsets and hierarchies")
    p.add_argument("--template-index", type=int, default=0, help="dataset index of the reconstruction template")
    p.add_argument("--max-targets", type=int, default=None,
                   help="reconstruct a seeded subset of this many shapes (default: --max-pairs, else every shape)")
    p.add_argument("--geodesic", choices=("auto", "heat", "dijkstra", "none"), default="auto",
                   help="geodesic errors: auto (heat when potpourri3d is installed, else dijkstra), heat, dijkstra "
                        "or none")
    p.add_argument("--adapt", type=int, default=0, metavar="N",
                   help="also evaluate the model fine-tuned on each pair for N steps (as ud2e match --adapt; 0: off)")
    p.add_argument("--adapt-lr", type=float, default=1e-3, help="learning rate of --adapt")
    p.add_argument("--route", choices=("network", "both"), default="network",
                   help="network: the network's deformation (the paper's route, as ud2e match --network-only); "
                        "both: also ud2e match's default route (its candidates and judge, anchored ZoomOut, the "
                        "refit: Matcher.match) as method default_route, about 2 s more a pair")
    p.add_argument("--frame", choices=("given", "estimate"), default="estimate",
                   help="estimate (as ud2e match): each shape turned into the network's frame by the frame "
                        "estimator first, and the default route's frames estimated and judged as ud2e match "
                        "does; given: shapes in the dataset's frame, as the published protocols align them "
                        "(the default route with --frame given)")
    p.add_argument("-o", "--out", required=True,
                   help="output folder: metrics.json, metrics.md, pck.png (it must not exist or be empty)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a folder that already holds files (an earlier evaluation): only those three "
                        "files are replaced, nothing else is touched")
    add_threads_argument(p)
    add_device_argument(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ud2e.data.spec import open_dataset
    from ud2e.evaluate.evaluation import EvaluationOptions, evaluate_checkpoint, methods_of, write_report
    from ud2e.match.matcher import default_checkpoint
    from ud2e.match.options import MatchOptions
    from ud2e.outputs import check_output_folder, output_errors

    set_threads(args.threads)
    checkpoint = Path(args.checkpoint) if args.checkpoint is not None else default_checkpoint()
    if args.checkpoint is None and not checkpoint.is_file():
        raise UsageError(f"no bundled checkpoint at {checkpoint}; pass --checkpoint")
    options = EvaluationOptions(
        pairs=args.pairs, max_pairs=args.max_pairs, seed=args.seed, template_index=args.template_index,
        max_targets=args.max_targets, geodesic=args.geodesic, adapt_steps=args.adapt, adapt_lr=args.adapt_lr,
        spectral_k=MatchOptions().spectral_k if args.route == "both" else 0, frame=args.frame,
    )
    try:
        options.validate()
    except ValueError as err:
        message = str(err).replace("max_pairs", "--max-pairs").replace("max_targets", "--max-targets")
        raise UsageError(message.replace("adapt_steps", "--adapt").replace("adapt_lr", "--adapt-lr")) from None
    check_output_folder(args.out, overwrite=args.overwrite, option="-o")  # before the work
    dataset = open_dataset(args.data)
    report = evaluate_checkpoint(str(checkpoint), dataset, options, device=pick_device(args.device),
                                 progress=not args.quiet)
    report["dataset"]["spec"] = args.data
    with output_errors(args.out):
        paths = write_report(report, args.out)
    means, seconds = report["means"], report["seconds"]
    for who in methods_of(options.adapt_steps, options.spectral_k):
        m = means[who]
        cells = ", ".join(f"{k} {m[k]:.3f}" if m[k] is not None else f"{k} n/a" for k in m)
        print(f"{who}: {cells}")
    counts = report["counts"]
    print(f"{counts['pairs']} pairs ({seconds['correspondence']:.1f} s, {seconds['per_pair']:.2f} s each) and "
          f"{counts['reconstructions']} reconstructions ({seconds['reconstruction']:.1f} s) in "
          f"{seconds['total']:.1f} s (geodesic: {report['geodesic_method'] or 'none'}); "
          f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0
