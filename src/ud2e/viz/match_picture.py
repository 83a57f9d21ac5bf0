"""The picture of a match: source, target coloured through the saved map, the deformed source, and errors.

The source is painted with a smooth colour map of its own positions (`position_colors`). The target is
coloured through the correspondence itself (what correspondence.txt holds), never through a nearest-point
search of its own: a target vertex that source vertices map to takes their mean colour, and a target vertex
no source vertex maps to takes the colour of the nearest target vertex that one does. So a map that sends
everything to a few vertices shows a target in a few flat colours, and the panel title says which share of
the target the map reaches. With a ground truth, a fourth panel shows each source vertex's error.

Every shape is drawn in the network's frame (Y up, facing +Z), rotated by its up axis, from the front
(top row) and from its left side (bottom row). Meshes above `max_faces` are drawn from a decimated copy
(vertex colours and positions averaged over the vertices each decimated vertex stands for); point clouds
above `max_points` from a subsample.

Shapes: source (V, 3), target (W, 3), deformed (V, 3), correspondence (V,), errors (V,).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from jaxtyping import Float, Int
from scipy.spatial import cKDTree

from ud2e.mesh.decimate import decimate_mesh
from ud2e.mesh.frame import up_axis_rotation
from ud2e.mesh.io import Mesh
from ud2e.viz.render import Panel, position_colors, render_panels

__all__ = ["ERROR_TOP", "error_colors", "match_colors", "render_match_picture"]

ERROR_TOP = {"cm": 10.0, "mm": 100.0, "m": 0.1}  # the error panel's colour scale, 0 to this, per unit

VIEWS = (0.0, 90.0)  # front, left side
HIDDEN_GREY = 0.62  # source vertices without a counterpart in a partial target


def match_colors(
    source_verts: Float[np.ndarray, "V 3"], correspondence: Int[np.ndarray, " V"], target_verts: Float[np.ndarray, "W 3"],
    visible: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Colours of the source (its position map) and of the target (through the correspondence).

    Args:
        source_verts: (V, 3) source at rest.
        correspondence: (V,) target vertex of every source vertex.
        target_verts: (W, 3) target.
        visible: (V,) bool, for a partial target: the source vertices with a counterpart; the others are grey
            and colour no target vertex. None: all of them.

    Returns:
        (V, 3) source colours, (W, 3) target colours in [0, 1], and the share of target vertices the map hits.
    """
    if correspondence.shape != (len(source_verts),):
        raise ValueError(f"correspondence must be ({len(source_verts)},), got {correspondence.shape}")
    if len(correspondence) and (correspondence.min() < 0 or correspondence.max() >= len(target_verts)):
        raise ValueError(f"correspondence must index the {len(target_verts)} target vertices")
    colors = position_colors(source_verts)
    used = np.ones(len(correspondence), dtype=bool) if visible is None else np.asarray(visible, dtype=bool)
    count = np.bincount(correspondence[used], minlength=len(target_verts))
    sums = np.stack([np.bincount(correspondence[used], weights=colors[used, c], minlength=len(target_verts))
                     for c in range(3)], axis=1)
    colors[~used] = HIDDEN_GREY
    hit = count > 0
    if not hit.any():  # no source vertex has a counterpart: the target is grey too
        return colors, np.full((len(target_verts), 3), HIDDEN_GREY), 0.0
    target_colors = np.empty((len(target_verts), 3))
    target_colors[hit] = sums[hit] / count[hit, None]
    if not hit.all():
        nearest = cKDTree(target_verts[hit]).query(target_verts[~hit])[1]
        target_colors[~hit] = target_colors[np.flatnonzero(hit)[nearest]]
    return colors, target_colors, float(hit.mean())


def error_colors(errors: Float[np.ndarray, " V"], top: float | None = None) -> tuple[np.ndarray, float]:
    """(V, 3) colours of per-vertex errors (viridis, 0 to `top`, default their 95th percentile) and `top`."""
    from matplotlib import colormaps

    errors = np.asarray(errors, dtype=np.float64)
    finite = np.isfinite(errors)
    if top is None:
        top = float(np.percentile(errors[finite], 95)) if finite.any() else 1.0
    top = top if top > 0 else 1.0
    scaled = np.clip(np.where(finite, errors, top) / top, 0.0, 1.0)
    return colormaps["viridis"](scaled)[:, :3], top


