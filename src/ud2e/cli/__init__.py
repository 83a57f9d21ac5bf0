"""The `ud2e` command line: the only package that picks devices, threads and paths.

Each sub-command lives in its own module here with `add_parser(subparsers)` and `run(args) -> int`.
Every expected error (bad input, missing files, wrong options) becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ud2e import __version__
from ud2e.cli.common import DefaultsHelpFormatter, UsageError

COMMANDS = ("demo", "match", "synth", "teach", "train", "self-train", "train-frame", "retrieve", "transfer", "interpolate", "evaluate", "ablate")

__all__ = ["COMMANDS", "UsageError", "build_parser", "main", "run_command_line"]

FAST_EXIT = ("match", "demo")  # commands that have written and closed every file when main returns


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (`ud2e CMD: error: ...`) and exit code 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="ud2e", description="UD2E-Net: unsupervised dense shape correspondence. The bundled model expects "
        "human bodies in metres, Y up, facing +Z (see `ud2e match --help` for other units and axes).",
        formatter_class=DefaultsHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"ud2e {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"ud2e.cli.{name.replace('-', '_')}")
        p = module.add_parser(sub)
        p.formatter_class = DefaultsHelpFormatter
        p.set_defaults(func=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:  # --help, --version, or a usage error already printed as one line
        return done.code if isinstance(done.code, int) else 2
    try:
        return args.func(args)
    except ValueError as err:
        message = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"ud2e {args.command}: error: {message}", file=sys.stderr)
        return 2
    except OSError as err:  # the commands name the user's paths themselves; this is the last net
        from ud2e.outputs import describe_os_error

        where = f" ({err.filename})" if err.filename else ""
        print(f"ud2e {args.command}: error: {describe_os_error(err)}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ud2e {args.command}: interrupted", file=sys.stderr)
        return 130


def run_command_line() -> None:
    """The `ud2e` executable: `main` on sys.argv, then exit with its code.

    After `match` of one pair and `demo`, which have written and closed every file by then, the process ends
    without the interpreter's teardown of torch and the rest (about 0.6 s a call, benchmarks/match_speed.py);
    every other command, a `--pairs` batch included, exits normally, so that its atexit handlers (TensorBoard
    writers, worker pools and their semaphores) run.
    """
    import os

    code = main()
    if len(sys.argv) > 1 and sys.argv[1] in FAST_EXIT and "--pairs" not in sys.argv:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
