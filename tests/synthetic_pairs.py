"""Tiny training data and configurations shared by the trainer tests (imported as `tests.synthetic_pairs`).

Bodies come from the shipped 2757-vertex body model (`ud2e.data.body_model`, "small"), posed with the
synthetic-data pose sampler and decimated once with ud2e.mesh.decimate, so training steps take a few ms.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ud2e.config import GeometryConfig, ModelConfig, RunConfig, TrainConfig
from ud2e.data.posed import ShapeList, one_person_poses  # noqa: F401 (re-exported)

TINY_MODEL = ModelConfig(
    channels=(8, 8, 8, 8), global_dim=16, canonical_dim=4, intrinsic_hidden=16, extrinsic_hidden=(16, 16),
    decoder_channels=16, head_hidden=16, aligned_ei_ae=True,
)


def tiny_config(decimate_to: int = 500, model: ModelConfig = TINY_MODEL, **train) -> RunConfig:
    """A run small enough for unit tests: tiny network, 4 levels, no workers, checkpoints every 4 steps."""
    settings = dict(steps=8, workers=0, val_every=4, val_pairs=2, checkpoint_every=4, log_every=2,
                    cycle_min_steps=0, cycle_patience=1, cycle_max_fraction=1.0)
    settings.update(train)
    return RunConfig(name="tiny", model=model, geometry=GeometryConfig(decimate_to=decimate_to, levels=4),
                     train=TrainConfig(**settings))


# The in-memory dataset and the posed bodies live in the library (benchmarks use them too).
body_shapes = one_person_poses


def body_dataset(n: int = 6, **kwargs) -> ShapeList:
    """`body_shapes` as a dataset."""
    return ShapeList(body_shapes(n, **kwargs))


def model_weights(run_dir: str | Path) -> dict[str, torch.Tensor]:
    """The network state (parameters and buffers) in a run's checkpoint."""
    from ud2e.core.checkpoint import load_checkpoint

    return load_checkpoint(Path(run_dir) / "checkpoint.pt")["model"]


def assert_same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, f"{len(different)} tensors differ, e.g. {different[:3]}"


def distributed_main(config_path: str, data: str, val_data: str, out_dir: str, dump_dir: str) -> None:
    """One rank of a DDP run of `ud2e.train.loop.train` (started by torchrun); saves its final weights and summary.

    Run as `python -m torch.distributed.run --nproc_per_node 2 -m tests.synthetic_pairs ARGS` from the
    repository root by tests/test_distributed.py: every rank writes `dump_dir/rank<RANK>.pt`.
    """
    import os

    from ud2e.config import load_config
    from ud2e.data.spec import open_dataset
    from ud2e.train.loop import train

    torch.set_num_threads(1)
    weights: dict[str, torch.Tensor] = {}
    summary = train(load_config(config_path), open_dataset(data), out_dir, val_dataset=open_dataset(val_data),
                    device=torch.device("cpu"), progress=False,
                    on_finish=lambda model: weights.update({k: v.clone() for k, v in model.state_dict().items()}))
    torch.save({"weights": weights, "summary": summary}, Path(dump_dir) / f"rank{os.environ['RANK']}.pt")


if __name__ == "__main__":
    import sys

    distributed_main(*sys.argv[1:])


def match_config(decimate_to: int = 300) -> RunConfig:
    """The untrained network of the matching and CLI tests: tiny widths, the paper's layers, one decimation size."""
    model = ModelConfig(channels=(8, 8, 8, 8), global_dim=16, canonical_dim=4, intrinsic_hidden=16,
                        extrinsic_hidden=(16, 16), decoder_channels=8, head_hidden=8)
    return RunConfig(name="tiny", model=model, geometry=GeometryConfig(decimate_to=decimate_to))


@torch.no_grad()
def deformed_source(model, src, tgt) -> np.ndarray:
    """The full-resolution source of a pair of `PreparedShape`s deformed onto the target by `model` (one
    direction), or only centred on the target when `model` is None (the identity baseline)."""
    from ud2e.core.inference import deform_full_resolution, full_resolution_source_anchors

    if model is None:
        return src.verts - src.center + tgt.center
    out = model(src.prepared.inputs, tgt.prepared.inputs, both_directions=False)
    anchors = full_resolution_source_anchors(src)
    return deform_full_resolution(src, tgt.center, out.transforms_st, anchors).numpy().astype(np.float64)
