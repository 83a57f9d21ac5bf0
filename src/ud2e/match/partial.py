"""The partial route: a target that holds only part of a body (what one depth camera sees, a scan with holes).

A partial target is told from a whole one by its boundary (`boundary_ratio`: the length of its boundary edges
over the square root of its area, 0 on a closed surface). Measured on FAUST bodies: 0 on every registration,
FAUST_r remesh, QEM simplification and synthetic body; 16-21 for one view (`ud2e.mesh.scan_cuts.single_view`);
4.3 with 10% of the area removed in 8 holes; 0.34-0.5 for one hole of 0.5-1% of it. Above PARTIAL_BOUNDARY (a
view, not a holed scan: holes are matched as well by the default route) the Laplace-Beltrami bases of the part
are not those of the whole, so the default route's ZoomOut cannot be right between them (a single view falls
apart into pieces and the route keeps the network's map alone). The partial route instead:

1. fits the network's deformation of the whole source one-sidedly to the target (each target point pulls the
   nearest deformed source point that faces its way, `ud2e.losses.oriented_chamfer`; FIT_STEPS Adam steps on
   the node transforms with the ARAP term), so the parts of the source that the target lacks follow their
   neighbours (`ud2e.match.refine`), once in every frame the target is a candidate in (its estimate, the
   alternatives, the half-turn, the upside-down flip, the given frame: the estimator, trained on whole bodies,
   is less sure of a part), keeping the fit with the lowest ARAP residual (within FIT_TIE, the frame the
   estimator trusts most);
2. completes the target with them: the deformed source vertices further than HIDDEN_DISTANCE from the target's
   surface, or facing away from it there, join the target's vertices in a proxy point cloud of a whole body;
3. matches the source onto the proxy with the default route in the frames of the kept fit (candidates, the
   judge, ZoomOut on point-cloud bases); a source vertex mapped onto the completion takes the target vertex
   nearest its deformed position. A source vertex has a counterpart in the target when the camera that saw the
   target (its normals' direction) would see it on the source as deformed; where the target is not one view,
   when the map lands on a target vertex rather than the completion (else `MatchResult.visible` False, -1 in
   correspondence.txt).

A proxy meshed instead (the target's triangles, the source's among the added vertices and bridges between them)
measured no better on 10 FAUST pairs (front view 6.51 against 6.35 cm, 45 degrees 10.08 against 10.51, holes 4.27
against 4.51), so the proxy stays a point cloud.

Shapes: source (V, 3), target (W, 3), completion (C, 3), proxy (W + C, 3).
"""

from __future__ import annotations

import re
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from ud2e.core.frame_estimator import FrameEstimate
from ud2e.match.frames import SAME_FRAME_DEGREES, FrameCandidate, frame_variants
from ud2e.match.options import MatchOptions
from ud2e.match.report import chamfer_np
from ud2e.match.shape_cache import content_key
from ud2e.match.tries import PairInputs
from ud2e.mesh.closest import closest_points_on_mesh
from ud2e.mesh.frame import up_axis_rotation
from ud2e.mesh.geodesic import mesh_area
from ud2e.mesh.io import Mesh
from ud2e.mesh.principal_axes import rotation_angle
from ud2e.mesh.scan_cuts import area_weighted_normals, camera_direction, single_view

if TYPE_CHECKING:
    from ud2e.match.matcher import Matcher, MatchResult

__all__ = ["FIT_STEPS", "HIDDEN_DISTANCE", "PARTIAL_BOUNDARY", "boundary_ratio", "is_partial", "lacking",
           "match_partial"]

# Boundary length / sqrt(area) above which a target takes the partial route. Between a whole body (0) and one
# view (16-21) lie holed scans (10% of the area in 8 holes: 4.3), which the default route matches as well: on 40
# FAUST pairs (`benchmarks/scan_robustness.py --pairs 40`, with and without --whole) holes + 3 mm noise gave 6.26 cm
# on the whole route against 6.46 on the partial one (the partial better on 16 pairs), while single views gave
# 9.4-12.5 cm on the partial route against 12.5-19.2 on the whole one (the partial better on 30-34 of 40). With
# the bases and frame of a closed copy (`ud2e.mesh.hole_filling`) the holes score 3.08 on the default route.
PARTIAL_BOUNDARY = 8.0
FIT_STEPS = 60  # Adam steps of the one-sided fit of the first step
FIT_TIE = 1.05  # fits whose ARAP residuals lie within this factor of the lowest are told apart by the estimator
ONE_CAMERA = 0.3  # `camera_direction` strength of a target seen by one camera (views 0.6-0.7; holed scans 0.03)
HIDDEN_DISTANCE = 0.02  # metres: a deformed source vertex further than this from the target's surface is lacking
# the checks of a whole body that a part of one fails by nature (an arm seen apart from the torso)
_IN_PIECES = re.compile(r"connected components|a separate part of")


