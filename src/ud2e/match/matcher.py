"""Dense correspondence between any two meshes with a trained UD2E-Net (what `ud2e match` runs).

Inputs (files, `trimesh.Trimesh` objects or arrays; `ud2e.match.inputs`) of any resolution and connectivity
are validated and brought into the network's frame (`ud2e.mesh.frame`: metres, Y up, facing +Z), each on
its own: rotated by a frame from its estimated canonical frame (`ud2e.core.frame_estimator`; constrained to an
up axis given in `MatchOptions`) or by its given up axis (`MatchOptions.frame="given"`), and scaled by its own
factor (guessed from its size, or from `MatchOptions.units`); then decimated and centred for the network
(`inference.prepare_shape`, once an input: `ud2e.match.tries.FramedShapes`); the predicted node transforms
move the full-resolution source (section 4.1). The default route has candidates (frames x seeds,
`ud2e.match.candidates`): screened, the best routed (`ud2e.core.route`), one kept by the judge.
Optional test-time stages, in this order: fine-tuning a copy of the network on the pair (`ud2e.core.adapt`),
target-latent optimization (the paper, section 4.4) and node-transform refinement (`ud2e.match.refine`). With a
template (FAUST scans, section 4.4) the template is deformed onto the source and onto the target, and the
correspondence is composed through it.

The outputs are in the target's own frame and units: the deformed source (V, 3), the correspondence (per
source vertex, the nearest target vertex to its deformed position) and, the other way round,
`MatchResult.target_to_source` (per target vertex, the source vertex whose deformed position is nearest).
The report's warnings (also printed by `ud2e match`) flag the silent failures: a map that may be wrong (its
orientation score, a close rival whose map differs, a given frame the estimator doubts), a deformation that made
the Chamfer distance worse than the undeformed start, a degenerate map (few distinct target vertices), inputs
whose sizes disagree with the units given, inputs with many components or a stray part, and inputs that do not
stand upright or face +Z.
`MatchResult.save` writes a result folder (`ud2e.match.files`).

Shapes: source (V, 3), target (W, 3), decimated (V_d, 3), template (T, 3), correspondence (V,).
"""

from __future__ import annotations

import importlib.resources
import os
import time
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from ud2e.config import RunConfig
from ud2e.core.adapt import adapt_network
from ud2e.core.checkpoint import load_model
from ud2e.core.inference import (PreparedShape, deform_full_resolution, full_resolution_source_anchors, predict_transforms,
                                 prepare_shape)
from ud2e.core.route import (RouteOutcome, complete_route, pair_spectra, refine_route, refine_spectrally,
                             representative_rows)
from ud2e.deform.embedded import NodeTransforms, apply_embedded_deformation
from ud2e.match.inputs import MeshInput, load_input
from ud2e.match.candidates import (JUDGE_MARGIN, SEEDS, Candidate, Screen, frame_belief, frame_prior, judge_score,
                                   screen, settled, votes,
                                   screen_score, shortlist)
from ud2e.match.frames import (FRAME_DOUBT, FRAME_SURE, GIVEN_CHECK_CONFIDENCE, SAME_FRAME_DEGREES, FrameCandidate,
                               frame_candidates,
                               frame_variants)
from ud2e.match.maps import carry_attributes
from ud2e.match.options import MatchOptions
from ud2e.match.report import build_report, result_in_target_frame
from ud2e.match.shape_cache import ShapeCache, content_key
from ud2e.match.refine import alignment_chamfer, optimize_target_latent, refine_node_transforms
from ud2e.match.partial import PARTIAL_BOUNDARY, boundary_ratio, is_partial, match_partial
from ud2e.match.tries import MAPS_APART, FramedShapes, PairInputs, Tried, Try, maps_apart, size_warnings
from ud2e.mesh.checks import orientation_warnings
from ud2e.mesh.closest import closest_points_on_mesh
from ud2e.mesh.sampling import farthest_point_subsample
from ud2e.mesh.surface_points import SurfacePoints, closest_points_near_vertices
from ud2e.mesh.decimate import Decimation
from ud2e.mesh.frame import input_scale, up_axis_rotation, yaw_rotation
from ud2e.mesh.hole_filling import fill_holes
from ud2e.mesh.io import Mesh
from ud2e.mesh.map_orientation import orientation_score
from ud2e.mesh.principal_axes import rotation_angle
from ud2e.mesh.scan_cuts import area_weighted_normals
from ud2e.nn.model import UD2ENet

__all__ = ["MatchResult", "Matcher", "default_checkpoint"]

DOUBT = "the map may be wrong"  # how every doubt about a kept map begins
FRAME_DOUBT_MEASURED = ("600 estimates of held-out synthetic bodies in random rotations, 18 of the 21 more than 45 "
                        "degrees off and 3.3% of the others fall below it")


def default_checkpoint() -> Path:
    """Path of the bundled checkpoint `ud2e/assets/ud2e_synth_cpu.pt` (it may not exist yet)."""
    return Path(str(importlib.resources.files("ud2e") / "assets" / "ud2e_synth_cpu.pt"))