def _rotation(frame: dict, role: str) -> np.ndarray:
    """The rotation that draws one input upright: the one its match used, else its up axis's."""
    if frame.get(f"{role}_rotation") is not None:
        return np.asarray(frame[f"{role}_rotation"], dtype=np.float64)
    return up_axis_rotation(frame.get(f"{role}_up_axis", "y"))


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
    correspondence: Int[np.ndarray, " V"],
    *,
    title: str = "",
    frame: dict | None = None,
    errors: np.ndarray | None = None,
    error_unit: str = "",
    visible: np.ndarray | None = None,
    max_faces: int = 30000,
    max_points: int = 30000,
) -> Path:
    """Render source | target (through the map) | deformed source [| errors], front and side, into one PNG.

    Args:
        path: the PNG to write (atomically).
        source: the source mesh at rest.
        target: the target mesh or point cloud.
        deformed: (V, 3) the source deformed onto the target (in the target's frame).
        correspondence: (V,) the saved map, source vertex -> target vertex.
        title: a line above the panels.
        frame: the report's "frame": each input is drawn upright by its "source_rotation" / "target_rotation"
            (the rotation the match used), else by its "source_up_axis" / "target_up_axis"; None: as it is.
        errors: (V,) error of every source vertex's match against a ground truth, or None.
        error_unit: the unit of `errors`: "cm", "mm" or "m" draw them on the absolute scale ERROR_TOP (10 cm
            and above yellow), any other on 0 to their 95th percentile; the colour bar says which.
        visible: (V,) bool for a partial target (`MatchResult.visible`): the source vertices without a
            counterpart are drawn grey; None: every vertex has one.
        max_faces: meshes with more faces are drawn decimated.
        max_points: point clouds with more points are drawn subsampled.

    Returns:
        `path`.
    """
    frame = frame or {}
    src_rot = _rotation(frame, "source")
    tgt_rot = _rotation(frame, "target")
    deformed = np.asarray(deformed, dtype=np.float64)
    if deformed.shape != source.verts.shape:
        raise ValueError(f"deformed must be {source.verts.shape} like the source, got {deformed.shape}")
    correspondence = np.asarray(correspondence, dtype=np.int64)
    src_colors, tgt_colors, reached = match_colors(source.verts, correspondence, target.verts, visible)
    src_verts, tgt_verts, def_verts = source.verts @ src_rot.T, target.verts @ tgt_rot.T, deformed @ tgt_rot.T
    s_verts, s_faces, s_colors, reduction = _for_drawing(src_verts, source.faces, src_colors, max_faces, max_points)
    d_verts, d_faces, d_colors, _ = _for_drawing(def_verts, source.faces, src_colors, max_faces, max_points, reduction)
    t_verts, t_faces, t_colors, _ = _for_drawing(tgt_verts, target.faces, tgt_colors, max_faces, max_points)
    panels = [
        Panel(s_verts, s_faces, s_colors, "source"),
        Panel(t_verts, t_faces, t_colors, f"target through correspondence.txt\n({100 * reached:.0f}% of it reached)"),
        Panel(d_verts, d_faces, d_colors, "source deformed onto the target" if visible is None else
              f"source deformed onto the target\n(grey: {100 * (1 - np.mean(visible)):.0f}% without a counterpart)"),
    ]
    if errors is not None:
        # An absolute scale where the unit has one (so that a good match looks good): 0 to ERROR_TOP[unit].
        colors, top = error_colors(np.asarray(errors, dtype=np.float64).reshape(-1), ERROR_TOP.get(error_unit))
        e_verts, e_faces, e_colors, _ = _for_drawing(src_verts, source.faces, colors, max_faces, max_points, reduction)
        unit = f" {error_unit}" if error_unit else ""
        label = f"error{f' in {error_unit}' if error_unit else ''} (yellow: {top:.3g}{unit} or more)"
        panels.append(Panel(e_verts, e_faces, e_colors, "error of the map on the source", scale=("viridis", top, label)))
    heading = f"{title}\nfront (top) and left side (bottom)" if title else "front (top) and left side (bottom)"
    return render_panels(panels, path, title=heading, views=VIEWS)
