"""The result of a match in the target's own frame, and report.json, built from the stages' own sections.

Shapes: source (V, 3), target (W, 3); maps are int64 vertex indices.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from scipy.spatial import cKDTree

from ud2e.match.candidates import SCREEN_K
from ud2e.match.frames import FRAME_SURE, GIVEN_CHECK_CONFIDENCE, SAME_FRAME_DEGREES
from ud2e.match.options import MatchOptions
from ud2e.match.tries import MAPS_APART, PairInputs, Tried, Try

if TYPE_CHECKING:
    from ud2e.match.matcher import Matcher

__all__ = ["REPORT_FORMAT", "build_report", "chamfer_np", "result_in_target_frame"]

REPORT_FORMAT = "ud2e-match-v2"
DEGENERATE_SHARE = 0.1  # a map hitting fewer distinct target vertices than this share of min(V, W) is degenerate
WORSE_FACTOR = 1.05  # a final Chamfer above this factor times the undeformed start's is "worse"


def result_in_target_frame(pair: PairInputs, best: Try, options: MatchOptions):
    """The kept try's deformation and maps in the target's own frame and units, the Chamfer distances before
    and after, and the warnings of the route and of the map."""
    tgt_rot, src, tgt = best.tgt_rot, best.src, best.tgt
    deformed, route, warnings = best.deformed, best.route, []
    if route is None:
        correspondence, refined_t2s = cKDTree(tgt.verts).query(deformed)[1].astype(np.int64), None
    else:
        deformed, correspondence, refined_t2s = route.deformed, route.correspondence, route.target_to_source
        warnings += route.warnings
    deformed = (deformed / pair.tgt_scale) @ tgt_rot  # back to the target's own frame and units
    centred = ((best.src_verts - src.center + tgt.center) / pair.tgt_scale) @ tgt_rot
    target = pair.tgt_mesh.verts
    chamfer = {"before": chamfer_np(centred, target), "after": chamfer_np(deformed, target),
               "units": "target units squared", "before_is": "source centred on the target's centre"}
    if options.one_sided:
        chamfer["one_sided_before"] = chamfer_np(target, centred, one_sided=True)
        chamfer["one_sided_after"] = chamfer_np(target, deformed, one_sided=True)
    warnings += map_warnings(chamfer, correspondence, target, options.one_sided)
    return deformed, correspondence, refined_t2s, chamfer, warnings


def build_report(pair: PairInputs, tried: Tried, options: MatchOptions, chamfer: dict, correspondence: np.ndarray,
            given_check: dict, timings: dict, warnings: list[str], matcher: Matcher) -> dict:
    """report.json, from the stages' own sections."""
    best = tried.best
    kept = next(c for t, c in zip(tried.tries, tried.candidates) if t is best)
    report = {"format": REPORT_FORMAT, "source": pair.names[0], "target": pair.names[1],
              "source_format": pair.source_format, **best.report}
    if best.route is not None:
        report.update(best.route.report)
    frame_report = {"source_up_axis": options.source_up, "target_up_axis": options.target_up,
                    "network": "metres, Y up, facing +Z", "option": options.frame,
                    "source_mode": options.frame_mode("source"), "target_mode": options.frame_mode("target"),
                    "source_rotation": np.round(best.src_rot, 6).tolist(),
                    "target_rotation": np.round(best.tgt_rot, 6).tolist(),
                    "rotation_note": "each input's rotation into the network's frame: verts @ R.T"}
    for role, estimate, used in (("source", pair.estimates[0], kept.source.label),
                                 ("target", pair.estimates[1], kept.target.label)):
        if estimate is not None:
            frame_report[f"{role}_estimate"] = {**estimate.to_report(), "used": used == "estimate",
                                                "frame_used": used}
    if given_check:
        frame_report["given_check"] = given_check
        frame_report["given_check_note"] = (
            f"--frame given: when an input's estimated frame (confidence at least {GIVEN_CHECK_CONFIDENCE}) lies "
            f"{SAME_FRAME_DEGREES:g} degrees or more from its given one, the pair is matched once more with "
            f"every such input in its estimated frame; a map there more than {MAPS_APART} of the target's size "
            "apart (mean) from the kept one doubts it when its ARAP residual is lower or its estimates are at "
            f"least {FRAME_SURE} sure")
    if tried.report:
        frame_report["seed"] = kept.seed
        frame_report["candidates"] = tried.report
        frame_report["candidates_note"] = (
            "frames x seeds (ud2e.match.candidates): each screened cheaply (ZoomOut to "
            f"{SCREEN_K} eigenfunctions between the decimations); the network's seed in the estimated frames and "
            "the best other by screen score routed, and the routed one with the highest judge score kept")
    for name, stage in best.stages.items():  # back to input units: Chamfer is a squared distance, ARAP a distance
        for values in stage.values():
            for key in values:
                if key.startswith(("chamfer", "arap_before", "arap_after")):
                    values[key] /= best.stage_scales[name] ** (2 if key.startswith("chamfer") else 1)
    src, tgt = best.src, best.tgt
    report.update({
        "checkpoint": {"path": None if matcher.checkpoint is None else str(matcher.checkpoint),
                       "config_name": matcher.config.name},
        "vertices": {"source": len(pair.src_mesh.verts), "source_decimated": len(src.decimation.verts),
                     "target": len(pair.tgt_mesh.verts), "target_decimated": len(tgt.decimation.verts),
                     "source_nodes": int(src.prepared.nodes.shape[0]),
                     "distinct_target_vertices": int(len(np.unique(correspondence)))},
        "target_is_point_cloud": pair.tgt_mesh.is_point_cloud,
        "frame": frame_report,
        "units": {"option": options.units, "source_scale": pair.src_scale, "target_scale": pair.tgt_scale,
                  "rescaled": pair.src_scale != 1.0 or pair.tgt_scale != 1.0,
                  "source_bbox_diagonal": float(np.linalg.norm(np.ptp(pair.src_mesh.verts, axis=0))),
                  "target_bbox_diagonal": float(np.linalg.norm(np.ptp(pair.tgt_mesh.verts, axis=0))),
                  "note": "each input was scaled by its own factor for the network (model trained in "
                          "metres); outputs and Chamfer distances are in the target's units"},
        "chamfer": chamfer,
        "stages": best.stages,
        "stage_chamfer": "on the decimated meshes, in the units of the stage's fixed shape, squared; "
                         + ("one-sided, target -> deformed (--partial)" if options.one_sided else "symmetric"),
        "options": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(options).items()},
        "timings_s": timings,
        "warnings": warnings,
    })
    return report