@dataclass(frozen=True)
class MatchResult:
    """One matched pair, in the inputs' own frames and units (the deformed source in the target's).

    Attributes:
        source: the validated source mesh (V vertices, in file order; STL corners merged).
        target: the validated target mesh or point cloud (W vertices).
        deformed: (V, 3) the source deformed onto the target, in the target's frame and units.
        correspondence: (V,) target vertex of every source vertex: the nearest one to its deformed position, or
            the spectral refinement's (`MatchOptions.spectral_k`).
        report: what report.json holds.
        refined_target_to_source: (W,) the spectral refinement's map the other way; None without it, and None
            when the deformation was refitted to the map (`target_to_source` then reads the refitted deformation).
        visible: (V,) bool, for a partial target (`ud2e.match.partial`): whether the source vertex has a
            counterpart in the target; its `correspondence` is then the target vertex nearest its deformed
            position, and correspondence.txt holds -1. None for a whole target (every vertex has one).
    """

    source: Mesh
    target: Mesh
    deformed: np.ndarray
    correspondence: np.ndarray
    report: dict
    refined_target_to_source: np.ndarray | None = None
    visible: np.ndarray | None = None

    @cached_property
    def target_to_source(self) -> np.ndarray:
        """(W,) for every target vertex, a source vertex: the refinement's, or the one whose deformed position
        is nearest to it."""
        if self.refined_target_to_source is not None:
            return self.refined_target_to_source
        return cKDTree(self.deformed).query(self.target.verts)[1].astype(np.int64)

    @cached_property
    def surface_points(self) -> SurfacePoints:
        """Per source vertex, a point on the target's surface, in the target's frame: (face (V,), barycentric
        (V, 3), points (V, 3)), the closest point to its deformed position among the target triangles within
        two rings of its target vertex (`ud2e.mesh.surface_points`), so that it stays on the part the map
        chose (a hand resting on a hip does not pull it onto the hip).

        Raises:
            ValueError: the target is a point cloud (it has no surface).
        """
        if self.target.is_point_cloud:
            raise ValueError(f"surface points need a target mesh with faces; the target is a point cloud "
                             f"({len(self.target.verts)} points): use the vertex map (correspondence) instead")
        return closest_points_near_vertices(self.deformed, self.correspondence, self.target.verts, self.target.faces)

    def to_source(self, values: np.ndarray) -> np.ndarray:
        """Carry per-target-vertex values (W, ...) (labels, colours, UVs) onto the source: (V, ...)."""
        return carry_attributes(values, self.correspondence, what="target values")

    def to_target(self, values: np.ndarray) -> np.ndarray:
        """Carry per-source-vertex values (V, ...) onto the target through `target_to_source`: (W, ...)."""
        return carry_attributes(values, self.target_to_source, what="source values")

    def save(self, folder: str | os.PathLike[str], *, overwrite: bool = False, picture: bool = True,
             mesh_format: str | None = None, npy: bool = False, surface_points: bool = False) -> Path:
        """Write the result folder (see `ud2e.match.files.write_match_result`); returns `folder`."""
        from ud2e.match.files import write_match_result

        return write_match_result(self, folder, overwrite=overwrite, picture=picture, mesh_format=mesh_format,
                                  npy=npy, surface_points=surface_points)