def boundary_ratio(verts: np.ndarray, faces: np.ndarray) -> float:
    """The length of a mesh's boundary edges (edges of one triangle) over the square root of its area; 0 for a
    closed surface (and for a point cloud, which has no boundary to measure)."""
    if len(faces) == 0:
        return 0.0
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = unique[counts == 1]
    area = mesh_area(verts, faces)
    if area <= 0.0:
        return 0.0
    return float(np.linalg.norm(verts[boundary[:, 0]] - verts[boundary[:, 1]], axis=1).sum() / np.sqrt(area))


def is_partial(target: Mesh, options: MatchOptions) -> tuple[bool, float]:
    """Whether the partial route runs (`options.partial`: True forces it, False rules it out, None detects it
    from the boundary), and the target's `boundary_ratio`. Never through a template (`options.template`: its
    route has its own one-sided Chamfer with partial=True)."""
    ratio = boundary_ratio(target.verts, target.faces)
    if options.template is not None:
        return False, ratio
    if options.partial is not None:
        return bool(options.partial), ratio
    return ratio > PARTIAL_BOUNDARY, ratio


def lacking(deformed: np.ndarray, source_faces: np.ndarray, target: Mesh, distance: float) -> np.ndarray:
    """(V,) bool: the deformed source vertices that the target lacks: further than `distance` (target units)
    from its surface (from its points, for a point cloud), or facing away from the surface where it is nearest
    (the back of a body seen from the front lies near its front)."""
    if target.is_point_cloud:
        return cKDTree(target.verts).query(deformed)[0] > distance
    face, bary = closest_points_on_mesh(deformed, target.verts, target.faces)
    nearest = np.einsum("pk,pkd->pd", bary, target.verts[target.faces[face]])
    triangles = target.verts[target.faces]
    face_normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    return (np.linalg.norm(deformed - nearest, axis=1) > distance) | (
        np.einsum("pd,pd->p", area_weighted_normals(deformed, source_faces), face_normals[face]) < 0.0)


def match_partial(matcher: Matcher, pair: PairInputs, options: MatchOptions, timings: dict,
                  ratio: float) -> MatchResult:
    """The partial route (the module docstring) on validated inputs; the result holds `visible`."""
    from ud2e.match.matcher import MatchResult

    fit_options = replace(options, partial=True, spectral_k=0, adapt_steps=0,
                          refine_steps=max(options.refine_steps, FIT_STEPS))
    frames = _target_frames(pair, options)
    fits = [matcher._match_inputs(framed, fit_options, timings) for framed, _ in frames]
    first = fits[_best_fit(fits, [confidence for _, confidence in frames])]
    target = pair.tgt_mesh.verts
    whole = replace(options, partial=False)
    missing = lacking(first.deformed, pair.src_mesh.faces, pair.tgt_mesh, HIDDEN_DISTANCE / pair.tgt_scale)
    proxy = Mesh(np.concatenate([target, first.deformed[missing]]), np.zeros((0, 3), dtype=np.int64))
    proxy_pair = replace(pair, tgt_mesh=proxy, keys=(pair.keys[0], content_key(proxy)), warnings=[],
                         estimates=_kept_frames(pair, first, proxy))
    second = matcher._match_inputs(proxy_pair, whole, timings)
    visible = _visible(second, pair)
    correspondence = second.correspondence.copy()
    completed = correspondence >= len(target)  # mapped onto the completion: the nearest target vertex to the
    if completed.any():  # deformed vertex all the same, so that the API stays complete
        correspondence[completed] = cKDTree(target).query(second.deformed[completed])[1]
    note = (f"the target is partial (its boundary is {ratio:.3g} times the square root of its area): only the "
            f"part it holds is matched, {int((~visible).sum())} of {len(visible)} source vertices have no "
            "counterpart (-1 in correspondence.txt); expect errors several times those onto a whole body "
            "(--whole matches it as a whole body)")
    report = dict(second.report, target=pair.names[1], warnings=[note, *_warnings(first, second, pair)])
    report["vertices"] = dict(second.report["vertices"], target=len(target))
    report["target_is_point_cloud"] = pair.tgt_mesh.is_point_cloud
    report["chamfer"] = dict(first.report["chamfer"], after=chamfer_np(second.deformed, target),
                             one_sided_after=chamfer_np(target, second.deformed, one_sided=True))
    report["partial"] = {
        "route": "partial", "boundary_ratio": round(ratio, 4), "detected": options.partial is None,
        "fit_steps": fit_options.refine_steps, "hidden_distance": HIDDEN_DISTANCE,
        "completion_points": int(missing.sum()), "source_vertices_without_counterpart": int((~visible).sum()),
    }
    t2s = second.target_to_source[:len(target)]
    return MatchResult(pair.src_mesh, pair.tgt_mesh, second.deformed, correspondence, report, t2s, visible)


