"""`ud2e match`: dense correspondence between two meshes, or between the pairs listed in a file.

    ud2e match SOURCE TARGET -o OUT [--checkpoint CKPT] [--template MESH] [--adapt N]
               [--latent-steps N] [--refine N] [--spectral K | --network-only] [--up-axis AXIS] [--units U] [--overwrite]
               [--surface-points] [--quiet]
    ud2e match --pairs PAIRS.txt -o OUT [--workers N] [--shard K/N | --shard-from-env] ...

One pair writes its result folder at OUT (`ud2e.match.files`); OUT must not exist or be empty, unless
--overwrite (which replaces only ud2e's own files there). A pairs file writes OUT/0000, OUT/0001, ... with
the model loaded once, resumably (`ud2e.cli.match_batch`). The output location is checked before any work.
Warnings (a worse Chamfer than the start, a degenerate map, loose or stray parts, a body that is not
upright) are printed on stderr, one line each, and kept in report.json; --quiet keeps them out of stderr.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from ud2e.cli.common import UsageError, add_device_argument, add_threads_argument, pick_device, print_warnings
from ud2e.cli.common import set_threads
from ud2e.cli.match_batch import index_name, parse_shard, plan_batch, read_pairs, run_batch, shard_from_env

__all__ = ["add_parser", "read_pairs", "run"]

AXES = ("y", "z", "x", "-y", "-z", "-x")
UNITS = ("auto", "m", "cm", "mm", "in")
FORMATS = ("ply", "obj", "off", "stl")


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "match", help="dense correspondence between two meshes (or a list of pairs)",
        description="Match SOURCE onto TARGET. The model expects human bodies in metres, Y up, facing +Z; "
                    "--units and --up-axis bring other inputs into that frame, and the outputs stay in the "
                    "target's own frame and units.",
    )
    p.add_argument("inputs", nargs="*", metavar="SOURCE TARGET",
                   help="source mesh and target mesh or point cloud (PLY, OBJ, OFF, STL, ...)")
    p.add_argument("-o", "--out", required=True, help="result folder (with --pairs: folder of result folders)")
    p.add_argument("--pairs", default=None, metavar="FILE",
                   help="file with one 'SOURCE TARGET' per line, instead of SOURCE TARGET; relative paths are "
                        "relative to the pairs file's folder (not the current one), quote paths with spaces, "
                        "# starts a comment; pairs already done in OUT (the same files' bytes, checkpoint and "
                        "options) are skipped, pairs whose files or options changed matched again (default: no "
                        "pairs file)")
    p.add_argument("--workers", type=int, default=1,
                   help="with --pairs: match this many pairs at a time, in as many processes sharing the threads "
                        "(the results are those of one process)")
    p.add_argument("--shard", default=None, metavar="K/N",
                   help="with --pairs: only the pairs K, K+N, K+2N, ... of the file (0-based: K from 0 to N-1; "
                        "for a job array's task id, which may start at 1, see --shard-from-env), indexed in "
                        "OUT/index.K-of-N.tsv (default: every pair)")
    p.add_argument("--shard-from-env", action="store_true",
                   help="with --pairs: the shard of this task of a job array, from SLURM_ARRAY_TASK_ID, "
                        "SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT (or SGE_TASK_ID, SGE_TASK_FIRST and "
                        "SGE_TASK_LAST), whatever id the array starts at: --array=1-8 gives shards 0/8 to 7/8")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier result in OUT (only ud2e's own files; anything else is kept); with "
                        "--pairs, redo every pair instead of skipping those already done")
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="format of the deformed mesh (default: the source's format, PLY for any other)")
    p.add_argument("--npy", action="store_true", help="also write the map as correspondence.npy (int64)")
    p.add_argument("--surface-points", action="store_true",
                   help="also write correspondence_points.npz: per source vertex, a point on the target's surface "
                        "(face index, barycentric coordinates, position), the closest to its deformed position "
                        "within two rings of its target vertex; needs a target mesh with faces (one pair, not "
                        "--pairs)")
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: the bundled model)")
    p.add_argument("--template", default=None, help="watertight mesh to match through, for real scans "
                                                     "(default: none, a direct match)")
    p.add_argument("--up-axis", choices=AXES, default=None,
                   help="up axis of the source (and template); rotated onto the model's Y up (z: a Z-up body "
                        "facing -Y ends up facing +Z); given, only the turn about it is estimated (default: y, "
                        "and the whole frame estimated)")
    p.add_argument("--target-up-axis", choices=AXES, default=None,
                   help="up axis of the target (default: the same as --up-axis)")
    p.add_argument("--units", choices=UNITS, default="auto",
                   help="units of the inputs; auto takes an input whose bounding-box diagonal is 0.8-3 as metres "
                        "and scales any other to a 1.9 m body, each input on its own")
    p.add_argument("--adapt", type=int, default=0, metavar="N",
                   help="Adam steps fine-tuning a copy of the network on the pair (slow: about 0.25 s each on "
                        "2 cores; 0: off)")
    p.add_argument("--adapt-lr", type=float, default=1e-3, help="learning rate of --adapt")
    p.add_argument("--latent-steps", type=int, default=0, metavar="N",
                   help="Adam steps on the target's global feature (0: off)")
    p.add_argument("--latent-lr", type=float, default=1e-2, help="learning rate of --latent-steps")
    p.add_argument("--refine", type=int, default=0, metavar="N", help="Adam steps on the node transforms (0: off)")
    p.add_argument("--refine-lr", type=float, default=2e-3, help="learning rate of --refine")
    p.add_argument("--arap-weight", type=float, default=None,
                   help="ARAP weight of --refine (default: the checkpoint's)")
    p.add_argument("--spectral", type=int, default=None, metavar="K",
                   help="refine the map by ZoomOut up to K Laplace-Beltrami eigenfunctions, seeded by the "
                        "deformation and anchored to it (default: 70, the default route; 0: the network alone)")
    p.add_argument("--spectral-samples", type=int, default=None, metavar="S",
                   help="farthest-point samples per shape on which --spectral iterates (default: 1000)")
    p.add_argument("--spectral-anchor", type=float, default=None, metavar="W",
                   help="weight of the deformed source's positions in ZoomOut (default: 4 onto a mesh, 8 onto a "
                        "point cloud; 0: plain ZoomOut)")
    p.add_argument("--surface-rounds", type=int, default=None, metavar="N",
                   help="rounds of the dense step: the refitted deformation pulled onto the target's surface "
                        "near the refined map, and the final map read from it (default: 1; 0: the map read "
                        "from the functional map, anchored to the refit)")
    p.add_argument("--frame", choices=("given", "estimate", "estimate-turn"), default=None,
                   help="estimate: each input's up and facing are estimated by the bundled frame estimator "
                        "(an uncertain one is tried with its alternatives, judged by the route); estimate-turn: "
                        "the up axes as given, only the turn about them estimated; given: the inputs are in the "
                        "frames --up-axis / --target-up-axis name (default: estimate, each input's estimate "
                        "constrained to its up axis where one is given; given with --turns)")
    p.add_argument("--turns", type=int, default=1, metavar="N",
                   help="try N turns of the target about the vertical (8: every 45 degrees) and keep the one "
                        "whose map best keeps the surface's orientation, for bodies that do not face +Z (about "
                        "0.4 s a turn; default: 1, no search)")
    p.add_argument("--network-only", action="store_true",
                   help="the network's deformation alone, no spectral refinement (about 0.3 s a pair after "
                        "start-up); the same as --spectral 0")
    whole = p.add_mutually_exclusive_group()
    whole.add_argument("--partial", dest="partial", action="store_const", const=True, default=None,
                       help="the target is part of a body (one view, holes): the partial route, which marks the "
                            "source vertices without a counterpart (-1 in correspondence.txt); default: detected "
                            "from the target's boundary, a single view's (holed scans take the default route; "
                            "ud2e.match.partial)")
    whole.add_argument("--whole", dest="partial", action="store_const", const=False,
                       help="the target is a whole body, whatever its boundary: never the partial route "
                            "(default: detected)")
    p.add_argument("--seed", type=int, default=0, help="seed of the randomized mesh hierarchies")
    p.add_argument("--no-picture", action="store_true", help="do not render match.png")
    add_threads_argument(p)
    add_device_argument(p)
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (shown during --adapt) and no warnings on stderr (report.json keeps them)")
    return p


def _options(args: argparse.Namespace):
    """MatchOptions from the command line; MatchOptions checks every value (its messages name the flags)."""
    from ud2e.match.options import MatchOptions

    defaults = MatchOptions()
    spectral = defaults.spectral_k if args.spectral is None else args.spectral
    if args.network_only:
        if args.spectral not in (None, 0):
            raise UsageError(f"--network-only leaves out the spectral refinement; it cannot take --spectral "
                             f"{args.spectral}")
        spectral = 0
    template = None
    if args.template is not None:
        template = Path(args.template)
        if not template.is_file():
            raise UsageError(f"--template {template}: no such file")
    try:
        return MatchOptions(
            template=template, adapt_steps=args.adapt, adapt_lr=args.adapt_lr, latent_steps=args.latent_steps,
            latent_lr=args.latent_lr, refine_steps=args.refine, refine_lr=args.refine_lr,
            arap_weight=args.arap_weight, partial=args.partial, seed=args.seed, picture=not args.no_picture,
            up_axis=args.up_axis, target_up_axis=args.target_up_axis, units=args.units, spectral_k=spectral,
            spectral_samples=defaults.spectral_samples if args.spectral_samples is None else args.spectral_samples,
            spectral_anchor=defaults.spectral_anchor if args.spectral_anchor is None else args.spectral_anchor,
            surface_rounds=defaults.surface_rounds if args.surface_rounds is None else args.surface_rounds,
            turns=args.turns, frame=_frame(args),
        )
    except ValueError as err:
        raise UsageError(str(err)) from None


def _frame(args: argparse.Namespace) -> str:
    """--frame, or its default: estimated (an up axis given constrains it), given for --turns."""
    if args.frame is not None:
        return args.frame
    return "given" if args.turns > 1 else "estimate"


def _shard(args: argparse.Namespace) -> tuple[int, int] | None:
    """The 0-based shard (K, N) of --shard K/N or --shard-from-env; None for the whole file."""
    if args.shard is not None and args.shard_from_env:
        raise UsageError(f"give --shard {args.shard} or --shard-from-env, not both")
    try:
        if args.shard_from_env:
            return shard_from_env(os.environ)
        return None if args.shard is None else parse_shard(args.shard)
    except ValueError as err:
        raise UsageError(str(err)) from None


def _summary(folder: Path, report: dict) -> str:
    chamfer = report["chamfer"]
    line = f"{folder}: chamfer {chamfer['before']:.4g} -> {chamfer['after']:.4g} ({chamfer['units']})"
    partial = report.get("partial", {})
    if partial.get("route") == "partial":
        line += (f"; partial target: {partial['source_vertices_without_counterpart']} of "
                 f"{report['vertices']['source']} source vertices without a counterpart (-1)")
    return line


def run(args: argparse.Namespace) -> int:
    clock = time.perf_counter()
    from ud2e.match.matcher import Matcher, default_checkpoint
    from ud2e.outputs import check_output_folder

    imported = time.perf_counter() - clock  # torch, scipy, trimesh and the package: reported as "import"

    set_threads(args.threads)
    if args.pairs is None and len(args.inputs) != 2:
        raise UsageError(f"give SOURCE and TARGET, or --pairs FILE; got {len(args.inputs)} paths")
    if args.pairs is not None and args.inputs:
        raise UsageError(f"give either SOURCE TARGET or --pairs, not both (got {len(args.inputs)} paths and --pairs)")
    options = _options(args)
    device = pick_device(args.device)
    out = Path(args.out)
    checkpoint = Path(args.checkpoint) if args.checkpoint is not None else default_checkpoint()
    if args.checkpoint is None and not checkpoint.is_file():
        raise UsageError(f"no bundled checkpoint at {checkpoint}; pass --checkpoint")
    save_options = {"picture": options.picture, "mesh_format": args.format, "npy": args.npy}
    if args.surface_points:
        if args.pairs is not None:  # a batch's resume key does not hold it yet: a rerun would skip the pairs
            raise UsageError("--surface-points writes one pair's folder; it does not take --pairs yet")
        save_options["surface_points"] = True

    if args.pairs is None and (args.workers != 1 or args.shard is not None or args.shard_from_env):
        raise UsageError("--workers, --shard and --shard-from-env split a batch: they need --pairs FILE")
    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.pairs is not None:
        shard = _shard(args)
        jobs = plan_batch(out, read_pairs(args.pairs), options, checkpoint, overwrite=args.overwrite, shard=shard,
                          save_options=save_options)
        # loaded here for one worker, and for forked workers too (they inherit it; spawned ones load their own)
        matcher = Matcher.from_checkpoint(checkpoint, device=device, progress=not args.quiet and args.workers == 1)
        import torch

        threads = max(1, (args.threads or torch.get_num_threads()) // args.workers)
        return run_batch(matcher, jobs, out, options, overwrite=args.overwrite, quiet=args.quiet,
                         save_options=save_options, workers=args.workers, checkpoint=checkpoint,
                         device=str(device), threads=threads, index=index_name(shard))

    check_output_folder(out, overwrite=args.overwrite, option="-o")  # before any work
    for path in args.inputs:
        if not Path(path).is_file():
            raise UsageError(f"cannot read mesh {path}: {'it is a folder' if Path(path).is_dir() else 'no such file'}")
    clock = time.perf_counter()
    matcher = Matcher.from_checkpoint(checkpoint, device=device, progress=not args.quiet)
    loaded = time.perf_counter() - clock
    result = matcher.match(Path(args.inputs[0]), Path(args.inputs[1]), options)
    result.report["timings_s"].update({"import": imported, "checkpoint": loaded})
    print_warnings("match", result.report["warnings"], quiet=args.quiet)
    if args.surface_points and result.target.is_point_cloud:
        raise UsageError(f"--surface-points needs a target mesh with faces; {args.inputs[1]} is a point cloud "
                         f"({len(result.target.verts)} points): nothing written (leave out --surface-points)")
    result.save(out, overwrite=args.overwrite, **save_options)
    print(_summary(out, result.report))
    return 0