class Matcher:
    """A loaded network and its configuration, matching pair after pair (the model is loaded once).

    Args:
        model: the network (its weights stay fixed).
        config: the run configuration stored with the checkpoint (geometry and loss weights are read).
        checkpoint: where the model came from (for the report).
        device: where the network and the optimization loops run.
        progress: show a progress bar on stderr during `--adapt` (the one slow stage).
    """

    def __init__(
        self, model: UD2ENet, config: RunConfig, checkpoint: Path | None = None, *,
        device: str | torch.device = "cpu", progress: bool = False,
    ) -> None:
        self.device = torch.device(device)
        self.progress = progress
        self.model = model.to(self.device).eval()
        self.config = config
        self.checkpoint = checkpoint
        self._templates: dict[tuple, tuple[Mesh, PreparedShape, float, list[str]]] = {}
        self._frame_estimator = None  # loaded on the first --frame estimate
        self._cache = ShapeCache()  # each input's own work, for the next pairs that share it

    @classmethod
    def from_checkpoint(
        cls, path: str | os.PathLike[str] | None = None, *, device: str | torch.device = "cpu",
        progress: bool = False,
    ) -> Matcher:
        """Load a checkpoint (default: the bundled one) into a Matcher.

        Raises:
            ValueError: no bundled checkpoint, a missing or corrupt file, or weights that do not fit its config.
        """
        if path is None:
            path = default_checkpoint()
            if not path.is_file():
                raise ValueError(f"no bundled checkpoint at {path}; pass --checkpoint")
        path = Path(path)
        model, config = load_model(path)
        return cls(model, config, path, device=device, progress=progress)

    # ------------------------------------------------------------------------------------------ stages

    def _prepare(self, mesh: Mesh, verts: np.ndarray, seed: int, role: str,
                 decimation: Decimation | None = None) -> PreparedShape:
        """Prepare `mesh` with its vertices replaced by `verts` (in the network's frame and units), decimated
        anew or by the given `decimation` (of the same vertices)."""
        geometry = self.config.geometry
        generator = torch.Generator().manual_seed(seed)
        if decimation is None and mesh.is_point_cloud and len(verts) > geometry.decimate_to:
            decimation = farthest_point_subsample(verts, geometry.decimate_to, seed)
        try:
            return prepare_shape(
                verts, mesh.faces, geometry, network_prepare=UD2ENet.prepare, generator=generator,
                decimation=decimation,
            )
        except (ValueError, RuntimeError, IndexError) as err:
            kind = "point cloud (kNN graph)" if mesh.is_point_cloud else "mesh"
            raise ValueError(f"cannot prepare the {role} {kind} for the network: {str(err).splitlines()[0]}") from None

    def _deform(
        self, moving: PreparedShape, fixed: PreparedShape, options: MatchOptions, timings: dict[str, float], *,
        prediction: NodeTransforms | None = None,
    ) -> tuple[np.ndarray, dict, NodeTransforms]:
        """Full-resolution `moving` deformed onto `fixed` (working units, fixed's frame), per-stage Chamfers and
        the final node transforms; `prediction`: the network's (self-referenced) transforms, made before."""
        clock = time.perf_counter()
        src, tgt = moving.prepared.to(self.device), fixed.prepared.to(self.device)
        with torch.no_grad():
            if prediction is None:
                transforms = predict_transforms(self.model, src.inputs, tgt.inputs, self_reference=True)
            else:
                transforms = NodeTransforms(prediction.rot.to(self.device), prediction.trans.to(self.device))
            centred = float(alignment_chamfer(src.verts, tgt.verts, partial=options.one_sided))
            predicted = self._chamfer(src, tgt, transforms, options.one_sided)
        stages = {"network": {"chamfer_before": centred, "chamfer_after": predicted}}
        timings["network"] += time.perf_counter() - clock

        clock = time.perf_counter()
        model = self.model
        if options.adapt_steps > 0:
            adapted = adapt_network(self.model, src, tgt, self.config.losses, steps=options.adapt_steps,
                                    lr=options.adapt_lr, progress=self.progress)
            model = adapted.model
            with torch.no_grad():
                # the adapted copy is fitted to this pair: its own prediction onto the source means nothing
                transforms = predict_transforms(model, src.inputs, tgt.inputs, self_reference=False)
            after = self._chamfer(src, tgt, transforms, False)
            stages["adapt"] = {"chamfer_before": predicted, "chamfer_after": after,
                               "steps": options.adapt_steps, "lr": options.adapt_lr}
        timings["adapt"] += time.perf_counter() - clock

        clock = time.perf_counter()
        if options.latent_steps > 0:
            latent = optimize_target_latent(
                model, src.inputs, tgt.inputs, src.verts, src.nodes, src.anchors, tgt.verts,
                steps=options.latent_steps, lr=options.latent_lr, partial=options.one_sided,
            )
            transforms = latent.transforms
            stages["latent"] = {"chamfer_before": latent.chamfer_before, "chamfer_after": latent.chamfer_after,
                                "steps": options.latent_steps}
        timings["latent"] += time.perf_counter() - clock

        clock = time.perf_counter()
        if options.refine_steps > 0:
            weight = self.config.losses.arap if options.arap_weight is None else options.arap_weight
            refined = refine_node_transforms(
                src.verts, src.nodes, src.anchors, src.graph_edge_index, transforms, tgt.verts,
                steps=options.refine_steps, lr=options.refine_lr, arap_weight=weight, partial=options.one_sided,
                oriented=_orientation(moving, fixed, src.verts) if options.one_sided else None,
            )
            transforms = refined.transforms
            stages["refine"] = {"chamfer_before": refined.chamfer_before, "chamfer_after": refined.chamfer_after,
                                "arap_before": refined.arap_before, "arap_after": refined.arap_after,
                                "arap_weight": weight, "steps": options.refine_steps}
        timings["refine"] += time.perf_counter() - clock

        clock = time.perf_counter()
        with torch.no_grad():
            cpu = NodeTransforms(transforms.rot.detach().cpu(), transforms.trans.detach().cpu())
            deformed = deform_full_resolution(moving, fixed.center, cpu, full_resolution_source_anchors(moving))
        timings["deformation"] += time.perf_counter() - clock
        return deformed.numpy().astype(np.float64), stages, cpu

    @staticmethod
    def _chamfer(src, tgt, transforms: NodeTransforms, partial: bool) -> float:
        deformed = apply_embedded_deformation(src.verts, src.nodes, transforms.rot, transforms.trans, src.anchors)
        return float(alignment_chamfer(deformed, tgt.verts, partial=partial))

    def _template(
        self, path: Path, options: MatchOptions, timings: dict[str, float]
    ) -> tuple[Mesh, PreparedShape, float, list[str]]:
        key = (str(path.resolve()), options.seed, options.source_up, options.units)
        if key not in self._templates:
            clock = time.perf_counter()
            loaded = load_input(path, "template", allow_point_cloud=False)
            mesh, warnings = loaded.mesh, list(loaded.warnings)
            import trimesh  # only here: the default route never imports it

            if not trimesh.Trimesh(mesh.verts, mesh.faces, process=False).is_watertight:
                warnings.append(f"template {path}: not watertight (the paper uses a watertight template)")
            timings["load"] += time.perf_counter() - clock
            clock = time.perf_counter()
            rot = up_axis_rotation(options.source_up)
            scale = input_scale(mesh.verts, options.units)
            verts = scale * mesh.verts @ rot.T
            warnings += orientation_warnings(verts, f"template {path}")
            prepared = self._prepare(mesh, verts, options.seed + 2, "template")
            warnings += [f"template {path}: {w}" for w in prepared.warnings]
            self._templates[key] = (mesh, prepared, scale, warnings)
            timings["prepare"] += time.perf_counter() - clock
        return self._templates[key]

    def _estimate_frame(self, mesh: Mesh, up: np.ndarray | None = None):
        """The bundled frame estimator's `FrameEstimate` of an input (loaded on first use); a mesh with holes,
        but not a part of a body (`ud2e.match.partial.PARTIAL_BOUNDARY`), is seen closed (`ud2e.mesh.
        hole_filling`): the estimator, trained on whole bodies, keeps only the largest piece of a scan whose
        holes cut a limb off, and holes on the chest or face can turn it. On 40 FAUST pairs with 10% of the
        target's area removed in 8 holes (+ 3 mm noise; benchmarks/scan_robustness.py's cut) one holed target
        was estimated facing backwards (confidence 0.96, then matched front to back, 48 cm) and none of them
        closed."""
        if self._frame_estimator is None:
            from ud2e.core.frame_estimator import bundled_frame_estimator

            self._frame_estimator = bundled_frame_estimator()
        verts, faces = mesh.verts, mesh.faces
        if len(faces) and 0.0 < boundary_ratio(verts, faces) <= PARTIAL_BOUNDARY:
            verts, faces = fill_holes(verts, faces)[:2]
        return self._frame_estimator.estimate(verts, faces, up=up)

    def _given_frame_checks(self, meshes: tuple[Mesh, Mesh], best: Try, scales: tuple[float, float],
                            names: tuple[str, str], options: MatchOptions,
                            timings: dict[str, float]) -> tuple[list[str], dict]:
        """Under `--frame given`, whether the inputs look turned from the frames their up axes name.

        When an input's estimated frame lies SAME_FRAME_DEGREES or more from its given one (an estimate below
        GIVEN_CHECK_CONFIDENCE does not count: shapes that are not bodies get such estimates), the pair is matched
        once more with every such input in its estimated frame. When that try's map differs from the kept one,
        and either its refit has the lower ARAP residual (the judge of `ud2e.match.frames`) or every estimate
        it used is sure (FRAME_SURE), the kept map is doubted: a body turned back to front can be fitted
        rigidly the wrong way round, so the residual alone misses some. The kept map is never replaced: the
        caller chose the given frames. Without a route, a sure estimate that far from the given frame is
        warned about alone."""
        judged = options.template is None and options.spectral_k > 0 and options.turns == 1
        given = (up_axis_rotation(options.source_up), up_axis_rotation(options.target_up))
        frames = [FrameCandidate("kept", best.src_rot, None), FrameCandidate("kept", best.tgt_rot, None)]
        warnings, report, turned, sure = [], {}, [], []
        clock = time.perf_counter()
        for index, role in enumerate(("source", "target")):
            if options.frame_mode(role) != "given":
                continue
            estimate = self._estimate_frame(meshes[index])
            angle = float(rotation_angle(estimate.rotation, given[index]))
            report[role] = {"estimate": estimate.to_report(), "degrees_from_given": round(angle, 2)}
            if angle < SAME_FRAME_DEGREES or estimate.confidence < GIVEN_CHECK_CONFIDENCE:  # agrees, or not a body?
                continue
            turned.append(f"the {role} {names[index]} looks turned {angle:.0f} degrees from its given frame")
            frames[index] = FrameCandidate("estimate", estimate.rotation, estimate.confidence)
            sure.append(estimate.confidence)
            if not judged and estimate.confidence >= FRAME_SURE:
                warnings.append(f"{turned[-1]} (--frame given; estimated with confidence {estimate.confidence:.2f}):"
                                " if it is, the map is wrong: look at match.png, or try --frame estimate")
        timings["prepare"] += time.perf_counter() - clock
        if not judged or not turned:
            return warnings, report
        rival = self._try(*meshes, *frames, *scales, names, options, timings)
        trial = report["estimated_frames_try"] = {"arap_residual": rival.residual, "given_arap_residual": best.residual}
        if rival.route is None or best.route is None:
            return warnings, report
        trial["maps_apart"] = maps_apart(meshes[1].verts, best.route.correspondence, rival.route.correspondence)
        fits_better = rival.residual < best.residual
        if trial["maps_apart"] > MAPS_APART and (fits_better or min(sure) >= FRAME_SURE):
            why = (f"the refit fits {best.residual / rival.residual:.2f}x better there" if fits_better else
                   f"the estimates are sure (confidence {min(sure):.2f})")
            warnings.append(f"the map may be wrong: {' and '.join(turned)} (--frame given); matched in the "
                            f"estimated frames, the map differs and {why}: look at match.png, or try --frame "
                            "estimate")
        return warnings, report

    def _choose_turn(self, src: PreparedShape, tgt: PreparedShape, tgt_mesh: Mesh, turns: int,
                     options: MatchOptions) -> tuple[float, dict]:
        """Try `turns` turns of the target (prepared as `tgt`) about the vertical; keep the one whose network
        map, refined spectrally, best keeps the surface's orientation (a body matched back to front reverses
        it). Each turn is scored cheaply: the turned target reuses `tgt`'s decimation, both shapes' bases are
        computed once (intrinsic, the same in every pose), and ZoomOut runs to TURN_SCORE_K on
        TURN_SCORE_SAMPLES samples, read at the decimated source only."""
        if options.template is not None or tgt_mesh.is_point_cloud:
            raise ValueError("turns > 1 (--turns) needs a direct match onto a target mesh with faces (no "
                             "template, no point cloud): the turns are scored by the map's orientation")
        scoring = replace(options, adapt_steps=0, latent_steps=0, refine_steps=0, turns=1,
                          spectral_k=min(TURN_SCORE_K, options.spectral_k), spectral_samples=TURN_SCORE_SAMPLES)
        spare = dict.fromkeys(("network", "adapt", "latent", "refine", "deformation"), 0.0)
        rows = representative_rows(src)
        spectra, candidates = pair_spectra(src, tgt, scoring.spectral_k, scoring.spectral_samples), []
        for turn in np.arange(turns) * 360.0 / turns:
            turned, _ = self._turn(tgt, tgt_mesh, float(turn), np.eye(3), options)
            deformed, _, _ = self._deform(src, turned, scoring, spare)
            refined, _ = refine_spectrally(src, turned, deformed, scoring.spectral, both_ways=False, source_rows=rows,
                                            spectra=spectra)
            at_rows = refined.source_to_target if refined.bases is not None else refined.source_to_target[rows]
            score = orientation_score(src.decimation.verts, src.decimation.faces, turned.verts, turned.faces, at_rows)
            candidates.append((float(turn), score))
        best = max(candidates, key=lambda c: c[1])
        rival = max((c for c in candidates if _angle_between(c[0], best[0]) >= TURN_RIVAL_DEGREES),
                    key=lambda c: c[1], default=None)
        info = {"candidates_deg": [c[0] for c in candidates], "orientation_scores": [c[1] for c in candidates],
                "chosen_deg": best[0], "margin": None if rival is None else best[1] - rival[1],
                "note": "turns of the target about the vertical (the network's +Y), each scored by the orientation "
                        f"score of its map refined to {scoring.spectral_k} eigenfunctions on the decimated source; "
                        f"margin: the chosen one's score minus the best score {TURN_RIVAL_DEGREES:g} degrees or "
                        "more away"}
        return best[0], info

    def _direct(self, src: PreparedShape, tgt: PreparedShape, options: MatchOptions, timings: dict[str, float],
                tgt_scale: float) -> tuple[np.ndarray, dict, RouteOutcome | None]:
        """The direct match: the network's deformation, then the default route's refinement (unless off)."""
        deformed, stages, transforms = self._deform(src, tgt, options, timings)
        if options.spectral_k == 0:
            return deformed, stages, None
        route = refine_route(src, tgt, deformed, transforms, options.spectral, tgt_scale=tgt_scale,
                             surface_rounds=_surface_rounds(options))
        timings["spectral"] += route.seconds["spectral"]
        timings["fit"] += route.seconds["fit"]
        return deformed, stages, route

    def _turn(self, tgt: PreparedShape, tgt_mesh: Mesh, turn: float, tgt_rot: np.ndarray,
              options: MatchOptions) -> tuple[PreparedShape, np.ndarray]:
        """The target turned by `turn` degrees about the vertical (its decimation reused), and its new frame
        rotation (the turn joins the up-axis rotation, so outputs return to the target's own frame)."""
        if turn == 0.0:
            return tgt, tgt_rot
        rotation = yaw_rotation(turn)
        decimation = tgt.decimation._replace(verts=tgt.decimation.verts @ rotation.T)
        turned = self._prepare(tgt_mesh, tgt.verts @ rotation.T, options.seed, "target", decimation)
        return turned, rotation @ tgt_rot

    def _try(self, src_mesh: Mesh, tgt_mesh: Mesh, src_frame: FrameCandidate, tgt_frame: FrameCandidate,
             src_scale: float, tgt_scale: float, names: tuple[str, str], options: MatchOptions,
             timings: dict[str, float]) -> Try:
        """The pair brought into the network's frame by `src_frame` and `tgt_frame`, prepared and matched."""
        clock = time.perf_counter()
        src_rot, tgt_rot = src_frame.rotation, tgt_frame.rotation
        src_verts, tgt_verts = src_scale * src_mesh.verts @ src_rot.T, tgt_scale * tgt_mesh.verts @ tgt_rot.T
        warnings = _frame_warnings(src_verts, f"source {names[0]}", options.frame_mode("source"))
        warnings += _frame_warnings(tgt_verts, f"target {names[1]}", options.frame_mode("target"))
        src = self._prepare(src_mesh, src_verts, options.seed, "source")
        # The same seed for both: a shape is always prepared the same way, so a shape matched onto itself meets
        # the network's self-referenced prediction exactly (`ud2e.core.inference`) and does not move.
        tgt = self._prepare(tgt_mesh, tgt_verts, options.seed, "target")
        warnings += [f"source {names[0]}: {w}" for w in src.warnings]
        warnings += [f"target {names[1]}: {w}" for w in tgt.warnings]
        timings["prepare"] += time.perf_counter() - clock

        report: dict = {}
        if options.turns > 1:
            clock = time.perf_counter()
            turn, report["turns"] = self._choose_turn(src, tgt, tgt_mesh, options.turns, options)
            tgt, tgt_rot = self._turn(tgt, tgt_mesh, turn, tgt_rot, options)
            warnings += _turn_warnings(report["turns"])
            timings["turns"] = timings.get("turns", 0.0) + time.perf_counter() - clock
        stage_scales = {"source->target": tgt_scale}
        if options.template is None:
            deformed, stages, route = self._direct(src, tgt, options, timings, tgt_scale)
            stages = {"source->target": stages}
        else:
            deformed, stages, route, template_warnings, report["template"] = self._through_template(
                src, tgt, options, timings, tgt_scale)
            warnings += template_warnings
            stage_scales = {"template->source": src_scale, "template->target": tgt_scale}
        return Try(src_rot, tgt_rot, src_verts, src, tgt, deformed, stages, stage_scales, route, warnings, report)

    def _through_template(self, src: PreparedShape, tgt: PreparedShape,
                          options: MatchOptions, timings: dict[str, float], tgt_scale: float):
        """The template deformed onto the source and onto the target, the correspondence composed through it."""
        tpl_mesh, tpl, tpl_scale, warnings = self._template(Path(options.template), options, timings)
        on_source, to_source, _ = self._deform(tpl, src, options, timings)
        on_target, to_target, _ = self._deform(tpl, tgt, options, timings)
        clock = time.perf_counter()
        face, bary = closest_points_on_mesh(src.verts, on_source, tpl_mesh.faces)
        deformed = np.einsum("pk,pkd->pd", bary, on_target[tpl_mesh.faces[face]])
        timings["deformation"] += time.perf_counter() - clock
        stages = {"template->source": to_source, "template->target": to_target}
        info = {"path": str(options.template), "vertices": len(tpl_mesh.verts),
                "decimated": len(tpl.decimation.verts), "unit_scale": tpl_scale}
        route = None
        if options.spectral_k > 0:
            route = refine_route(src, tgt, deformed, None, options.spectral, tgt_scale=tgt_scale)
            timings["spectral"] += route.seconds["spectral"]
        return deformed, stages, route, list(warnings), info

    @staticmethod
    def _unused_estimate_warnings(labels: tuple[str, str], names: tuple[str, str], src_estimate,
                                  tgt_estimate) -> list[str]:
        """An estimate left unused (its given frame kept) where no route judges frames."""
        warnings = []
        for role, name, estimate, label in (("source", names[0], src_estimate, labels[0]),
                                            ("target", names[1], tgt_estimate, labels[1])):
            if estimate is not None and label == "given":
                warnings.append(f"{role} {name}: its estimated frame is uncertain (confidence "
                                f"{estimate.confidence:.2f} < {FRAME_DOUBT}), so its given frame (--up-axis) is "
                                f"kept: on {FRAME_DOUBT_MEASURED}")
        return warnings

    @staticmethod
    def _rival_warnings(kept: Candidate, rival: Candidate | None, scores: tuple[float, float],
                        maps: tuple[np.ndarray | None, np.ndarray | None], target: np.ndarray) -> list[str]:
        """A kept candidate with a close rival (judge scores within JUDGE_MARGIN) whose map differs: which of two
        different maps is right is a guess. `target`: the target's vertices as given."""
        if rival is None or maps[0] is None or maps[1] is None or maps_apart(target, *maps) <= MAPS_APART:
            return []
        return [f"{DOUBT}: two candidates score almost the same ({kept.label}: {scores[0]:.2f}, kept; "
                f"{rival.label}: {scores[1]:.2f}) and their maps differ (left and right or front and back may "
                "be swapped): look at match.png, or give the frames (--frame given, --up-axis)"]

    # ------------------------------------------------------------------------------------------ public

    def match(self, source: MeshInput, target: MeshInput, options: MatchOptions | None = None) -> MatchResult:
        """Match one pair; nothing is written.

        The stages, in order: the inputs, the candidates (frames x seeds, `ud2e.match.candidates`) and their
        tries, the judge, the check of given frames, the result in the target's frame, the report.

        Args:
            source: the source: a mesh file, a `trimesh.Trimesh` or (verts, faces) arrays (must have faces).
            target: the target: any of those, a `trimesh.PointCloud` or a (W, 3) array of points.
            options: stages, frames, units and their settings.

        Returns:
            MatchResult in the inputs' frames and units, with the report (timings except writing).

        Raises:
            ValueError: unreadable or invalid inputs (empty, non-finite, a point-cloud source or template).
            TypeError: an input of no accepted type.
        """
        options = MatchOptions() if options is None else options
        timings = dict.fromkeys(("load", "prepare", "network", "adapt", "latent", "refine", "deformation",
                                 "screen", "spectral", "fit"), 0.0)
        pair = self._inputs(source, target, options, timings)
        partial, ratio = is_partial(pair.tgt_mesh, options)
        if partial:
            return match_partial(self, pair, options, timings, ratio)
        result = self._match_inputs(pair, options, timings)
        result.report["partial"] = {"route": "whole", "boundary_ratio": round(ratio, 4),
                                    "detected": options.partial is None}
        return result

    # ------------------------------------------------------------------------------------------ match stages

    def _match_inputs(self, pair: PairInputs, options: MatchOptions, timings: dict) -> MatchResult:
        """The stages after the inputs: the candidates and their tries, the judge, the check of given frames,
        the result in the target's frame, the report."""
        tried = self._judged_tries(pair, options, timings) if _judged(options) else None
        if tried is None:  # no route to judge by, or no eigenbasis to screen with
            tried = self._single_try(pair, options, timings)
        given_warnings, given_check = self._given_frame_checks(
            (pair.src_mesh, pair.tgt_mesh), tried.best, (pair.src_scale, pair.tgt_scale), pair.names, options, timings)
        deformed, correspondence, refined_t2s, chamfer, route_warnings = result_in_target_frame(pair, tried.best,
                                                                                               options)
        warnings = [*pair.warnings, *tried.best.warnings, *tried.warnings, *given_warnings, *route_warnings]
        report = build_report(pair, tried, options, chamfer, correspondence, given_check, timings, warnings, self)
        return MatchResult(pair.src_mesh, pair.tgt_mesh, deformed, correspondence, report, refined_t2s)

    def _inputs(self, source: MeshInput, target: MeshInput, options: MatchOptions, timings: dict) -> PairInputs:
        """The validated inputs, their unit scales and their frame estimates."""
        clock = time.perf_counter()
        src_in = load_input(source, "source", allow_point_cloud=False)
        tgt_in = load_input(target, "target", allow_point_cloud=True)
        timings["load"] += time.perf_counter() - clock
        clock = time.perf_counter()
        keys = (content_key(src_in.mesh), content_key(tgt_in.mesh))
        estimates = [self._input_estimate(loaded.mesh, key, role, options)
                     for role, loaded, key in (("source", src_in, keys[0]), ("target", tgt_in, keys[1]))]
        timings["prepare"] += time.perf_counter() - clock
        scales = input_scale(src_in.mesh.verts, options.units), input_scale(tgt_in.mesh.verts, options.units)
        warnings = [*src_in.warnings, *tgt_in.warnings, *size_warnings((src_in.mesh, tgt_in.mesh), scales, options)]
        return PairInputs(src_in.mesh, tgt_in.mesh, (src_in.name, tgt_in.name),
                     None if src_in.path is None else src_in.path.suffix.lower(), *scales, tuple(estimates),
                     warnings, keys)

    def _input_estimate(self, mesh: Mesh, key: str, role: str, options: MatchOptions):
        """An input's frame estimate (cached by its content), constrained to its up axis where one is given;
        None where its frame is given."""
        mode = options.frame_mode(role)
        if mode == "given":
            return None
        given = up_axis_rotation(options.source_up if role == "source" else options.target_up)
        up = given[1] if mode == "estimate-turn" else None
        return self._cache.get((key, "estimate", None if up is None else tuple(np.round(up, 9))),
                               lambda: self._estimate_frame(mesh, up))

    def _single_try(self, pair: PairInputs, options: MatchOptions, timings: dict) -> Tried:
        """The pair in one frame per input, one seed (the network's): the route, when there is one, cannot judge
        candidates (network only, a template, --turns) or found no eigenbasis to screen them with."""
        frames = []
        for role, estimate in zip(("source", "target"), pair.estimates):
            given = up_axis_rotation(options.source_up if role == "source" else options.target_up)
            frames.append([FrameCandidate("given", given, None)] if estimate is None
                          else frame_candidates(estimate, given, judged=False))
        best = self._try(pair.src_mesh, pair.tgt_mesh, frames[0][0], frames[1][0], pair.src_scale, pair.tgt_scale,
                         pair.names, options, timings)
        warnings = self._unused_estimate_warnings((frames[0][0].label, frames[1][0].label), pair.names,
                                                  *pair.estimates)
        return Tried(best, [best], [Candidate(frames[0][0], frames[1][0], "network")], [], warnings)

    def _judged_tries(self, pair: PairInputs, options: MatchOptions, timings: dict) -> Tried | None:
        """Every candidate screened, the shortlist through the whole route, the judge's pick
        (`ud2e.match.candidates`); None when the shapes have no eigenbasis to screen with."""
        frames = []
        for role, estimate in zip(("source", "target"), pair.estimates):
            given = up_axis_rotation(options.source_up if role == "source" else options.target_up)
            frames.append([FrameCandidate("given", given, None)] if estimate is None else
                          frame_variants(estimate, given, up_given=options.frame_mode(role) == "estimate-turn"))
        shapes = FramedShapes(self, pair, options, timings)
        clock = time.perf_counter()
        try:
            spectra = shapes.spectra(frames[0][0], frames[1][0])
        except ValueError:
            return None  # the single try's route says why
        timings["spectral"] += time.perf_counter() - clock
        weight = options.spectral.anchor_weight(pair.tgt_mesh.is_point_cloud)
        screened: dict[tuple, tuple[Candidate, Screen]] = {}

        def screen_all(candidates):
            for c in candidates:
                if c.key in screened:
                    continue
                src, tgt = shapes.get("source", c.source), shapes.get("target", c.target)
                positions = self._seed_positions(c, src, tgt, shapes, timings)
                clock = time.perf_counter()
                screened[c.key] = (c, screen(src, tgt, positions, spectra, weight))
                timings["screen"] += time.perf_counter() - clock

        source0, target0 = frames[0][0], frames[1][0]
        # Both seeds in every frame of the target (the source's own frame only matters to the identity relative
        # to the target's), and the network's seed in the source's other frames when its estimate is unsure; with
        # test-time stages asked for (--adapt, --latent-steps, --refine), the network's seed alone: they refine
        # its deformation.
        test_time = options.adapt_steps or options.latent_steps or options.refine_steps
        seeds = ("network",) if test_time else SEEDS
        unsure = [e is not None and e.confidence < FRAME_SURE for e in pair.estimates]
        screen_all([Candidate(source0, t, seed) for t in frames[1] for seed in seeds]
                   + ([Candidate(s, target0, "network") for s in frames[0][1:]] if unsure[0] else []))
        candidates = [c for c, _ in screened.values()]
        priors, beliefs = [frame_prior(c) for c in candidates], [frame_belief(c) for c in candidates]
        scores = [screen_score(s, prior) for (_, s), prior in zip(screened.values(), priors)]
        chosen = shortlist(candidates, scores, unsure=any(unsure))
        tries = [self._candidate_try(candidates[chosen[0]], shapes, spectra, pair, options, timings)]
        first = {} if tries[0].route is None else tries[0].route.report.get("spectral", {})
        if settled(first.get("orientation_score"), bool(first.get("keeps_sense", {}).get("anchor_weights_tried")),
                   unsure=any(unsure), alike=any(candidates[i].target is candidates[chosen[0]].target
                                                 and candidates[i].source is candidates[chosen[0]].source
                                                 for i in chosen[1:])):
            chosen = chosen[:1]
        tries += [self._candidate_try(candidates[i], shapes, spectra, pair, options, timings) for i in chosen[1:]]
        residuals = [t.residual for t in tries]
        finite = [r for r in residuals if np.isfinite(r)]
        floor = min(finite) if finite else 1.0
        judged = [judge_score(None if t.route is None else t.route.report.get("spectral", {}).get("orientation_score"),
                              r / floor if np.isfinite(r) else np.inf, beliefs[i])
                  for t, r, i in zip(tries, residuals, chosen)]
        order = [int(i) for i in np.argsort(-np.asarray(judged), kind="stable")]
        tally = None
        if len(order) > 1 and judged[order[1]] >= judged[order[0]] - JUDGE_MARGIN:
            # a tie: the map more of the screened candidates reach wins
            target = shapes.get("target", frames[1][0]).decimation
            rows = representative_rows(tries[order[0]].src)
            maps = [np.asarray(target.vertex_map)[tries[i].route.correspondence[rows]] for i in order[:2]]
            if maps_apart(np.asarray(target.verts), *maps) > MAPS_APART:
                tally = [votes(m, [s for _, s in screened.values()], np.asarray(target.verts)) for m in maps]
                if tally[1] > tally[0]:
                    order[0], order[1] = order[1], order[0]
        kept = order[0]
        tries[kept] = self._second_pass(tries[kept], candidates[chosen[kept]], spectra, pair, options, timings)
        clock = time.perf_counter()  # the kept map, read at full resolution (the others were judged at the rows)
        best = tries[kept]
        best.route = complete_route(best.src, best.tgt, best.route, best.deformed, spectra, tgt_scale=pair.tgt_scale)
        timings["fit"] += time.perf_counter() - clock
        rival = order[1] if len(order) > 1 and judged[order[1]] >= judged[order[0]] - JUDGE_MARGIN else None
        rival = order[1] if tally is not None else rival
        warnings = []
        if rival is not None:
            warnings = self._rival_warnings(
                candidates[chosen[kept]], candidates[chosen[rival]], (judged[kept], judged[rival]),
                tuple(None if t.route is None else t.route.correspondence for t in (tries[kept], tries[rival])),
                pair.tgt_mesh.verts)
        report = [{**c.to_report(), "prior": round(priors[n], 6), "belief": round(beliefs[n], 4),
                   "screen": screened[c.key][1].to_report(), "screen_score": round(scores[n], 4)}
                  for n, c in enumerate(candidates)]
        for t, i, value in zip(tries, chosen, judged):
            fit = {} if t.route is None else t.route.report.get("fit", {})
            report[i].update({"routed": True, "arap_residual": t.residual, "judge_score": round(value, 4),
                              "orientation_score": None if t.route is None else
                              t.route.report.get("spectral", {}).get("orientation_score"),
                              "goal_residual": fit.get("goal_residual_after"), "map_gap": fit.get("map_gap_after")})
        report[chosen[kept]]["kept"] = True
        if tally is not None:  # the tie and how it was broken
            for i, count in zip(order[:2], tally if tally[0] >= tally[1] else tally[::-1]):
                report[chosen[i]]["votes"] = count
        return Tried(tries[kept], tries, [candidates[i] for i in chosen], report, warnings)

    @staticmethod
    def _second_pass(kept: Try, candidate: Candidate, spectra, pair: PairInputs, options: MatchOptions,
                     timings: dict) -> Try:
        """The kept identity seed's route once more, seeded and anchored by its own refitted deformation: the
        rigid placement is a poor anchor where the poses differ, the refit is a good one (the demo pair from the
        identity seed: 6.85 cm after one pass, 2.15 after two; the network's seed: 2.10)."""
        if candidate.seed != "identity" or kept.route is None or kept.route.transforms is None:
            return kept
        clock = time.perf_counter()
        route = refine_route(kept.src, kept.tgt, kept.route.deformed, kept.route.transforms, options.spectral,
                             tgt_scale=pair.tgt_scale, spectra=spectra, provisional=True,
                             surface_rounds=_surface_rounds(options))
        timings["spectral"] += route.seconds["spectral"]
        timings["fit"] += route.seconds["fit"]
        kept.stages["source->target"]["identity"]["second_pass_seconds"] = time.perf_counter() - clock
        kept.route = route
        return kept

    def _seed_positions(self, candidate: Candidate, src: PreparedShape, tgt: PreparedShape, shapes: FramedShapes,
                        timings: dict) -> np.ndarray:
        """(V_d, 3) the decimated source where the candidate's seed puts it, in the target's (network) frame."""
        if candidate.seed == "identity":
            return np.asarray(src.decimation.verts, dtype=np.float64) - src.center + tgt.center
        clock = time.perf_counter()
        transforms = shapes.prediction(candidate, src, tgt)
        p = src.prepared
        with torch.no_grad():
            moved = apply_embedded_deformation(p.verts, p.nodes, transforms.rot, transforms.trans, p.anchors)
        timings["network"] += time.perf_counter() - clock
        return moved.numpy().astype(np.float64) + tgt.center

    def _candidate_try(self, candidate: Candidate, shapes: FramedShapes, spectra, pair: PairInputs,
                       options: MatchOptions, timings: dict) -> Try:
        """One candidate through the whole route: its seed's deformation (the network's with the test-time
        stages, or the identity), ZoomOut, the refit."""
        src, tgt = shapes.get("source", candidate.source), shapes.get("target", candidate.target)
        src_rot, tgt_rot = candidate.source.rotation, candidate.target.rotation
        src_verts = pair.src_scale * pair.src_mesh.verts @ src_rot.T
        warnings = _frame_warnings(src_verts, f"source {pair.names[0]}", options.frame_mode("source"))
        warnings += _frame_warnings(pair.tgt_scale * pair.tgt_mesh.verts @ tgt_rot.T, f"target {pair.names[1]}",
                                    options.frame_mode("target"))
        warnings += [f"source {pair.names[0]}: {w}" for w in src.warnings]
        warnings += [f"target {pair.names[1]}: {w}" for w in tgt.warnings]
        if candidate.seed == "network":
            deformed, stages, transforms = self._deform(src, tgt, options, timings,
                                                        prediction=shapes.prediction(candidate, src, tgt))
        else:
            clock = time.perf_counter()
            deformed = np.asarray(src.verts, dtype=np.float64) - src.center + tgt.center
            count = src.prepared.nodes.shape[0]
            transforms = NodeTransforms(torch.eye(3).repeat(count, 1, 1), torch.zeros(count, 3))
            centred = float(alignment_chamfer(src.prepared.verts, tgt.prepared.verts, partial=options.one_sided))
            stages = {"identity": {"chamfer_before": centred, "chamfer_after": centred}}
            timings["deformation"] += time.perf_counter() - clock
        route = refine_route(src, tgt, deformed, transforms, options.spectral, tgt_scale=pair.tgt_scale,
                             spectra=spectra, provisional=True, surface_rounds=_surface_rounds(options))
        timings["spectral"] += route.seconds["spectral"]
        timings["fit"] += route.seconds["fit"]
        return Try(src_rot, tgt_rot, src_verts, src, tgt, deformed, {"source->target": stages},
                    {"source->target": pair.tgt_scale}, route, warnings, {})


