"""The default route after the network's deformation (what `ud2e match` runs unless --network-only).

ZoomOut on Laplace-Beltrami bases of the decimated meshes, seeded by the deformation's map and anchored to the
deformed source (`ud2e.mesh.zoomout`); the node transforms refitted to the refined map with ARAP
(`ud2e.deform.fit`); the map read once more, anchored to the refitted deformation; the orientation score of the
final map and a warning when it is doubtful (`ud2e.mesh.map_orientation`). Matching (`ud2e.match`) and
evaluation (`ud2e.evaluate`, `--route both`) both run it.

Shapes: source (V, 3), target (W, 3), decimated source (V_d, 3); maps are int64 vertex indices.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import torch
from scipy.spatial import cKDTree

from ud2e.core.inference import PreparedShape, deform_full_resolution, full_resolution_source_anchors
from ud2e.deform.embedded import NodeTransforms
from ud2e.deform.fit import fit_to_goals
from ud2e.mesh.checks import largest_component_share
from ud2e.mesh.map_orientation import orientation_score
from ud2e.mesh.zoomout import (ANCHOR_WEIGHT, SpectralMap, anchor_features, read_map, refine_map_spectrally,
                               refine_map_through_decimation)

__all__ = ["DEFAULT_SPECTRAL_K", "DEFAULT_SPECTRAL_SAMPLES", "ORIENTATION_DOUBT", "POINT_CLOUD_ANCHOR_WEIGHT",
           "RouteOutcome", "SpectralSettings", "refine_route", "refine_spectrally", "representative_rows"]

DEFAULT_SPECTRAL_K = 70  # the default route's eigenfunctions: about 5 s a 7k-vertex pair on 2 threads (README)
DEFAULT_SPECTRAL_SAMPLES = 1000


# A point cloud's basis is the point-cloud Laplacian's (on both shapes), less faithful than a mesh's, and the
# deformed source's positions count for more: on held-out synthetic pairs with 10k-point targets (`ud2e synth
# --seed 1`, `benchmarks/route_constants.py --point-cloud --pairs 16`, seeds 0 and 1) weight 8 gave mean map
# errors of 7.95 and 6.06 cm against 8.64 and 8.86 at 4 (2: 10.49, 10.23; 16: 14.33, 7.27).
POINT_CLOUD_ANCHOR_WEIGHT = 8.0


class SpectralSettings(NamedTuple):
    """The spectral refinement's settings (`MatchOptions.spectral`).

    Attributes:
        k: eigenfunctions of the final functional map (> 0).
        samples: farthest-point samples per shape on which ZoomOut iterates.
        anchor: weight of the deformed source's positions in ZoomOut (0: plain ZoomOut); None: by the target
            (`anchor_weight`).
    """

    k: int = DEFAULT_SPECTRAL_K
    samples: int = DEFAULT_SPECTRAL_SAMPLES
    anchor: float | None = None

    def anchor_weight(self, point_cloud: bool) -> float:
        """The anchor weight used: `anchor` when given, else ANCHOR_WEIGHT onto a mesh and
        POINT_CLOUD_ANCHOR_WEIGHT onto a point cloud."""
        if self.anchor is not None:
            return float(self.anchor)
        return POINT_CLOUD_ANCHOR_WEIGHT if point_cloud else ANCHOR_WEIGHT


# A final map whose orientation score is below this is doubtful. Calibrated on 3000 pairs of synthetic training
# bodies matched by the default route with the bundled model (the first teacher cache of `ud2e self-train`,
# scored against the bodies' ground truth by `benchmarks/teacher_filters.py`, its second table): below
# 0.4 lie 74% of the wrong maps (mean error above 10 cm) and 2.6% of the right ones (below 5 cm); the earlier
# threshold 0.6 caught all wrong maps but warned about 79% of the right ones (synthetic bodies score lower than
# FAUST registrations: on 35 FAUST pairs the 6 wrong maps scored -0.51 to 0.56 and 5 of 29 right ones 0.51-0.60).
ORIENTATION_DOUBT = 0.4
DOUBT_CAUGHT, DOUBT_FALSE = 74, 2.6  # percent of wrong and of right synthetic maps below the threshold


class RouteOutcome(NamedTuple):
    """What `refine_route` returns (positions in the network's frame, the target's working units).

    Attributes:
        deformed: (V, 3) the source deformed: refitted to the refined map, or the network's when not refitted.
        correspondence: (V,) target vertex of every source vertex.
        target_to_source: (W,) the refinement's map the other way, or None (refitted: read the deformation).
        report: the "spectral" and "fit" sections of report.json (empty when the refinement failed).
        warnings: one line each.
        seconds: {"spectral": ..., "fit": ...}.
    """

    deformed: np.ndarray
    correspondence: np.ndarray
    target_to_source: np.ndarray | None
    report: dict
    warnings: list
    seconds: dict


def refine_route(src: PreparedShape, tgt: PreparedShape, deformed: np.ndarray, transforms: NodeTransforms | None,
                 settings: SpectralSettings, *, tgt_scale: float = 1.0) -> RouteOutcome:
    """The default route after the deformation: ZoomOut anchored to the deformed source (`refine_spectrally`);
    with the deformation's node `transforms`, those refitted to the refined map and the map read once more,
    anchored to the refitted deformation. A shape without a usable eigenbasis keeps the network's map, warned.

    Args:
        src, tgt: the prepared source and target (network frame).
        deformed: (V, 3) the full-resolution source deformed by the network, in tgt's frame.
        transforms: the node transforms that deformed it, or None to leave the deformation as it is (the
            template route).
        settings: the spectral refinement's k (> 0), samples and anchor weight.
        tgt_scale: the target's unit scale (report distances in the target's own units).
    """
    network_map = cKDTree(tgt.verts).query(deformed)[1].astype(np.int64)
    clock = time.perf_counter()
    fit = transforms is not None  # the deformation is refitted to tell the map's story
    rows = representative_rows(src) if fit else None
    report: dict = {}
    try:
        refined, report["spectral"] = refine_spectrally(src, tgt, deformed, settings, both_ways=not fit,
                                                        source_rows=rows)
    except ValueError as err:  # a triangle soup or a degenerate shape: no usable eigenbasis
        seconds = {"spectral": time.perf_counter() - clock, "fit": 0.0}
        return RouteOutcome(deformed, network_map, None, {},
                            [f"{err}; the network's map is kept (as with --network-only)"], seconds)
    seconds = {"spectral": time.perf_counter() - clock}
    clock = time.perf_counter()
    correspondence, t2s = refined.source_to_target, refined.target_to_source
    if fit:
        t2s = None  # target -> source then comes from the refitted deformation, like the network's
        at_rows = refined.source_to_target if refined.bases is not None else refined.source_to_target[rows]
        refitted, report["fit"] = _fit_to_map(src, tgt, transforms, at_rows, rows, tgt_scale)
        if refined.bases is not None:  # read at full resolution, anchored to the refitted deformation
            anchor, weight = None, settings.anchor_weight(len(tgt.faces) == 0)
            if weight > 0:
                anchor = anchor_features(refitted, src.faces, tgt.verts, weight)
            correspondence = read_map(*refined.bases, refined.fmap, anchor, both_ways=False)[0]
        # else: refined between decimations (large inputs): the map stays (refined once more, anchored to the
        # refitted deformation, it moved by +0.01 cm on average, at most 0.07, on the first 6 dense targets of
        # benchmarks/scan_robustness.py, for 2.5 s more)
        report["fit"].update(_map_gaps(deformed, refitted, tgt.verts[correspondence], tgt_scale))
        deformed = refitted
    _score_orientation(report["spectral"], src, tgt, correspondence, network_map)
    seconds["fit"] = time.perf_counter() - clock
    return RouteOutcome(deformed, correspondence, t2s, report, _orientation_warnings(report["spectral"]), seconds)


SPECTRAL_FULL_RESOLUTION = 20_000  # above this many vertices, the spectral refinement runs on the decimations
SPECTRAL_CONNECTED = 0.5  # the refinement needs one piece holding this share of the decimated vertices (not a soup)
SPECTRAL_STEP = 2  # eigenfunctions added per ZoomOut iteration (step 1 measured no better with the anchor)
# The refit starts from the network's transforms, near the goals: 5 alternations fit as well as 10 or 20 (3.52,
# 3.51, 3.51 cm on 20 held-out synthetic pairs, benchmarks/route_constants.py) in half the time (0.15 s a pair)
FIT_ITERATIONS = 5


def refine_spectrally(src: PreparedShape, tgt: PreparedShape, deformed: np.ndarray, settings: SpectralSettings, *,
                      both_ways: bool = True, source_rows: np.ndarray | None = None,
                      bases: tuple | None = None, samples: tuple | None = None) -> tuple[SpectralMap, dict]:
    """ZoomOut seeded by the deformation's target -> source map and anchored to the deformed source, on bases
    of the decimated meshes read at full resolution (or, for inputs above SPECTRAL_FULL_RESOLUTION vertices,
    between the decimated meshes, and then `source_rows` is ignored); what the report says about it. Positions
    in the network's frame."""
    for role, shape in (("source", src), ("target", tgt)):
        share = largest_component_share(shape.decimation.faces, len(shape.decimation.verts))
        if share < SPECTRAL_CONNECTED:
            raise ValueError(f"spectral refinement failed: the {role} is not one connected surface (its largest "
                             f"piece holds {100 * share:.1f}% of the decimated vertices)")
    seed = cKDTree(deformed).query(tgt.verts)[1].astype(np.int64)
    full = max(len(src.verts), len(tgt.verts)) <= SPECTRAL_FULL_RESOLUTION
    s_dec, t_dec = src.decimation, tgt.decimation
    if len(s_dec.faces) == 0 or len(t_dec.faces) == 0:
        # A point cloud's Laplacian differs from a mesh's: both shapes take the point-cloud operator, so that
        # the two bases are eigenfunctions of the same kind of operator and the functional map can be diagonal.
        empty = np.zeros((0, 3), dtype=np.int64)
        s_dec, t_dec = s_dec._replace(faces=empty), t_dec._replace(faces=empty)
    weight = settings.anchor_weight(len(tgt.faces) == 0)
    zoomout = {"k": settings.k, "samples": settings.samples if samples is None else samples,
               "step": SPECTRAL_STEP, "anchor": deformed if weight > 0 else None,
               "anchor_weight": weight or ANCHOR_WEIGHT}
    try:
        if full:
            refined = refine_map_spectrally(src.verts, src.faces, tgt.verts, tgt.faces, seed,
                                            source_coarse=(s_dec.verts, s_dec.faces),
                                            target_coarse=(t_dec.verts, t_dec.faces), both_ways=both_ways,
                                            source_rows=source_rows, bases=bases, **zoomout)
        else:
            refined = refine_map_through_decimation(
                src.verts, (s_dec.verts, s_dec.faces, s_dec.vertex_map), tgt.verts,
                (t_dec.verts, t_dec.faces, t_dec.vertex_map), seed, **zoomout)
    except (ValueError, RuntimeError) as err:  # eigsh on a degenerate or disconnected shape
        raise ValueError(f"spectral refinement failed: {str(err).splitlines()[0]}") from None
    info = {"k": int(refined.fmap.shape[0]), "samples": settings.samples, "step": SPECTRAL_STEP,
            "anchor_weight": weight,
            "resolution": ("full (bases of the decimated meshes, interpolated)" if full
                           else "decimated meshes, carried to full resolution"),
            "seconds": {name: round(value, 4) for name, value in refined.seconds.items()}}
    return refined, info


