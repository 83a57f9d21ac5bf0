"""What `Matcher.match` accepts as a shape: a file path, a `trimesh.Trimesh` (or `PointCloud`), or arrays.

Every form ends as a validated `Mesh` in its own frame and units, its vertex order untouched (files as
`ud2e.mesh.io.load_mesh` reads them: STL corners merged), plus the warnings of loading and validation and
of the scene checks (`ud2e.mesh.checks`: many components, a stray part).

Shapes: verts (V, 3), faces (F, 3) or None / (0, 3) for a point cloud.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Union

import numpy as np

from ud2e.mesh.checks import component_warnings
from ud2e.mesh.io import Mesh, load_mesh_with_notes
from ud2e.mesh.validate import validate_mesh

__all__ = ["LoadedInput", "MeshInput", "load_input"]

MeshInput = Union[str, "os.PathLike[str]", Any]  # also trimesh.Trimesh / PointCloud, (verts, faces), (V, 3) array


@dataclass(frozen=True)
class LoadedInput:
    """One input shape, validated.

    Attributes:
        mesh: the validated mesh (vertices in file or array order).
        name: how reports name it: the path, or "Trimesh (V vertices)" / "array (V vertices)".
        path: the file it came from, or None.
        warnings: lines from loading, validation and the scene checks, each naming the shape.
    """

    mesh: Mesh
    name: str
    path: Path | None
    warnings: tuple[str, ...]


def _arrays(value: Any, role: str) -> tuple[np.ndarray, np.ndarray | None, str]:
    trimesh = sys.modules.get("trimesh")  # a trimesh object means trimesh is imported: no import needed here
    if trimesh is not None and isinstance(value, trimesh.Trimesh):
        return np.asarray(value.vertices), np.asarray(value.faces), f"Trimesh ({len(value.vertices)} vertices)"
    if trimesh is not None and isinstance(value, trimesh.PointCloud):
        return np.asarray(value.vertices), None, f"PointCloud ({len(value.vertices)} vertices)"
    if isinstance(value, tuple) and len(value) == 2:
        verts, faces = value
        return np.asarray(verts), None if faces is None else np.asarray(faces), f"array ({len(verts)} vertices)"
    if isinstance(value, np.ndarray):
        return value, None, f"array ({len(value)} vertices)"
    raise TypeError(f"the {role} must be a file path, a trimesh.Trimesh or PointCloud, (verts, faces) arrays or a "
                    f"(V, 3) point array; got {type(value).__name__}")


def load_input(value: MeshInput, role: str, *, allow_point_cloud: bool) -> LoadedInput:
    """Load and validate one shape given in any accepted form.

    Args:
        value: a path, a trimesh object, (verts, faces) or a (V, 3) array of points.
        role: "source", "target" or "template" (for messages).
        allow_point_cloud: accept a shape without faces.

    Raises:
        ValueError: unreadable, invalid or (where not allowed) a point cloud.
        TypeError: a value of no accepted type.
    """
    if isinstance(value, (str, os.PathLike)):
        path = Path(value)
        mesh, notes = load_mesh_with_notes(path)
        verts, faces, name, label = mesh.verts, mesh.faces, str(path), f"{role} {path}"
    else:
        path, notes = None, ()
        verts, faces, name = _arrays(value, role)
        label = f"{role} {name}"
    fixed, report = validate_mesh(verts, faces, name=label)
    if fixed.is_point_cloud and not allow_point_cloud:
        raise ValueError(f"{label} is a point cloud (no faces); the {role} must be a triangle mesh")
    scene = component_warnings(fixed.verts, fixed.faces, label)
    plain = f"{label}: {report.num_components} connected components"
    found = [w for w in report.warnings if not (scene and w == plain)]  # the scene check says it in more detail
    return LoadedInput(fixed, name, path, (*(f"{role} {n}" for n in notes), *found, *scene))
