"""Helpers shared by the sub-commands: errors, threads, devices."""

from __future__ import annotations


class UsageError(ValueError):
    """An error in what the user asked for; printed as one line, exit code 2."""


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


def summary_line(summary) -> str:
    """A result dict as one `key: value` line (floats to 4 significant digits)."""
    if isinstance(summary, dict):
        return ", ".join(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}" for k, v in summary.items())
    return str(summary)