def _score_orientation(info: dict, src: PreparedShape, tgt: PreparedShape, final_map: np.ndarray,
                       network_map: np.ndarray) -> None:
    """Put the orientation scores of the final and of the network's map into the spectral report `info`."""
    info["orientation_score"] = info["network_orientation_score"] = None
    if len(tgt.faces):
        verts, faces, rows = src.verts, src.faces, slice(None)
        if len(src.verts) > SPECTRAL_FULL_RESOLUTION:
            # a dense source's tiny triangles fold under any map's small-scale noise: score the decimated
            # source's triangles, each vertex mapped as its representative full vertex is
            verts, faces, rows = src.decimation.verts, src.decimation.faces, representative_rows(src)
        info["orientation_score"] = orientation_score(verts, faces, tgt.verts, tgt.faces, final_map[rows])
        info["network_orientation_score"] = orientation_score(verts, faces, tgt.verts, tgt.faces, network_map[rows])
    info["orientation_note"] = ("area-weighted share of source triangles whose image keeps the surface's "
                                "orientation minus the share reversed: +1 for a correct map, -1 for a mirrored one")


def representative_rows(src: PreparedShape) -> np.ndarray:
    """The full-resolution vertex nearest to every decimated vertex of a prepared shape."""
    return cKDTree(src.verts).query(src.decimation.verts)[1].astype(np.int64)


