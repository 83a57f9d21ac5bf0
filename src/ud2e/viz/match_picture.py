"""The picture of a match: source, target coloured through the correspondence, and the deformed source.

The source is painted with a smooth colour map of its own positions (`position_colors`); every target vertex
takes the colour of the source vertex whose deformed position is nearest to it, so matching body parts show the
same colours. Meshes above `max_faces` are drawn from a decimated copy (vertex colours and positions averaged
over the vertices each decimated vertex stands for); point clouds above `max_points` from a subsample.

Shapes: source (V, 3), target (W, 3), deformed (V, 3).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from jaxtyping import Float
from scipy.spatial import cKDTree

from ud2e.mesh.decimate import decimate_mesh
from ud2e.mesh.io import Mesh
from ud2e.viz.render import Panel, position_colors, render_panels

__all__ = ["match_colors", "render_match_picture"]


def match_colors(
    source_verts: Float[np.ndarray, "V 3"], deformed: Float[np.ndarray, "V 3"], target_verts: Float[np.ndarray, "W 3"]
) -> tuple[np.ndarray, np.ndarray]:
    """Colours of the source (its position map) and of the target (of the nearest deformed source vertex).

    Args:
        source_verts: (V, 3) source at rest.
        deformed: (V, 3) the source deformed onto the target.
        target_verts: (W, 3) target.

    Returns:
        (V, 3) source colours and (W, 3) target colours, in [0, 1].
    """
    if deformed.shape != source_verts.shape:
        raise ValueError(f"deformed must be {source_verts.shape} like the source, got {deformed.shape}")
    colors = position_colors(source_verts)
    nearest = cKDTree(deformed).query(target_verts)[1]
    return colors, colors[nearest]


def _for_drawing(
    verts: np.ndarray, faces: np.ndarray, colors: np.ndarray, max_faces: int, max_points: int,
    reduction: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """A drawable copy: decimated (mesh) or subsampled (point cloud) when too large; the reduction is returned
    so that a second pose of the same mesh (the deformed source) can be reduced the same way."""
    if len(faces) == 0:
        if len(verts) <= max_points:
            return verts, faces, colors, None
        keep = np.random.default_rng(0).choice(len(verts), size=max_points, replace=False)
        return verts[keep], faces, colors[keep], None
    if reduction is None:
        if len(faces) <= max_faces:
            return verts, faces, colors, None
        decimation = decimate_mesh(verts, faces, target_verts=max(4, max_faces // 2))
        reduction = (decimation.vertex_map, decimation.faces)
    vertex_map, small_faces = reduction
    size = max(int(vertex_map.max()), int(small_faces.max())) + 1
    count = np.maximum(np.bincount(vertex_map, minlength=size), 1)[:, None]

    def mean(x: np.ndarray) -> np.ndarray:
        return np.stack([np.bincount(vertex_map, weights=x[:, c], minlength=len(count)) for c in range(3)], 1) / count

    return mean(verts), small_faces, mean(colors), reduction


def render_match_picture(
    path: str | Path,
    source: Mesh,
    target: Mesh,
    deformed: Float[np.ndarray, "V 3"],
    *,
    title: str = "",
    max_faces: int = 30000,
    max_points: int = 30000,
) -> Path:
    """Render source | target (coloured through the match) | deformed source into one PNG (atomically).

    Args:
        path: the PNG to write.
        source: the source mesh at rest.
        target: the target mesh or point cloud.
        deformed: (V, 3) the source deformed onto the target (in the target's frame).
        title: a line above the panels.
        max_faces: meshes with more faces are drawn decimated.
        max_points: point clouds with more points are drawn subsampled.

    Returns:
        `path`.
    """
    deformed = np.asarray(deformed, dtype=np.float64)
    src_colors, tgt_colors = match_colors(source.verts, deformed, target.verts)
    s_verts, s_faces, s_colors, reduction = _for_drawing(source.verts, source.faces, src_colors, max_faces, max_points)
    d_verts, d_faces, d_colors, _ = _for_drawing(deformed, source.faces, src_colors, max_faces, max_points, reduction)
    t_verts, t_faces, t_colors, _ = _for_drawing(target.verts, target.faces, tgt_colors, max_faces, max_points)
    panels = [
        Panel(s_verts, s_faces, s_colors, "source"),
        Panel(t_verts, t_faces, t_colors, "target (colours through the match)"),
        Panel(d_verts, d_faces, d_colors, "source deformed onto the target"),
    ]
    return render_panels(panels, path, title=title)
