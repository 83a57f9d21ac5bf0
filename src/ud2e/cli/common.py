"""Helpers shared by the sub-commands: errors, help texts, threads, devices, warnings."""

from __future__ import annotations

import argparse
import sys

DEVICE_HELP = "where the network runs: auto (a CUDA GPU when one is available, else the CPU), cpu, cuda or cuda:N"


class UsageError(ValueError):
    """An error in what the user asked for; printed as one line, exit code 2."""


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Appends "(default: X)" to every option's help that does not state its default itself.

    Flags (off unless given) and required options have no default to state; an option whose default is
    None says in its own words what happens without it ("default: the bundled model").
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        flag = isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))
        if (not action.option_strings or action.required or flag or "default" in text.lower()
                or action.default in (None, argparse.SUPPRESS)):
            return text
        return f"{text} (default: %(default)s)"


def add_device_argument(p: argparse.ArgumentParser) -> None:
    """--device, with the one default every command shares ("auto")."""
    p.add_argument("--device", default="auto", help=DEVICE_HELP)


def add_threads_argument(p: argparse.ArgumentParser) -> None:
    """--threads (torch CPU threads)."""
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's own choice)")


def set_threads(threads: int | None) -> None:
    import torch

    if threads is not None:
        if threads < 1:
            raise UsageError(f"--threads must be >= 1, got {threads}")
        torch.set_num_threads(threads)


def pick_device(name: str | None):
    import torch

    if name in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise UsageError(f"--device {name}: no CUDA device is available")
    try:
        return torch.device(name)
    except RuntimeError as err:
        raise UsageError(f"--device {name!r}: {err}") from None


def print_warnings(command: str, warnings, *, quiet: bool = False, prefix: str = "") -> None:
    """Each warning as one line on stderr, `ud2e COMMAND: warning: ...` (nothing with `quiet`)."""
    if quiet:
        return
    for line in warnings:
        text = " ".join(str(line).split())
        print(f"ud2e {command}: warning: {prefix}{text}", file=sys.stderr)


def summary_line(summary) -> str:
    """A result dict as one `key: value` line (floats to 4 significant digits)."""
    if isinstance(summary, dict):
        return ", ".join(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}" for k, v in summary.items())
    return str(summary)
