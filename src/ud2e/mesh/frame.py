"""The frame and units the network expects: metres, Y up, facing +Z; and how inputs are brought into it.

The bundled model was trained on bodies in metres, standing along +Y, facing +Z (+X the body's left). An
input in other units or with another up axis is rotated and scaled into that frame before matching, and the
outputs go back to the input's own frame and units.

Up axes: a proper rotation R (det +1) maps the named axis onto +Y, `R @ v` for every vertex v:
    "y": identity; "-y": 180 degrees about X (upside down);
    "z": (x, y, z) -> (x, z, -y), 90 degrees about X, so a Z-up body facing -Y (Blender's front) faces +Z;
    "-z": (x, y, z) -> (x, -z, y); "x": (x, y, z) -> (-y, x, z); "-x": (x, y, z) -> (y, -x, z).

Units: "auto" takes a mesh whose bounding-box diagonal is 0.8-3 as metres and scales any other to a
1.9 diagonal (a standing adult), each input on its own; "m", "cm", "mm", "in" give the factor to metres.

Shapes: verts (V, 3), rotation (3, 3).
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np
from jaxtyping import Float

__all__ = ["UNIT_FACTORS", "UpAxis", "Units", "human_scale", "input_scale", "up_axis_rotation", "validate_frame", "yaw_rotation"]

UpAxis = Literal["y", "z", "x", "-y", "-z", "-x"]
Units = Literal["auto", "m", "cm", "mm", "in"]
UNIT_FACTORS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
TYPICAL_DIAGONAL = 1.9  # metres: bounding-box diagonal of a standing adult
DIAGONAL_RANGE = (0.8, 3.0)  # bounding-box diagonals taken as already in metres

_ROTATIONS = {
    "y": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    "-y": ((1, 0, 0), (0, -1, 0), (0, 0, -1)),
    "z": ((1, 0, 0), (0, 0, 1), (0, -1, 0)),
    "-z": ((1, 0, 0), (0, 0, -1), (0, 1, 0)),
    "x": ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    "-x": ((0, 1, 0), (-1, 0, 0), (0, 0, 1)),
}


def validate_frame(up_axis: str, units: str, *, what: str = "up_axis") -> None:
    """Raise ValueError unless `up_axis` is an UpAxis and `units` a Units value."""
    if up_axis not in get_args(UpAxis):
        raise ValueError(f"{what} must be one of {', '.join(get_args(UpAxis))}; got {up_axis!r}")
    if units not in get_args(Units):
        raise ValueError(f"units must be one of {', '.join(get_args(Units))}; got {units!r}")


def up_axis_rotation(axis: str) -> Float[np.ndarray, "3 3"]:
    """The rotation taking `axis` ("y", "z", "x", "-y", "-z", "-x") onto +Y (see the module docstring)."""
    if axis not in _ROTATIONS:
        raise ValueError(f"up axis must be one of {', '.join(_ROTATIONS)}; got {axis!r}")
    return np.array(_ROTATIONS[axis], dtype=np.float64)


def yaw_rotation(degrees: float | int) -> Float[np.ndarray, "3 3"]:
    """The rotation by `degrees` about the network's vertical +Y (right-handed: +Z turns towards +X)."""
    angle = np.radians(degrees)
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def human_scale(verts: Float[np.ndarray, "V 3"]) -> float:
    """Factor bringing a mesh to human size: 1 when its bbox diagonal is in DIAGONAL_RANGE, else 1.9 / diagonal."""
    diagonal = float(np.linalg.norm(verts.max(axis=0) - verts.min(axis=0)))
    if diagonal == 0.0:
        raise ValueError(f"mesh has zero size: all {len(verts)} vertices are at {verts[0].tolist()}")
    return 1.0 if DIAGONAL_RANGE[0] <= diagonal <= DIAGONAL_RANGE[1] else TYPICAL_DIAGONAL / diagonal


def input_scale(verts: Float[np.ndarray, "V 3"], units: str) -> float:
    """Factor to the network's units for one input: `human_scale` for "auto", else the unit's factor to metres."""
    if units == "auto":
        return human_scale(verts)
    if units not in UNIT_FACTORS:
        raise ValueError(f"units must be one of auto, {', '.join(UNIT_FACTORS)}; got {units!r}")
    return UNIT_FACTORS[units]
