"""The `ud2e` command line: the only package that picks devices, threads and paths.

Each sub-command lives in its own module here with `add_parser(subparsers)` and `run(args) -> int`.
Every expected error (bad input, missing files, wrong options) becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ud2e.cli.common import UsageError

COMMANDS = ("demo", "match", "synth", "train", "retrieve", "transfer", "interpolate", "evaluate", "ablate")

__all__ = ["COMMANDS", "UsageError", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ud2e", description="UD2E-Net: unsupervised dense shape correspondence")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"ud2e.cli.{name}")
        p = module.add_parser(sub)
        p.set_defaults(func=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError) as err:
        message = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"ud2e {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ud2e {args.command}: interrupted", file=sys.stderr)
        return 130
