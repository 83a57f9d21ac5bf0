"""The default route after the network's deformation (what `ud2e match` runs unless --network-only).

ZoomOut on Laplace-Beltrami bases of the decimated meshes, seeded by the deformation's map and anchored to the
deformed source (`ud2e.mesh.zoomout`); the node transforms refitted to the refined map with ARAP
(`ud2e.deform.fit`); the map read once more, anchored to the refitted deformation; the dense step: the refit
pulled onto the target's surface near that map (`ud2e.deform.surface_fit`) and the final map read from it, each
source vertex to the nearest target vertex near its anchored one (the refit smooths the functional map's
noise away, so a map read from it beats one read from the functional map); the orientation score of the final
map and a warning when it is doubtful (`ud2e.mesh.map_orientation`). Matching (`ud2e.match`) and evaluation
(`ud2e.evaluate`, `--route both`) both run it.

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
from ud2e.deform.surface_fit import fit_to_surface
from ud2e.mesh.surface_points import nearest_vertices_near
from ud2e.core.spectrum import ShapeSpectrum, shape_spectrum
from ud2e.mesh.geodesic import mesh_area
from ud2e.mesh.map_orientation import orientation_score, target_normals
from ud2e.mesh.zoomout import (ANCHOR_WEIGHT, SpectralMap, anchor_features, read_map, refine_map_spectrally,
                               refine_map_through_decimation)

__all__ = ["complete_route", "DEFAULT_SPECTRAL_K", "DEFAULT_SPECTRAL_SAMPLES", "ORIENTATION_DOUBT", "POINT_CLOUD_ANCHOR_WEIGHT", "SURFACE_ROUNDS", "surface_rings",
           "RouteOutcome", "SpectralSettings", "refine_route", "refine_spectrally", "representative_rows"]

DEFAULT_SPECTRAL_K = 70  # the default route's eigenfunctions: about 5 s a 7k-vertex pair on 2 threads (README)
DEFAULT_SPECTRAL_SAMPLES = 1000

# Rounds of the dense step (`ud2e.deform.surface_fit`) after the refit. The final map is read from the refitted
# deformation (its nearest target vertex near the anchored map's vertex), not from the functional map. On 10 FAUST_r
# pairs (seed 0 of benchmarks/faust_r_matching.py's pairs, docs/BENCHMARKS.md "The dense step"), geodesic x100
# mean / median: the anchored read 2.56 / 2.34, the read from the refit 2.16 / 2.02, after 1 round of ICP 2.11 /
# 1.98, after 3 rounds 2.08 / 1.95. On four small synthetic bodies onto another pose (tests/match/
# test_dense_step.py) ICP drifts along the surface instead: mean error 0.84 cm anchored, 0.58 from the refit, 0.58
# after 1 round, 0.61 after 3, 0.66 after 6. One round takes the FAUST_r gain at no synthetic cost (all at
# SURFACE_REACH 0.045).
SURFACE_ROUNDS = 1
# How far from the anchored map's vertex the dense step and the final read may move a source vertex: this share
# of sqrt(area) of the target (9 cm on a body), in edges along the surface (5 on a FAUST_r body of 5000
# vertices, 3 on the 2757-vertex small body), at most SURFACE_MAX_RINGS (the search grows with their square).
# Measured (docs/BENCHMARKS.md "The dense step"): FAUST_r 40 pairs 2.02 / 1.96 at 0.045, 1.95 / 1.89 at 0.07
# (every pair better; 10 pairs: 0.03 2.18, 0.045 2.10, 0.07 2.04, 0.1 2.03); small bodies 0.58, 0.52, 0.49 cm
# at 0.045, 0.07, 0.1. A target whose edges are longer than the reach takes no dense step: one ring would move
# the map too far (on 162-vertex wobbly spheres, tests/evaluate/test_evaluation.py, one ring raised the
# geodesic error from 11.15 to 13.13).
SURFACE_REACH = 0.07
SURFACE_MAX_RINGS = 8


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


# A final map whose orientation score (`ud2e.mesh.map_orientation`, read on geodesic patches) is below this is
# doubtful. Calibrated on the judge's 150 synthetic pairs with a hard pose in random orientations (the maps the
# judge keeps, `benchmarks/judge_calibration.py --hard --rotate both`, docs/BENCHMARKS.md "The judge"): the
# 138 right maps (below 5 cm) score 0.65 and more (5% below 0.75), the 5 wrong ones (above 10 cm) below 0.5.
ORIENTATION_DOUBT = 0.6
DOUBT_CAUGHT, DOUBT_FALSE = (5, 5), (0, 138)  # wrong and right synthetic maps below it, of how many


class RouteOutcome(NamedTuple):
    """What `refine_route` returns (positions in the network's frame, the target's working units).

    Attributes:
        deformed: (V, 3) the source deformed: refitted to the refined map, or the network's when not refitted.
        correspondence: (V,) target vertex of every source vertex.
        target_to_source: (W,) the refinement's map the other way, or None (refitted: read the deformation).
        report: the "spectral" and "fit" sections of report.json (empty when the refinement failed).
        warnings: one line each.
        seconds: {"spectral": ..., "fit": ...}.
        transforms: the node transforms refitted to the map (None when not refitted).
        pending: with `provisional=True`, what `complete_route` reads the final map from (`_Pending`); None
            for a complete route.
    """

    deformed: np.ndarray
    correspondence: np.ndarray
    target_to_source: np.ndarray | None
    report: dict
    warnings: list
    seconds: dict
    transforms: NodeTransforms | None = None
    pending: tuple | None = None


def refine_route(src: PreparedShape, tgt: PreparedShape, deformed: np.ndarray, transforms: NodeTransforms | None,
                 settings: SpectralSettings, *, tgt_scale: float = 1.0,
                 spectra: tuple[ShapeSpectrum, ShapeSpectrum] | None = None, provisional: bool = False,
                 surface_rounds: int = SURFACE_ROUNDS) -> RouteOutcome:
    """The default route after the deformation: ZoomOut anchored to the deformed source (`refine_spectrally`);
    with the deformation's node `transforms`, those refitted to the refined map, the map read once more,
    anchored to the refitted deformation, and then the dense step (`_dense_read`): the refit pulled onto the
    target's surface near that map and the final map read from it. A shape without a usable eigenbasis keeps
    the network's map, warned.

    Args:
        src, tgt: the prepared source and target (network frame).
        deformed: (V, 3) the full-resolution source deformed by the network, in tgt's frame.
        transforms: the node transforms that deformed it, or None to leave the deformation as it is (the
            template route).
        settings: the spectral refinement's k (> 0), samples and anchor weight.
        tgt_scale: the target's unit scale (report distances in the target's own units).
        spectra: both shapes' eigenfunctions and samples (`pair_spectra`), computed here when not given.
        provisional: read the map at the decimated source's representative vertices only, from the functional
            map anchored to the refit (as the refit's own goals were), every other vertex taking its decimated
            vertex's: what judging candidates needs, at a fraction of the cost. `complete_route` runs the dense
            step and reads the final map afterwards.
        surface_rounds: rounds of the dense step (0: none, the anchored read is the final map, as onto a point
            cloud; a partial target takes none, since the source's hidden side would be pulled onto the scan's
            rim).
    """
    network_map = cKDTree(tgt.verts).query(deformed)[1].astype(np.int64)
    clock = time.perf_counter()
    fit = transforms is not None  # the deformation is refitted to tell the map's story
    rows = representative_rows(src) if fit else None
    report: dict = {}
    try:
        if spectra is None:
            spectra = pair_spectra(src, tgt, settings.k, settings.samples)
        sense = _SenseScore(src, tgt, spectra[0])
        refined, report["spectral"] = _refine_keeping_sense(src, tgt, deformed, settings, network_map, sense,
                                                            both_ways=not fit, source_rows=rows, spectra=spectra)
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
        refitted, transforms, report["fit"] = _fit_to_map(src, tgt, transforms, at_rows, rows, tgt_scale)
        anchor, weight = None, settings.anchor_weight(len(tgt.faces) == 0)
        if weight > 0 and refined.bases is not None:  # the map read anchored to the refitted deformation
            anchor = anchor_features(refitted, src.faces, tgt.verts, weight)
        pending = None
        if refined.bases is not None:
            pending = _Pending(refined.bases, refined.fmap, anchor, refitted, surface_rounds)
            if provisional:  # judged at the representatives
                at_rows = read_map(*refined.bases, refined.fmap, anchor, both_ways=False, source_rows=rows)[0]
                correspondence = at_rows[np.asarray(src.decimation.vertex_map)]
            else:
                refitted, transforms, correspondence = _dense_read(src, tgt, transforms, pending, report["fit"],
                                                                   tgt_scale)
                pending = None
        # else: refined between decimations (inputs above SPECTRAL_FULL_RESOLUTION vertices): the map stays, no
        # dense step (refined once more, anchored to the refitted deformation, it moved by +0.01 cm on average, at
        # most 0.07, on the first 6 dense targets of benchmarks/scan_robustness.py, for 2.5 s more)
        report["fit"].update(_map_gaps(deformed, refitted, tgt.verts[correspondence], tgt_scale))
        deformed = refitted
    # a provisional map is scored at the representatives themselves: the same score as the complete map's
    scored = at_rows if fit and pending is not None else correspondence
    _score_orientation(report["spectral"], sense, scored, network_map)
    seconds["fit"] = time.perf_counter() - clock
    return RouteOutcome(deformed, correspondence, t2s, report, _orientation_warnings(report["spectral"]), seconds,
                        transforms if fit else None, pending if fit else None)


def complete_route(src: PreparedShape, tgt: PreparedShape, route: RouteOutcome, network_deformed: np.ndarray,
                   spectra: tuple[ShapeSpectrum, ShapeSpectrum], *, tgt_scale: float = 1.0) -> RouteOutcome:
    """A route refined with `provisional=True`, its final map read at every full-resolution source vertex
    (the orientation scores and map gaps of the report read anew); a complete route is returned as it is.
    `network_deformed`: the seed's deformed source the route started from."""
    if route.pending is None:
        return route
    clock = time.perf_counter()
    report = {**route.report, "spectral": dict(route.report["spectral"]), "fit": dict(route.report["fit"])}
    refitted, transforms, correspondence = _dense_read(src, tgt, route.transforms, route.pending, report["fit"],
                                                       tgt_scale)
    report["fit"].update(_map_gaps(network_deformed, refitted, tgt.verts[correspondence], tgt_scale))
    network_map = cKDTree(tgt.verts).query(network_deformed)[1].astype(np.int64)
    _score_orientation(report["spectral"], _SenseScore(src, tgt, spectra[0]), correspondence, network_map)
    seconds = {**route.seconds, "fit": route.seconds["fit"] + time.perf_counter() - clock}
    return route._replace(deformed=refitted, transforms=transforms, correspondence=correspondence, report=report,
                          seconds=seconds, warnings=_orientation_warnings(report["spectral"]), pending=None)


class _Pending(NamedTuple):
    """What the final read of a refitted route needs: the bases, functional map and anchor rows of the
    anchored read, the refitted source (full resolution, network frame) and the dense step's rounds."""

    bases: tuple
    fmap: np.ndarray
    anchor: tuple | None
    refitted: np.ndarray
    rounds: int


def _dense_read(src: PreparedShape, tgt: PreparedShape, transforms: NodeTransforms, pending: _Pending, info: dict,
                tgt_scale: float) -> tuple[np.ndarray, NodeTransforms, np.ndarray]:
    """The final read: (the source deformed, full resolution, network frame; its transforms; its map).

    The map anchored to the refitted deformation (the guess) is read first. Onto a mesh, the dense step then
    pulls the refit onto the target's surface near the guess (`pending.rounds` of `ud2e.deform.surface_fit`)
    and every source vertex takes the target vertex nearest its deformed position among those within
    `surface_rings` edges of its guessed vertex. With no rounds, onto a point cloud, or onto a mesh too coarse
    for the rings, the guess is the map.
    `info` (the report's "fit" section) gets the surface gaps (mean distance to the tangent plane of the
    nearest target vertex near the guess): the decimated source's before the step, the full-resolution
    source's after it."""
    guess = read_map(*pending.bases, pending.fmap, pending.anchor, both_ways=False)[0]
    if pending.rounds == 0 or len(tgt.faces) == 0:
        return pending.refitted, transforms, guess
    rings = surface_rings(tgt.verts, tgt.faces)
    if rings == 0:
        return pending.refitted, transforms, guess
    p, rows = src.prepared, representative_rows(src)
    normals = target_normals(tgt.verts, tgt.faces)
    fitted = fit_to_surface(p.verts.numpy(), p.nodes.numpy(), p.anchors, p.graph_edge_index.numpy(), transforms,
                            tgt.verts - tgt.center, tgt.faces, normals, guess[rows], rings=rings,
                            rounds=pending.rounds, offsets=src.decimation.verts - src.verts[rows])
    with torch.no_grad():
        refitted = deform_full_resolution(src, tgt.center, fitted.transforms, full_resolution_source_anchors(src))
    refitted = refitted.numpy().astype(np.float64)
    correspondence = nearest_vertices_near(refitted, guess, tgt.verts, tgt.faces, rings=rings)
    heights = np.einsum("ij,ij->i", refitted - tgt.verts[correspondence], normals[correspondence])
    info.update({"surface_rounds": pending.rounds, "surface_rings": rings,
                 "surface_gap_before": fitted.residual_before / tgt_scale,
                 "surface_gap_after": float(np.abs(heights).mean()) / tgt_scale})
    return refitted, fitted.transforms, correspondence


def surface_rings(verts: np.ndarray, faces: np.ndarray) -> int:
    """The rings of triangles that SURFACE_REACH x sqrt(area) spans on a mesh (by its mean edge length), at most
    SURFACE_MAX_RINGS; 0 where its edges are longer than that reach."""
    corners = np.asarray(verts, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    area = mesh_area(verts, faces)
    edge = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).mean()
    span = SURFACE_REACH * np.sqrt(area) / max(edge, 1e-12)
    return 0 if span < 1.0 else int(min(np.round(span), SURFACE_MAX_RINGS))


SPECTRAL_STEP = 2  # eigenfunctions added per ZoomOut iteration (step 1 measured no better with the anchor)
# The refit starts from the network's transforms, near the goals: 5 alternations fit as well as 10 or 20 (3.52,
# 3.51, 3.51 cm on 20 held-out synthetic pairs, benchmarks/route_constants.py) in half the time (0.15 s a pair)
FIT_ITERATIONS = 5


def pair_spectra(src: PreparedShape, tgt: PreparedShape, k: int, samples: int
                 ) -> tuple[ShapeSpectrum, ShapeSpectrum]:
    """Both shapes' `ShapeSpectrum`. A point cloud's Laplacian differs from a mesh's: when either is one, both
    take the point-cloud operator, so that the two bases are eigenfunctions of the same kind of operator and
    the functional map can be diagonal."""
    point_cloud = len(src.decimation.faces) == 0 or len(tgt.decimation.faces) == 0
    return (shape_spectrum(src, k, samples, point_cloud=point_cloud, role="source"),
            shape_spectrum(tgt, k, samples, point_cloud=point_cloud, role="target"))


def refine_spectrally(src: PreparedShape, tgt: PreparedShape, deformed: np.ndarray, settings: SpectralSettings, *,
                      both_ways: bool = True, source_rows: np.ndarray | None = None,
                      spectra: tuple[ShapeSpectrum, ShapeSpectrum] | None = None) -> tuple[SpectralMap, dict]:
    """ZoomOut seeded by the deformation's target -> source map and anchored to the deformed source, on bases
    of the decimated meshes read at full resolution (or, for inputs above SPECTRAL_FULL_RESOLUTION vertices,
    between the decimated meshes, and then `source_rows` is ignored); what the report says about it. Positions
    in the network's frame. `spectra`: both shapes' (`pair_spectra`), computed here when not given."""
    if spectra is None:
        spectra = pair_spectra(src, tgt, settings.k, settings.samples)
    s_spec, t_spec = spectra
    k = int(min(settings.k, s_spec.coarse.shape[1], t_spec.coarse.shape[1]))
    seed = cKDTree(deformed).query(tgt.verts)[1].astype(np.int64)
    weight = settings.anchor_weight(len(tgt.faces) == 0)
    zoomout = {"k": k, "step": SPECTRAL_STEP, "anchor": deformed if weight > 0 else None,
               "anchor_weight": weight or ANCHOR_WEIGHT}
    full = s_spec.full is not None and t_spec.full is not None
    try:
        if full:
            refined = refine_map_spectrally(src.verts, src.faces, tgt.verts, tgt.faces, seed, both_ways=both_ways,
                                            source_rows=source_rows, bases=(s_spec.full[:, :k], t_spec.full[:, :k]),
                                            samples=(s_spec.samples, t_spec.samples), **zoomout)
        else:
            s_dec, t_dec = src.decimation, tgt.decimation
            empty = np.zeros((0, 3), dtype=np.int64)
            refined = refine_map_through_decimation(
                src.verts, (s_dec.verts, empty if s_spec.point_cloud else s_dec.faces, s_dec.vertex_map), tgt.verts,
                (t_dec.verts, empty if t_spec.point_cloud else t_dec.faces, t_dec.vertex_map), seed,
                samples=settings.samples, bases=(s_spec.coarse[:, :k], t_spec.coarse[:, :k]), **zoomout)
    except (ValueError, RuntimeError) as err:  # a degenerate shape
        raise ValueError(f"spectral refinement failed: {str(err).splitlines()[0]}") from None
    info = {"k": int(refined.fmap.shape[0]), "samples": settings.samples, "step": SPECTRAL_STEP,
            "anchor_weight": weight,
            "resolution": ("full (bases of the decimated meshes, interpolated)" if full
                           else "decimated meshes, carried to full resolution"),
            "seconds": {name: round(value, 4) for name, value in refined.seconds.items()}}
    return refined, info


# ZoomOut can settle on the mirror image of its seed (a left-right symmetric body has two near-isometric maps,
# and the anchor only leans towards the seed's). A refined map that reverses the surface's orientation where its
# seed kept it is refined again with the anchor weighed SENSE_FACTORS times more, and the first that keeps the
# orientation is kept (else the one that keeps it best).
SENSE_FACTORS = (2.0, 4.0)
SENSE_DROP = 0.3  # ... also one whose orientation fell this far below its seed's (limbs swapped on the way)
SENSE_GAIN = 0.1  # a heavier anchor's map replaces the first only when it keeps the orientation this much better


class _SenseScore:
    """The orientation score (`ud2e.mesh.map_orientation`) of maps onto a target mesh, read on the source's
    decimation (its patches made once, each decimated vertex mapped as its representative full vertex is);
    None onto a point cloud or a source without a reading."""

    def __init__(self, src: PreparedShape, tgt: PreparedShape, spectrum: ShapeSpectrum) -> None:
        self.src, self.tgt, self.reading = src, tgt, spectrum.reading
        self.usable = len(tgt.faces) > 0 and spectrum.reading is not None
        self.rows = representative_rows(src)
        self.normals = target_normals(tgt.verts, tgt.faces) if self.usable else None

    def __call__(self, source_to_target: np.ndarray) -> float | None:
        """The score of a map given at every full-resolution source vertex, or at `rows` only."""
        if not self.usable:
            return None
        at = source_to_target if len(source_to_target) == len(self.rows) else source_to_target[self.rows]
        dec = self.src.decimation
        return orientation_score(dec.verts, dec.faces, self.tgt.verts, self.tgt.faces, at, reading=self.reading,
                                 normals=self.normals)


def _refine_keeping_sense(src: PreparedShape, tgt: PreparedShape, deformed: np.ndarray, settings: SpectralSettings,
                          seed_map: np.ndarray, sense: _SenseScore, **kwargs) -> tuple[SpectralMap, dict]:
    """`refine_spectrally`, refined again with a heavier anchor when it flips the seed's orientation (see
    SENSE_FACTORS); the report's "keeps_sense" section says what happened (absent onto a point cloud)."""
    refined, info = refine_spectrally(src, tgt, deformed, settings, **kwargs)
    if not sense.usable:
        return refined, info
    seed, first = sense(seed_map), sense(refined.source_to_target)
    record = {"seed_orientation": seed, "refined_orientation": first, "anchor_weights_tried": []}
    info["keeps_sense"] = record
    weight = settings.anchor_weight(False)
    # kept (not reversed, and not fallen far below its seed's), nothing to keep, or plain ZoomOut asked for
    if (first >= 0.0 and first >= seed - SENSE_DROP) or seed < 0.0 or weight == 0:
        return refined, info
    best, best_score, best_info = refined, first, info
    for factor in SENSE_FACTORS:
        heavier = settings._replace(anchor=weight * factor)
        again, again_info = refine_spectrally(src, tgt, deformed, heavier, **kwargs)
        value = sense(again.source_to_target)
        record["anchor_weights_tried"].append({"anchor_weight": weight * factor, "orientation": value})
        if value > best_score + SENSE_GAIN:
            best, best_score, best_info = again, value, again_info
        if value >= max(0.0, seed - SENSE_DROP):
            break
    best_info["keeps_sense"] = record
    record["kept_anchor_weight"] = best_info["anchor_weight"]
    return best, best_info


def _score_orientation(info: dict, sense: _SenseScore, final_map: np.ndarray, network_map: np.ndarray) -> None:
    """Put the orientation scores of the final and of the network's map into the spectral report `info`."""
    info["orientation_score"], info["network_orientation_score"] = sense(final_map), sense(network_map)
    info["orientation_note"] = ("the share of coarse source triangles (between geodesic patches of the source's "
                                "decimation) whose image keeps the surface's orientation minus the share "
                                "reversed: +1 for a correct map, -1 for a mirrored one (ud2e.mesh.map_orientation)")


def representative_rows(src: PreparedShape) -> np.ndarray:
    """The full-resolution vertex nearest to every decimated vertex of a prepared shape."""
    return cKDTree(src.verts).query(src.decimation.verts)[1].astype(np.int64)


def _fit_to_map(src: PreparedShape, tgt: PreparedShape, transforms: NodeTransforms, at_rows: np.ndarray,
                rows: np.ndarray, tgt_scale: float) -> tuple[np.ndarray, NodeTransforms, dict]:
    """The node transforms refitted (from the network's) so that every decimated source vertex reaches the
    target vertex the refined map gives its representative `rows` (`at_rows`; `ud2e.deform.fit`); the
    full-resolution source they deform (the network's frame), the fitted transforms and the ARAP residuals, in
    the target's units."""
    p = src.prepared
    # Each decimated vertex goes where the map sends its representative, plus the offset between the two (QEM
    # moves the vertices it keeps), so that a map onto an identical copy asks for no motion.
    goals = tgt.verts[at_rows] + (src.decimation.verts - src.verts[rows]) - tgt.center
    fitted = fit_to_goals(p.verts.numpy(), p.nodes.numpy(), p.anchors, p.graph_edge_index.numpy(), transforms,
                          goals, iterations=FIT_ITERATIONS)
    with torch.no_grad():
        refitted = deform_full_resolution(src, tgt.center, fitted.transforms, full_resolution_source_anchors(src))
    info = {"arap_before": fitted.arap_before / tgt_scale, "arap_after": fitted.arap_after / tgt_scale,
            "goal_residual_after": fitted.residual_after / tgt_scale}
    return refitted.numpy().astype(np.float64), fitted.transforms, info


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
            f"{ORIENTATION_DOUBT}, where {DOUBT_CAUGHT[0]} of {DOUBT_CAUGHT[1]} wrong and {DOUBT_FALSE[0]} of "
            f"{DOUBT_FALSE[1]} right maps of synthetic bodies in hard poses lie): look at match.png for swapped "
            "limbs or a mirrored map"]
