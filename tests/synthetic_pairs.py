"""Tiny training data and configurations shared by the trainer tests (imported as `tests.synthetic_pairs`).

Bodies come from the shipped 2757-vertex body model (`ud2e.data.body_model`, "small"), posed with the
synthetic-data pose sampler and decimated once with ud2e.mesh.decimate, so training steps take a few ms.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import torch

from ud2e.config import GeometryConfig, ModelConfig, RunConfig, TrainConfig
from ud2e.data.shape import Shape

TINY_MODEL = ModelConfig(
    channels=(8, 8, 8, 8), global_dim=16, canonical_dim=4, intrinsic_hidden=16, extrinsic_hidden=(16, 16),
    decoder_channels=16, head_hidden=16,
)


def tiny_config(decimate_to: int = 500, model: ModelConfig = TINY_MODEL, **train) -> RunConfig:
    """A run small enough for unit tests: tiny network, 4 levels, no workers, checkpoints every 4 steps."""
    settings = dict(steps=8, workers=0, val_every=4, val_pairs=2, checkpoint_every=4, log_every=2,
                    cycle_min_steps=0, cycle_patience=1, cycle_max_fraction=1.0)
    settings.update(train)
    return RunConfig(name="tiny", model=model, geometry=GeometryConfig(decimate_to=decimate_to, levels=4),
                     train=TrainConfig(**settings))


class ShapeList:
    """A dataset held in memory: `len`, `[i] -> Shape` and `.name`, like the ud2e.data loaders."""

    scale_to_metres = 1.0

    def __init__(self, shapes, name: str = "test-bodies") -> None:
        self.shapes = tuple(shapes)
        self.name = name

    def __len__(self) -> int:
        return len(self.shapes)

    def __getitem__(self, i: int) -> Shape:
        return self.shapes[i]


@functools.lru_cache(maxsize=8)
def body_shapes(
    n: int = 6, *, mode: str = "gait", seed: int = 0, decimate_to: int = 500, amplitude: float = 1.0
) -> tuple[Shape, ...]:
    """`n` poses of one person (ground truth: one topology, `arange(V)`), decimated to `decimate_to`.

    `amplitude` scales every joint angle of the sampled poses (0: all in the rest pose).
    """
    import dataclasses

    from ud2e.data import body_model, poses
    from ud2e.mesh.decimate import decimate_mesh

    body = body_model.load_body_model("small")
    rng = np.random.default_rng(seed)
    phenotypes = body_model.sample_phenotypes(rng)
    samples = []
    for _ in range(n):
        s = poses.sample_pose(rng, mode)
        parts = ("left", "right", "central")
        scaled = {part: {k: amplitude * v for k, v in getattr(s, part).items()} for part in parts}
        samples.append(dataclasses.replace(s, **scaled))
    transforms = np.stack([poses.pose_parameters(s, body.bone_labels) for s in samples])
    posed = body.pose([phenotypes] * n, transforms)
    shapes = []
    for k, verts in enumerate(posed):
        dec = decimate_mesh(verts.astype(np.float64), body.faces, target_verts=decimate_to)
        shapes.append(Shape(name=f"body_{k}", verts=verts, faces=body.faces,
                            gt_index=np.arange(len(verts), dtype=np.int64), decimated=dec))
    return tuple(shapes)


def body_dataset(n: int = 6, **kwargs) -> ShapeList:
    """`body_shapes` as a dataset."""
    return ShapeList(body_shapes(n, **kwargs))


def model_weights(run_dir: str | Path) -> dict[str, torch.Tensor]:
    """The network state (parameters and buffers) in a run's checkpoint."""
    from ud2e.checkpoint import load_checkpoint

    return load_checkpoint(Path(run_dir) / "checkpoint.pt")["model"]


def assert_same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, f"{len(different)} tensors differ, e.g. {different[:3]}"


def distributed_main(config_path: str, data: str, val_data: str, out_dir: str, dump_dir: str) -> None:
    """One rank of a DDP run of `ud2e.train.train` (started by torchrun); saves its final weights and summary.

    Run as `python -m torch.distributed.run --nproc_per_node 2 -m tests.synthetic_pairs ARGS` from the
    repository root by tests/test_distributed.py: every rank writes `dump_dir/rank<RANK>.pt`.
    """
    import os

    from ud2e.config import load_config
    from ud2e.data.spec import open_dataset
    from ud2e.train import train

    torch.set_num_threads(1)
    weights: dict[str, torch.Tensor] = {}
    summary = train(load_config(config_path), open_dataset(data), out_dir, val_dataset=open_dataset(val_data),
                    device=torch.device("cpu"), progress=False,
                    on_finish=lambda model: weights.update({k: v.clone() for k, v in model.state_dict().items()}))
    torch.save({"weights": weights, "summary": summary}, Path(dump_dir) / f"rank{os.environ['RANK']}.pt")


if __name__ == "__main__":
    import sys

    distributed_main(*sys.argv[1:])
