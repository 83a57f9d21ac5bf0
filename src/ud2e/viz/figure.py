"""Writing matplotlib figures: atomically, so a killed job never leaves half a PNG."""

from __future__ import annotations

import os
from pathlib import Path


def save_figure(fig, path: str | Path, *, dpi: int = 110) -> Path:
    """Save `fig` as a PNG beside `path`, move it into place, and close the figure."""
    import matplotlib.pyplot as plt

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    try:
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path
