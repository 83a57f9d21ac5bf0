"""Centring and scaling meshes, reversibly, on numpy arrays and torch tensors alike.

A :class:`Normalization` maps ``x -> (x - center) / scale`` and back. By default a mesh is centred at its
bounding-box centre and scaled to a unit bounding-box diagonal; :meth:`Normalization.fit_pair` gives a source
and a target their own centres but one shared scale, so that their relative size survives.

Shapes:
    center (3,); verts (..., 3), numpy or torch; apply and undo keep shape, dtype and device.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from jaxtyping import Float
from torch import Tensor

__all__ = ["Normalization"]


@dataclass(frozen=True, eq=False)
class Normalization:
    """The similarity ``x -> (x - center) / scale``, with its inverse.

    Attributes:
        center: ``(3,)`` point moved to the origin (float64).
        scale: positive length that becomes 1.
    """

    center: Float[np.ndarray, "3"]
    scale: float

    def __post_init__(self) -> None:
        center = np.array(self.center, dtype=np.float64)
        if not np.isfinite(center).all():
            raise ValueError(f"Normalization center must be finite, got {center.tolist()}")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"Normalization scale must be a positive finite number, got {self.scale}")
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "scale", float(self.scale))

    @classmethod
    def fit(
        cls, verts: Float[np.ndarray, "V 3"] | Float[Tensor, "V 3"], *, scale: float | None = None
    ) -> Normalization:
        """Centre at the bounding-box centre of ``verts``; scale to a unit bounding-box diagonal or by ``scale``.

        Args:
            verts: ``(V, 3)`` vertex positions, numpy or torch.
            scale: ``None`` to use the bounding-box diagonal of ``verts`` (normalized diagonal = 1), or a
                given positive length (so that several meshes can share one scale).

        Returns:
            The fitted normalization.

        Raises:
            ValueError: for no vertices, non-finite coordinates, or (with ``scale=None``) a mesh of zero size.
        """
        points = _to_numpy(verts)
        if len(points) == 0:
            raise ValueError("cannot fit a Normalization to 0 vertices")
        if not np.isfinite(points).all():
            raise ValueError("cannot fit a Normalization: verts hold non-finite coordinates")
        low, high = points.min(axis=0), points.max(axis=0)
        if scale is None:
            scale = float(np.linalg.norm(high - low))
            if scale == 0.0:
                raise ValueError(
                    f"cannot fit a Normalization to a zero-size mesh: all {len(points)} vertices are at "
                    f"{low.tolist()}"
                )
        return cls(center=(low + high) / 2.0, scale=scale)

    @classmethod
    def fit_pair(
        cls,
        source: Float[np.ndarray, "V 3"] | Float[Tensor, "V 3"],
        target: Float[np.ndarray, "W 3"] | Float[Tensor, "W 3"],
    ) -> tuple[Normalization, Normalization]:
        """Normalize a source and a target with their own centres and the source's scale for both.

        Args:
            source: ``(V, 3)`` source vertices; its bounding-box diagonal becomes 1.
            target: ``(W, 3)`` target vertices, scaled by the same factor, so its size relative to the
                source is kept.

        Returns:
            ``(source_normalization, target_normalization)``.
        """
        source_norm = cls.fit(source)
        return source_norm, cls.fit(target, scale=source_norm.scale)

    def apply(
        self, verts: Float[np.ndarray, "*B 3"] | Float[Tensor, "*B 3"]
    ) -> Float[np.ndarray, "*B 3"] | Float[Tensor, "*B 3"]:
        """Map ``verts`` to ``(verts - center) / scale``, keeping type, dtype and device (differentiable).

        Args:
            verts: ``(..., 3)`` positions, numpy or torch.

        Returns:
            The normalized positions, same shape and kind as ``verts``.
        """
        return (verts - self._center_like(verts)) / self.scale

    def undo(
        self, verts: Float[np.ndarray, "*B 3"] | Float[Tensor, "*B 3"]
    ) -> Float[np.ndarray, "*B 3"] | Float[Tensor, "*B 3"]:
        """Map normalized positions back: ``verts * scale + center`` (the inverse of :meth:`apply`).

        Args:
            verts: ``(..., 3)`` normalized positions, numpy or torch.

        Returns:
            The positions in the original frame, same shape and kind as ``verts``.
        """
        return verts * self.scale + self._center_like(verts)

    def _center_like(self, verts: np.ndarray | Tensor) -> np.ndarray | Tensor:
        if isinstance(verts, Tensor):
            return torch.as_tensor(self.center, dtype=verts.dtype, device=verts.device)
        return self.center.astype(verts.dtype)


def _to_numpy(verts: np.ndarray | Tensor) -> np.ndarray:
    if isinstance(verts, Tensor):
        return verts.detach().to("cpu", torch.float64).numpy()
    return np.asarray(verts, dtype=np.float64)
