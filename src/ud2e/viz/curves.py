"""PCK curves (fraction of correspondences within a threshold) as a PNG, with matplotlib's Agg backend.

Shapes: thresholds (T,), each curve (T,) of fractions in [0, 1].
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np


def plot_pck(
    thresholds: Sequence[float] | np.ndarray,
    curves: Mapping[str, Sequence[float] | np.ndarray],
    path: str | Path,
    *,
    xlabel: str = "geodesic error / sqrt(area)",
    title: str = "",
    dashed: Sequence[str] = ("identity",),
) -> Path:
    """Draw one line per curve and write the PNG atomically.

    Args:
        thresholds: (T,) increasing error thresholds (the x axis).
        curves: label -> (T,) fraction of correspondences with error <= each threshold.
        path: output .png.
        xlabel: what the thresholds measure.
        title: figure title.
        dashed: labels drawn dashed (baselines), so that a curve equal to one stays visible.

    Returns:
        The written path.
    """
    x = np.asarray(thresholds, dtype=np.float64)
    if x.ndim != 1 or len(x) < 2 or np.any(np.diff(x) <= 0):
        raise ValueError(f"thresholds must be (T,) increasing with T >= 2, got shape {x.shape}")
    if not curves:
        raise ValueError("plot_pck needs at least one curve")
    ys = {}
    for label, y in curves.items():
        y = np.asarray(y, dtype=np.float64)
        if y.shape != x.shape or np.any((y < 0) | (y > 1)):
            raise ValueError(f"curve {label!r} must be ({len(x)},) fractions in [0, 1], got shape {y.shape}")
        ys[label] = y
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.6))
    for label, y in ys.items():
        ax.plot(x, y, label=label, linewidth=1.8, linestyle="--" if label in dashed else "-")
    ax.set_xlim(x[0], x[-1])
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of correspondences")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path
