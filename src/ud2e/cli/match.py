"""`ud2e match`: dense correspondence between two meshes, or between the pairs listed in a file.

    ud2e match SOURCE TARGET -o OUT [--checkpoint CKPT] [--template MESH] [--adapt N]
               [--latent-steps N] [--refine N] [--quiet]
    ud2e match --pairs PAIRS.txt -o OUT ...

One pair writes its result folder at OUT; a pairs file (one "SOURCE TARGET" per line, paths relative to the
file, blank lines and # comments allowed) writes OUT/0000, OUT/0001, ... in line order, with the model loaded
once. A bad pair in a batch does not stop it: its error is printed as one line, the other pairs go on, and the
command ends with a summary line and exit code 2. Errors that concern the whole batch (the pairs file, the
checkpoint, the options) stop it before any pair is matched. Every folder is written atomically, so earlier
results in OUT stay intact whatever fails.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path

from ud2e.cli.common import UsageError, pick_device, set_threads


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("match", help="dense correspondence between two meshes (or a list of pairs)")
    p.add_argument("inputs", nargs="*", metavar="SOURCE TARGET", help="source mesh and target mesh or point cloud")
    p.add_argument("-o", "--out", required=True, help="result folder (with --pairs: folder of result folders)")
    p.add_argument("--pairs", default=None, help="file with one 'SOURCE TARGET' per line")
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: the bundled one)")
    p.add_argument("--template", default=None, help="watertight mesh to match through (real scans)")
    p.add_argument("--adapt", type=int, default=0, metavar="N",
                   help="Adam steps fine-tuning a copy of the network on the pair (slow: about 0.25 s each on 2 cores)")
    p.add_argument("--adapt-lr", type=float, default=1e-3)
    p.add_argument("--latent-steps", type=int, default=0, help="Adam steps on the target's global feature")
    p.add_argument("--latent-lr", type=float, default=1e-2)
    p.add_argument("--refine", type=int, default=0, metavar="N", help="Adam steps on the node transforms")
    p.add_argument("--refine-lr", type=float, default=2e-3)
    p.add_argument("--arap-weight", type=float, default=None, help="ARAP weight of --refine (default: checkpoint's)")
    p.add_argument("--partial", action="store_true", help="one-sided Chamfer from the target (scans with holes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-picture", action="store_true", help="do not render match.png")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--device", default="cpu")
    p.add_argument("--quiet", action="store_true", help="no progress bar (shown during --adapt)")
    return p


def read_pairs(path: str | os.PathLike[str]) -> list[tuple[Path, Path, int]]:
    """Parse a pairs file: one `SOURCE TARGET` per line, `#` comments and blank lines allowed.

    Paths are taken relative to the pairs file's folder unless absolute; quote a path with spaces.

    Returns:
        (source, target, line number) per pair, in file order.

    Raises:
        ValueError: unreadable file, a line that is not two paths (naming its line number), or no pairs.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"cannot read pairs file {path}: {err}") from None
    pairs = []
    for number, line in enumerate(lines, start=1):
        try:
            fields = shlex.split(line, comments=True)
        except ValueError as err:
            raise ValueError(f"{path}:{number}: malformed pairs line ({err}): {line.strip()!r}") from None
        if not fields:
            continue
        if len(fields) != 2:
            raise ValueError(f"{path}:{number}: expected 'SOURCE TARGET', got {len(fields)} fields: {line.strip()!r}")
        source, target = (Path(f) if Path(f).is_absolute() else path.parent / f for f in fields)
        pairs.append((source, target, number))
    if not pairs:
        raise ValueError(f"pairs file {path} lists no pairs")
    return pairs


def _options(args: argparse.Namespace):
    from ud2e.match import MatchOptions

    for name, value in (("--adapt", args.adapt), ("--latent-steps", args.latent_steps), ("--refine", args.refine)):
        if value < 0:
            raise UsageError(f"{name} must be >= 0, got {value}")
    rates = (("--adapt-lr", args.adapt_lr), ("--latent-lr", args.latent_lr), ("--refine-lr", args.refine_lr))
    for name, value in rates:
        if not value > 0:
            raise UsageError(f"{name} must be > 0, got {value}")
    if args.arap_weight is not None and not args.arap_weight >= 0:
        raise UsageError(f"--arap-weight must be >= 0, got {args.arap_weight}")
    template = None
    if args.template is not None:
        template = Path(args.template)
        if not template.is_file():
            raise UsageError(f"--template {template}: no such file")
    return MatchOptions(
        template=template, adapt_steps=args.adapt, adapt_lr=args.adapt_lr, latent_steps=args.latent_steps,
        latent_lr=args.latent_lr, refine_steps=args.refine,
        refine_lr=args.refine_lr, arap_weight=args.arap_weight, partial=args.partial, seed=args.seed,
        picture=not args.no_picture,
    )


def _summary(folder: Path, report: dict) -> str:
    chamfer = report["chamfer"]
    return f"{folder}: chamfer {chamfer['before']:.4g} -> {chamfer['after']:.4g} ({chamfer['units']})"


def run(args: argparse.Namespace) -> int:
    from ud2e.match import Matcher, check_result_folder, write_match_result

    set_threads(args.threads)
    if args.pairs is None and len(args.inputs) != 2:
        raise UsageError(f"give SOURCE and TARGET, or --pairs FILE; got {len(args.inputs)} paths")
    if args.pairs is not None and args.inputs:
        raise UsageError(f"give either SOURCE TARGET or --pairs, not both (got {len(args.inputs)} paths and --pairs)")
    options = _options(args)
    out = Path(args.out)
    if args.pairs is None:
        check_result_folder(out)
        pairs = [(Path(args.inputs[0]), Path(args.inputs[1]), None)]
    else:
        pairs = read_pairs(args.pairs)
        if out.exists() and not out.is_dir():
            raise UsageError(f"-o {out} exists and is not a folder")
    matcher = Matcher.from_checkpoint(args.checkpoint, device=pick_device(args.device), progress=not args.quiet)

    if args.pairs is None:
        result = matcher.match(pairs[0][0], pairs[0][1], options)
        write_match_result(result, out, picture=options.picture)
        print(_summary(out, result.report))
        return 0

    out.mkdir(parents=True, exist_ok=True)
    failed = []
    for index, (source, target, line) in enumerate(pairs):
        folder = out / f"{index:04d}"
        try:
            result = matcher.match(source, target, options)
            write_match_result(result, folder, picture=options.picture)
        except ValueError as err:
            message = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            print(f"ud2e match: error: pair {index:04d} (line {line}): {message}", file=sys.stderr)
            failed.append(f"{index:04d} (line {line})")
            continue
        print(_summary(folder, result.report))
    if failed:
        raise UsageError(f"{len(pairs) - len(failed)} of {len(pairs)} pairs matched; failed: {', '.join(failed)}")
    print(f"{len(pairs)} of {len(pairs)} pairs matched into {out}")
    return 0