def _visible(second: MatchResult, pair: PairInputs) -> np.ndarray:
    """(V,) bool: the source vertices with a counterpart in the target. For a target seen by one camera (its
    normals add up along one direction: `camera_direction` at least ONE_CAMERA), those the camera would see of
    the source as deformed onto the proxy (`single_view`): on 12 FAUST pairs, views from the front and 45
    degrees, 72% of the vertices whose counterpart is hidden were marked and 23% of the others, against 55% and
    32% by where the map lands; else (a holed scan forced onto this route) those whose map lands on a target
    vertex rather than on the completion."""
    faces = pair.tgt_mesh.faces
    if len(faces):
        direction, strength = camera_direction(pair.tgt_mesh.verts, faces)
        if strength >= ONE_CAMERA:
            visible = np.zeros(len(second.deformed), dtype=bool)
            visible[single_view(second.deformed, pair.src_mesh.faces, direction).kept] = True
            return visible
    return second.correspondence < len(pair.tgt_mesh.verts)


def _target_frames(pair: PairInputs, options: MatchOptions) -> list[tuple[PairInputs, float]]:
    """The pair once per frame the target is fitted in, with the estimator's confidence in that frame (0 for
    one it did not name): its frame variants (`ud2e.match.frames.frame_variants`: the estimate, its
    alternatives, its half-turn and upside-down flip) and the given frame, each passed as a sure estimate; the
    pair as it is where the target's frame is given."""
    estimate = pair.estimates[1]
    if estimate is None:
        return [(pair, 1.0)]
    given = up_axis_rotation(options.target_up)
    variants = frame_variants(estimate, given, up_given=options.frame_mode("target") == "estimate-turn")
    if all(rotation_angle(given, v.rotation) >= SAME_FRAME_DEGREES for v in variants):
        variants.append(FrameCandidate("given", given, None))
    return [(replace(pair, estimates=(pair.estimates[0], FrameEstimate(v.rotation, estimate.center, 1.0))),
             v.confidence or 0.0) for v in variants]


def _best_fit(fits: list[MatchResult], confidences: list[float]) -> int:
    """The fit to keep: among those whose ARAP residual after the fit is within FIT_TIE of the lowest (a wrong
    frame mostly needs a larger deformation: upside down about twice the right one's), the frame the estimator
    trusts most. Not the one-sided Chamfer: an upside-down fit can cover a view best, its arms on the legs."""
    residuals = np.array([fit.report["stages"]["source->target"]["refine"]["arap_after"] for fit in fits])
    close = np.flatnonzero(residuals <= FIT_TIE * residuals.min())
    return int(close[np.lexsort((residuals[close], -np.asarray(confidences)[close]))[0]])


def _kept_frames(pair: PairInputs, first: MatchResult, proxy: Mesh) -> tuple:
    """The frames the fit took, as sure estimates for the proxy's match: a proxy is a body only where the fit
    put it, so its own estimate can be turned (a view from the back, completed, read as a front), and the
    judge's other frames stay candidates as they are for any sure estimate. None where a frame was given."""
    frame = first.report["frame"]
    rotations = (np.asarray(frame["source_rotation"]), np.asarray(frame["target_rotation"]))
    centres = (pair.src_mesh.verts.mean(axis=0), proxy.verts.mean(axis=0))
    return tuple(None if estimate is None else FrameEstimate(rotation, centre, 1.0)
                 for estimate, rotation, centre in zip(pair.estimates, rotations, centres))


def _warnings(first: MatchResult, second: MatchResult, pair: PairInputs) -> list[str]:
    """The inputs' warnings once, the first step's about the target, the route's about the map."""
    seen, out = set(), []
    for line in [*pair.warnings, *first.report["warnings"], *second.report["warnings"]]:
        if line not in seen and not (line.startswith("target") and _IN_PIECES.search(line)):  # expected of a part
            seen.add(line)
            out.append(line)
    return out

