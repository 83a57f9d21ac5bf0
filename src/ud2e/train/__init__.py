"""The training flow: the loop (`loop.train`), its pair stream and its validation.

Entry point: `ud2e.train.train(config, dataset, out_dir, ...)` (`ud2e train`).
"""

from ud2e.train.loop import train

__all__ = ["train"]
