"""Checks of an input scene that catch the common silent failures: loose parts, extra objects, a lying body.

Each check returns warning lines (empty when all is well), each naming the mesh; none changes the mesh.
They are heuristics on the bounding box and the connected components, tuned for a human body in the
network's frame (metres, Y up, facing +Z; see `ud2e.mesh.frame`):

- many components: more than MANY_COMPONENTS connected pieces (a triangle soup, a scan full of debris);
- a stray part: a piece other than the largest, holding at least STRAY_SHARE of the vertices, that lies
  apart from the largest (its nearest vertex further than STRAY_GAP of the largest's bounding-box diagonal
  from the largest's surface, its centroid outside the largest's bounding box): an extra object; a part
  touching the body (a head modelled apart) or inside its box (eyes, teeth) is no stray part;
- not upright: the Y extent below UPRIGHT_RATIO of the largest horizontal extent (a Z-up or lying body;
  a T-pose is as wide as it is tall and passes);
- turned: at chest and shoulder height (the band TURNED_BAND of its height) deeper along Z than TURNED_RATIO
  times its width along X (facing +X or -X instead of +Z). The band, not the whole body: a stride or a leg
  lifted forward makes a body deep along Z whichever way it faces. Measured on 200 synthetic test bodies
  (`ud2e synth --n 200 --seed 1`, facing +Z by construction): the whole-body test warned about 28% of them
  upright and found only 25% turned by 90 degrees; the band warns about 5.5% upright and finds 66% turned by
  90 degrees (48% by 60, 24% by 45). Arms held forward still look like a turned chest.

Shapes: verts (V, 3), faces (F, 3).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
from jaxtyping import Float, Int
from scipy.sparse.csgraph import connected_components

from ud2e.mesh.closest import closest_points_on_mesh

__all__ = ["component_warnings", "largest_component_share", "orientation_warnings"]

MANY_COMPONENTS = 20
STRAY_SHARE = 0.005
STRAY_GAP = 0.02
UPRIGHT_RATIO = 0.75
TURNED_RATIO = 1.25
TURNED_BAND = (0.65, 0.80)  # fractions of the height: the chest and shoulders
_AXES = "XYZ"


def component_labels(faces: np.ndarray, num_verts: int) -> tuple[np.ndarray, np.ndarray]:
    """Edge-connected component label of every vertex a face uses, and those vertices' indices."""
    rows = faces[:, [0, 1, 2]].ravel()
    cols = faces[:, [1, 2, 0]].ravel()
    adjacency = scipy.sparse.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(num_verts, num_verts))
    _, labels = connected_components(adjacency, directed=False)
    used = np.unique(faces.ravel())
    return labels[used], used


def largest_component(faces: np.ndarray, num_verts: int) -> tuple[np.ndarray, int]:
    """The vertex indices of the largest edge-connected piece (faces given), and how many vertices the faces
    use in all."""
    labels, used = component_labels(faces, num_verts)
    return used[labels == np.bincount(labels).argmax()], len(used)


def largest_component_share(faces: Int[np.ndarray, "F 3"], num_verts: int) -> float:
    """Share of the vertices used by faces that lie in the largest edge-connected piece (1.0 without faces)."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return 1.0
    main, used = largest_component(faces, num_verts)
    return float(len(main) / used)


def component_warnings(
    verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"], name: str
) -> list[str]:
    """Warnings for many connected components and for a stray part (see the module docstring)."""
    if len(faces) == 0:
        return []
    verts, faces = np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    labels, used = component_labels(faces, len(verts))
    ids, counts = np.unique(labels, return_counts=True)
    if len(ids) > MANY_COMPONENTS:
        soup = " (a triangle soup: no triangle shares a vertex)" if len(ids) == len(faces) else ""
        return [f"{name}: {len(ids)} connected components{soup}; the match treats each piece on its own and "
                "works best on one connected surface"]
    if len(ids) < 2:
        return []
    largest = ids[np.argmax(counts)]
    label_of = np.full(len(verts), -1)
    label_of[used] = labels
    main_faces = faces[label_of[faces[:, 0]] == largest]
    main_verts = verts[used[labels == largest]]
    low, high = main_verts.min(axis=0), main_verts.max(axis=0)
    diagonal = float(np.linalg.norm(high - low))
    warnings = []
    for part_id, count in zip(ids, counts):
        if part_id == largest or count < STRAY_SHARE * len(used):
            continue
        part = verts[used[labels == part_id]]
        centroid = part.mean(axis=0)
        if ((centroid >= low) & (centroid <= high)).all():
            continue
        face, bary = closest_points_on_mesh(part, verts, main_faces)
        closest = np.einsum("pk,pkd->pd", bary, verts[main_faces[face]])
        gap = float(np.linalg.norm(part - closest, axis=1).min())
        if gap > STRAY_GAP * diagonal:
            warnings.append(
                f"{name}: a separate part of {count} vertices ({100 * count / len(used):.1f}% of the mesh) lies "
                f"{gap:.3g} away from the main part: an extra object? Parts of the other shape may be matched "
                "onto it; remove it first"
            )
    return warnings


def orientation_warnings(verts: Float[np.ndarray, "V 3"], name: str, *, option: str = "--up-axis",
                         facing: bool = True) -> list[str]:
    """Warnings when a shape, already in the network's frame, is not upright or (with `facing`) turned sideways.

    Args:
        verts: (V, 3) the shape after the up-axis rotation.
        name: how the warning names it.
        option: the option the warning suggests for another up axis.
        facing: also check that it faces +Z (leave it out where the facing was estimated, not given).
    """
    extent = np.ptp(np.asarray(verts, dtype=np.float64), axis=0)
    size = "x".join(f"{e:.3g}" for e in extent)
    tallest = int(np.argmax(extent))
    if extent[1] < UPRIGHT_RATIO * max(extent[0], extent[2]):
        return [f"{name}: not upright: its extent is {size} along X, Y, Z, tallest along {_AXES[tallest]}, "
                f"but the model expects Y up; if {_AXES[tallest]} is up, pass {option} "
                f"{_AXES[tallest].lower()} (or -{_AXES[tallest].lower()})"]
    if not facing:
        return []
    verts = np.asarray(verts, dtype=np.float64)
    low, high = verts[:, 1].min() + np.array(TURNED_BAND) * extent[1]
    chest = verts[(verts[:, 1] >= low) & (verts[:, 1] <= high)]
    where = "at chest height"
    if len(chest) < 10:  # a coarse mesh with (almost) no vertices there: judged by its whole extent
        chest, where = verts, "as a whole"
    width, depth = np.ptp(chest[:, 0]), np.ptp(chest[:, 2])
    if depth > TURNED_RATIO * width:
        return [f"{name}: {where} deeper along Z than wide along X ({depth:.3g} against {width:.3g}): the model "
                "expects a body facing +Z, and a body turned sideways matches poorly; turn it to face +Z"]
    return []
