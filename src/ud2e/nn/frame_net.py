"""The frame estimator's networks: two small point networks, one that picks among the 24 axis rotations of a
body's principal frame and one that corrects a nearly upright body by a small rotation.

Both read an unordered point set (a PointNet: a shared per-point MLP, max- and mean-pooled, then an MLP), each
normalised inside `forward` to its centroid and its root-mean-square radius, so that position and scale never
reach the weights; with `FrameNetConfig.normals`, every point also carries its unit normal (columns 3-5).
`FrameNets.coarse` gives 24 logits (`ud2e.mesh.principal_axes.AXIS_ROTATIONS`);
`FrameNets.fine` gives a 6-D rotation (`ud2e.deform.rotation`) that brings its input upright and facing +Z.

Shapes: points (B, P, 3), or (B, P, 6) with normals -> logits (B, 24) or rotation (B, 3, 3).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from jaxtyping import Float
from torch import Tensor, nn

from ud2e.deform.rotation import rotation_6d_to_matrix

__all__ = ["FrameNetConfig", "FrameNets", "PointNet", "normalise_points"]


@dataclass(frozen=True)
class FrameNetConfig:
    """Widths of both point networks: the per-point MLP (`point_widths`) and the MLP after pooling (`head`);
    `normals`: each point comes with its unit normal."""

    point_widths: tuple[int, ...] = (64, 128, 256)
    head: int = 256
    normals: bool = False

    @property
    def channels(self) -> int:
        return 6 if self.normals else 3

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> FrameNetConfig:
        return cls(point_widths=tuple(values["point_widths"]), head=int(values["head"]),
                   normals=bool(values.get("normals", False)))


def normalise_points(points: Float[Tensor, "B P C"]) -> Float[Tensor, "B P C"]:
    """Each point set's positions (the first 3 columns) moved to their centroid and scaled to unit
    root-mean-square radius; any other columns (normals) as they were."""
    xyz = points[..., :3]
    centred = xyz - xyz.mean(dim=1, keepdim=True)
    radius = centred.square().sum(dim=2).mean(dim=1).sqrt().clamp_min(1e-8)
    return torch.cat([centred / radius[:, None, None], points[..., 3:]], dim=2)


def _mlp(widths: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(widths) - 2:
            layers += [nn.LayerNorm(b), nn.ReLU()]
    return nn.Sequential(*layers)


class PointNet(nn.Module):
    """A per-point MLP, max- and mean-pooled over the points, then an MLP to `outputs` numbers."""

    def __init__(self, outputs: int, config: FrameNetConfig = FrameNetConfig()):
        super().__init__()
        widths = [config.channels, *config.point_widths]
        self.points = nn.Sequential(_mlp(widths), nn.LayerNorm(widths[-1]), nn.ReLU())
        self.head = _mlp([2 * widths[-1], config.head, config.head, outputs])

    def forward(self, points: Float[Tensor, "B P D"]) -> Float[Tensor, "B C"]:
        feats = self.points(normalise_points(points))  # (B, P, C)
        return self.head(torch.cat([feats.amax(dim=1), feats.mean(dim=1)], dim=1))


class FrameNets(nn.Module):
    """The coarse classifier over the 24 axis rotations and the fine rotation regressor."""

    def __init__(self, config: FrameNetConfig = FrameNetConfig()):
        super().__init__()
        self.config = config
        self.coarse = PointNet(24, config)
        self.fine = PointNet(6, config)
        last = self.fine.head[-1]
        nn.init.zeros_(last.weight)  # the correction starts at the identity: training only ever has to learn
        nn.init.zeros_(last.bias)  # the turn, never undo a random one

    def classify(self, points: Float[Tensor, "B P D"]) -> Float[Tensor, "B 24"]:
        """Logits over AXIS_ROTATIONS for points in their principal frame: which one makes them canonical."""
        return self.coarse(points)

    def correct(self, points: Float[Tensor, "B P D"]) -> Float[Tensor, "B 3 3"]:
        """The rotation that brings nearly canonical points to canonical (apply as `points @ R.T`)."""
        return rotation_6d_to_matrix(self.fine(points) + _IDENTITY_6D.to(points))


_IDENTITY_6D = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])  # the fine head's output is added to it
