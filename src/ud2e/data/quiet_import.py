"""Importing anny without its dependencies talking on the console.

anny initializes NVIDIA Warp when imported: Warp prints a start-up banner and kernel-load lines on stdout
(which would mix with a command's own output) and, on a machine without a CUDA driver, a warning from its
native library on stderr. `import_anny` lowers Warp's log level to warnings before that happens and holds
back exactly that driver warning; every other line Warp or anny writes to stderr is passed on.

Shapes: none.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from types import ModuleType

__all__ = ["import_anny"]

DROPPED_NATIVE_LINES = ("Warp CUDA warning: Could not find or load the NVIDIA CUDA driver",)


@contextlib.contextmanager
def _filtered_native_stderr(dropped: tuple[str, ...]):
    """Send file descriptor 2 to a temporary file, then pass its lines on except those starting with `dropped`."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            held.seek(0)
            text = held.read().decode("utf-8", errors="replace")
            kept = [line for line in text.splitlines(keepends=True) if not line.startswith(dropped)]
            if kept:
                sys.stderr.write("".join(kept))
                sys.stderr.flush()


def import_anny() -> ModuleType:
    """`import anny`, quietly (see the module docstring); later calls return the imported module."""
    if "anny" in sys.modules:
        return sys.modules["anny"]
    import warp

    warp.config.log_level = warp.LOG_WARNING  # no banner, no "Module ... load on device" lines on stdout
    with _filtered_native_stderr(DROPPED_NATIVE_LINES):
        import anny

        import warp as wp

        wp.init()  # anny's modules call it on import; make sure the driver probe happens in here
    return anny
