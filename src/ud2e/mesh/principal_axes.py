"""A shape's principal axes, the 24 axis-aligned rotations, and angles between rotations.

A body in any orientation, put into the frame of its principal axes (largest spread first), differs from the
canonical frame (Y up, facing +Z) by a rotation that is close to one of the 24 rotations mapping coordinate
axes onto coordinate axes, whatever orientation it arrived in: the principal frame turns an SO(3) question
into a choice among 24 candidates plus a small correction (`ud2e.core.frame_estimator`). The axes' signs are
fixed by the sign of the third moment along each, so that the same shape in two orientations gets the same
principal-frame points as long as those moments are not near zero.

Rotations act on column vectors: `points @ R.T` applies R to every row.

Shapes: points (P, 3); rotations (3, 3) or (24, 3, 3).
"""

from __future__ import annotations

import itertools

import numpy as np
from jaxtyping import Float

__all__ = ["AXIS_ROTATIONS", "nearest_axis_rotation", "principal_frame", "random_rotations", "rotation_angle"]


def _axis_rotations() -> np.ndarray:
    found = []
    for order in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            rot = np.zeros((3, 3))
            rot[np.arange(3), order] = signs
            if np.linalg.det(rot) > 0:
                found.append(rot)
    return np.stack(found)


AXIS_ROTATIONS = _axis_rotations()  # (24, 3, 3): the rotation group of the cube, the identity first


def principal_frame(points: Float[np.ndarray, "P 3"]) -> tuple[np.ndarray, np.ndarray]:
    """The centroid of `points` and the rotation onto their principal axes.

    Args:
        points: (P, 3) positions, P >= 4.

    Returns:
        center (3,) and rotation (3, 3), det +1, whose rows are the axes of largest, middle and smallest
        spread: `(points - center) @ rotation.T` are the principal-frame coordinates. The first two axes
        point where the third moment along them is positive; the third completes a right-handed frame.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 4:
        raise ValueError(f"points must be (P, 3) with P >= 4, got {points.shape}")
    center = points.mean(axis=0)
    centred = points - center
    _, vectors = np.linalg.eigh(centred.T @ centred)
    axes = vectors[:, ::-1].T.copy()  # rows, largest spread first
    for i in range(2):
        if np.sum((centred @ axes[i]) ** 3) < 0:
            axes[i] = -axes[i]
    axes[2] = np.cross(axes[0], axes[1])
    return center, axes


def nearest_axis_rotation(rotation: Float[np.ndarray, "3 3"]) -> int:
    """Index into AXIS_ROTATIONS of the axis-aligned rotation at the smallest angle from `rotation`."""
    traces = np.einsum("kij,ij->k", AXIS_ROTATIONS, np.asarray(rotation, dtype=np.float64))
    return int(np.argmax(traces))  # the angle falls as the trace of A^T R rises


def rotation_angle(a: Float[np.ndarray, "*a 3 3"], b: Float[np.ndarray, "*b 3 3"]) -> np.ndarray | float:
    """The angle in degrees of the rotation taking `b` to `a` (0-180), for each pair (batches broadcast; a float
    for a single pair)."""
    trace = np.einsum("...ij,...ij->...", np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    return np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


def random_rotations(rng: np.random.Generator, count: int, max_degrees: float = 180.0) -> np.ndarray:
    """`count` random rotations (count, 3, 3): uniform on SO(3) for max_degrees = 180, else about a uniform
    random axis by an angle uniform in [0, max_degrees]."""
    if max_degrees >= 180.0:
        quats = rng.normal(size=(count, 4))
        quats /= np.linalg.norm(quats, axis=1, keepdims=True)
        w, x, y, z = quats.T
        return np.stack([
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ], axis=1)
    axes = rng.normal(size=(count, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.radians(rng.uniform(0.0, max_degrees, size=count))
    cross = np.zeros((count, 3, 3))
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
    cross -= cross.transpose(0, 2, 1)
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    return np.eye(3) + s * cross + (1 - c) * cross @ cross  # Rodrigues