def _orientation(moving: PreparedShape, fixed: PreparedShape, like: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The one-sided fit's orientation (`refine_node_transforms`'s `oriented`): the decimated source's faces
    and the decimated target's unit vertex normals (on the device and in the dtype of `like`); None for a
    point-cloud target (no normals to go by)."""
    faces = np.asarray(fixed.decimation.faces)
    if len(faces) == 0:
        return None
    normals = area_weighted_normals(np.asarray(fixed.decimation.verts, dtype=np.float64), faces)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    return (torch.as_tensor(np.asarray(moving.decimation.faces), dtype=torch.int64, device=like.device),
            torch.as_tensor(normals, dtype=like.dtype, device=like.device))


TURN_SCORE_K = 30  # the cheap refinement that scores each turn of a search (measured: see README "--turns")
TURN_SCORE_SAMPLES = 500
TURN_RIVAL_DEGREES = 135.0  # --turns: the chosen turn is compared with the best one at least this far from it
TURN_DOUBT = 0.05  # ... and doubted when it scores less than this above it


def _surface_rounds(options: MatchOptions) -> int:
    """The route's dense-step rounds: none onto a partial target (its hidden side has no surface to meet)."""
    return 0 if options.one_sided else options.surface_rounds


def _angle_between(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _turn_warnings(info: dict) -> list[str]:
    if info["margin"] is None or info["margin"] >= TURN_DOUBT:
        return []
    return [f"the turn of the target is uncertain: {info['chosen_deg']:g} degrees scored only {info['margin']:.2f} "
            f"above a turn {TURN_RIVAL_DEGREES:g} degrees or more away (front and back may be swapped)"]



def _judged(options: MatchOptions) -> bool:
    """Whether the route can judge candidates: a direct match refined spectrally, no turn search."""
    return options.template is None and options.spectral_k > 0 and options.turns == 1


def _frame_warnings(verts: np.ndarray, name: str, mode: str) -> list[str]:
    """The checks of an input's frame (`ud2e.mesh.checks.orientation_warnings`) for what the caller chose: both
    with --frame given; only the up axis where the estimator chose the turn ("estimate-turn"); none where it
    chose the whole frame ("estimate"): it decided up and facing, the judge the candidates, and the route's own
    doubts are the "may be wrong" warnings (the chest test flags arms held forward as a turned body: FAUST poses
    6 and 8, a third of the right maps of the stress sets)."""
    option = "--up-axis" if name.startswith("source") else "--target-up-axis"
    if mode == "estimate":
        return []
    return orientation_warnings(verts, name, option=option, facing=mode == "given")
