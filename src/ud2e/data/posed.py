"""Small in-memory datasets of one synthetic person in several poses, for probes, tests and curricula.

`one_person_poses` poses the shipped 2757-vertex body model (`ud2e.data.body_model`, "small") with the
synthetic-data pose sampler and decimates each body once, so training steps on it take a few ms. Every body
has the same topology, so its ground truth is `arange(V)`. `ShapeList` holds any shapes as a dataset.

Shapes: `Shape.verts` (2757, 3) float32 metres, Y up; `Shape.decimated` at `decimate_to` vertices.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterable

import numpy as np

from ud2e.data.shape import Shape


class ShapeList:
    """Shapes held in memory as a dataset: `len`, `[i] -> Shape` and `.name`, like the ud2e.data loaders.

    Args:
        shapes: the shapes, in order.
        name: the dataset's name.
    """

    scale_to_metres = 1.0

    def __init__(self, shapes: Iterable[Shape], name: str = "posed-bodies") -> None:
        self.shapes = tuple(shapes)
        self.name = name

    def __len__(self) -> int:
        return len(self.shapes)

    def __getitem__(self, i: int) -> Shape:
        return self.shapes[i]


@functools.lru_cache(maxsize=8)
def one_person_poses(
    n: int = 6, *, mode: str = "gait", seed: int = 0, decimate_to: int = 500, amplitude: float = 1.0
) -> tuple[Shape, ...]:
    """`n` poses of one seeded person, each decimated to `decimate_to` vertices.

    Args:
        n: number of poses.
        mode: the pose sampler's mode ("gait", "random", ... see `ud2e.data.poses.sample_pose`).
        seed: seeds the person's phenotype and then the poses.
        decimate_to: vertices of the stored decimation (what the network trains on).
        amplitude: scales every sampled joint angle (0: all bodies in the rest pose).

    Returns:
        The shapes `body_0` ... `body_{n-1}`, full resolution 2757 vertices, ground truth `arange(2757)`.
    """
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