def _fit_to_map(src: PreparedShape, tgt: PreparedShape, transforms: NodeTransforms, at_rows: np.ndarray,
                rows: np.ndarray, tgt_scale: float) -> tuple[np.ndarray, dict]:
    """The node transforms refitted (from the network's) so that every decimated source vertex reaches the
    target vertex the refined map gives its representative `rows` (`at_rows`; `ud2e.deform.fit`); the
    full-resolution source they deform (the network's frame) and the ARAP residuals, in the target's units."""
    p = src.prepared
    # Each decimated vertex goes where the map sends its representative, plus the offset between the two (QEM
    # moves the vertices it keeps), so that a map onto an identical copy asks for no motion.
    goals = tgt.verts[at_rows] + (src.decimation.verts - src.verts[rows]) - tgt.center
    fitted = fit_to_goals(p.verts.numpy(), p.nodes.numpy(), p.anchors, p.graph_edge_index.numpy(), transforms,
                          goals, iterations=FIT_ITERATIONS)
    with torch.no_grad():
        refitted = deform_full_resolution(src, tgt.center, fitted.transforms, full_resolution_source_anchors(src))
    info = {"arap_before": fitted.arap_before / tgt_scale, "arap_after": fitted.arap_after / tgt_scale}
    return refitted.numpy().astype(np.float64), info


def _map_gaps(network: np.ndarray, refitted: np.ndarray, mapped: np.ndarray, tgt_scale: float) -> dict:
    """How far the deformed source lies from the target vertices the final map names, before and after."""
    def gap(positions):
        return float(np.linalg.norm(positions - mapped, axis=1).mean() / tgt_scale)

    return {"map_gap_before": gap(network), "map_gap_after": gap(refitted),
            "note": "map_gap: mean distance (target units) from each deformed source vertex to the target vertex "
                    "the final map gives it, with the network's node transforms (before) and with those "
                    "refitted to the refined map with ARAP (after); arap: mean eq. 2 residual over graph edges"}


def _orientation_warnings(info: dict) -> list[str]:
    score = info.get("orientation_score")
    if score is None or score >= ORIENTATION_DOUBT:
        return []
    return [f"the map may be wrong: it keeps the surface's orientation poorly (score {score:+.2f}, below "
            f"{ORIENTATION_DOUBT}, where {DOUBT_CAUGHT}% of wrong and {DOUBT_FALSE}% of right maps of synthetic "
            f"bodies lie): look at match.png for swapped limbs, a mirrored map or a target turned away from +Z"]