def chamfer_np(x: np.ndarray, y: np.ndarray, *, one_sided: bool = False) -> float:
    """Chamfer distance (mean squared nearest distances, x->y plus y->x) in float64 with k-d trees, queried on
    as many threads as torch uses (`--threads`): the same distances (110k random points: 0.23 -> 0.12 s a
    query on two threads)."""
    workers = torch.get_num_threads()
    total = float(np.mean(cKDTree(y).query(x, workers=workers)[0] ** 2))
    return total if one_sided else total + float(np.mean(cKDTree(x).query(y, workers=workers)[0] ** 2))


def map_warnings(chamfer: dict, correspondence: np.ndarray, target: np.ndarray, partial: bool) -> list[str]:
    """A deformation that made the match worse than the undeformed start, and a collapsed map."""
    warnings = []
    key = "one_sided_" if partial else ""
    before, after = chamfer[f"{key}before"], chamfer[f"{key}after"]
    num_target = len(target)
    noise = 1e-10 * float(np.sum(np.ptp(target, axis=0) ** 2))  # float round-off on a perfect match
    if after > WORSE_FACTOR * before + noise:
        warnings.append(f"the deformation made the Chamfer distance worse than the undeformed source ({before:.4g} "
                        f"-> {after:.4g}): the pair may be far from what the model knows (human bodies in "
                        "metres, Y up, facing +Z); check units and axes, or try --adapt / --refine")
    distinct = len(np.unique(correspondence))
    if distinct < DEGENERATE_SHARE * min(len(correspondence), num_target):
        warnings.append(f"the map is degenerate: the {len(correspondence)} source vertices go to only {distinct} "
                        f"distinct target vertices of {num_target}; check units and axes (--units, --up-axis)")
    return warnings
