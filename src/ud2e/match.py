"""Dense correspondence between any two meshes with a trained UD2E-Net (what `ud2e match` runs).

Inputs of any resolution and connectivity are validated, brought to human size in metres when they are far
from it (one factor for the pair, the source's; undone for the outputs), decimated and centred for the
network (`inference.prepare_shape`); the predicted node transforms move the full-resolution source (section
4.1). Optional test-time stages, in this order: fine-tuning a copy of the network on the pair (`ud2e.adapt`),
target-latent optimization (the paper, section 4.4) and node-transform refinement (`ud2e.refine`). With a
template (FAUST scans, section 4.4) the template is deformed onto the source and onto the target, and the
correspondence is composed through it.

A result folder holds deformed.ply (the source, own vertex order, deformed onto the target, in the target's
frame and units), correspondence.txt (per source vertex, the nearest target vertex to its deformed position),
report.json and match.png. Folders are written beside their destination and moved into place complete.

Shapes: source (V, 3), target (W, 3), decimated (V_d, 3), template (T, 3), correspondence (V,).
"""

from __future__ import annotations

import importlib.resources
import json
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import trimesh
from jaxtyping import Float, Int
from scipy.spatial import cKDTree

from ud2e.adapt import adapt_network
from ud2e.checkpoint import load_checkpoint
from ud2e.config import RunConfig
from ud2e.deform.embedded import NodeTransforms, apply_embedded_deformation
from ud2e.inference import PreparedShape, deform_full_resolution, full_resolution_source_anchors, prepare_shape
from ud2e.mesh.decimate import Decimation
from ud2e.mesh.io import Mesh, load_mesh, save_mesh
from ud2e.mesh.normalize import Normalization
from ud2e.mesh.validate import validate_mesh
from ud2e.nn.model import UD2ENet
from ud2e.refine import alignment_chamfer, optimize_target_latent, refine_node_transforms

__all__ = [
    "MatchOptions", "MatchResult", "Matcher", "check_result_folder", "default_checkpoint", "human_scale",
    "write_match_result",
]

REPORT_FORMAT = "ud2e-match-v1"
TYPICAL_DIAGONAL = 1.9  # metres: bounding-box diagonal of a standing adult
DIAGONAL_RANGE = (0.8, 3.0)  # bounding-box diagonals taken as already in metres
RESULT_FILES = ("deformed.ply", "correspondence.txt", "report.json", "match.png")


def default_checkpoint() -> Path:
    """Path of the bundled checkpoint `ud2e/assets/ud2e_synth_cpu.pt` (it may not exist yet)."""
    return Path(str(importlib.resources.files("ud2e") / "assets" / "ud2e_synth_cpu.pt"))


@dataclass(frozen=True)
class MatchOptions:
    """What `Matcher.match` does beyond the network's prediction.

    Attributes:
        template: watertight mesh to match through (real scans), or None for a direct match.
        adapt_steps: Adam steps fine-tuning a copy of the network on the pair (`ud2e.adapt`; 0: off).
        adapt_lr: their learning rate.
        latent_steps: Adam steps on the target's global feature h_t (0: off).
        latent_lr: their learning rate.
        refine_steps: Adam steps on the node transforms (0: off).
        refine_lr: their learning rate.
        arap_weight: ARAP weight of the refinement; None takes the checkpoint's `LossWeights.arap`.
        partial: one-sided Chamfer from the target (scans with holes) in both stages.
        seed: seeds the randomized Graclus of every hierarchy.
        picture: render match.png.
    """

    template: Path | None = None
    adapt_steps: int = 0
    adapt_lr: float = 1e-3
    latent_steps: int = 0
    latent_lr: float = 1e-2
    refine_steps: int = 0
    refine_lr: float = 2e-3
    arap_weight: float | None = None
    partial: bool = False
    seed: int = 0
    picture: bool = True

    def __post_init__(self) -> None:
        if self.partial and self.adapt_steps > 0:
            raise ValueError("--adapt / adapt_steps fine-tunes on the symmetric training objective; it cannot be "
                             "combined with --partial / partial=True")


@dataclass(frozen=True)
class MatchResult:
    """One matched pair, in the inputs' own units.

    Attributes:
        source: the validated source mesh (V vertices, in file order).
        target: the validated target mesh or point cloud (W vertices).
        deformed: (V, 3) the source deformed onto the target, in the target's frame.
        correspondence: (V,) nearest target vertex of every deformed source vertex.
        report: what report.json holds.
    """

    source: Mesh
    target: Mesh
    deformed: np.ndarray
    correspondence: np.ndarray
    report: dict


def human_scale(verts: Float[np.ndarray, "V 3"]) -> float:
    """Factor bringing a mesh to human size: 1 when its bbox diagonal is in DIAGONAL_RANGE, else 1.9 m / diagonal."""
    diagonal = float(np.linalg.norm(verts.max(axis=0) - verts.min(axis=0)))
    if diagonal == 0.0:
        raise ValueError(f"mesh has zero size: all {len(verts)} vertices are at {verts[0].tolist()}")
    return 1.0 if DIAGONAL_RANGE[0] <= diagonal <= DIAGONAL_RANGE[1] else TYPICAL_DIAGONAL / diagonal


def _chamfer_np(x: np.ndarray, y: np.ndarray, *, one_sided: bool = False) -> float:
    """Chamfer distance (mean squared nearest distances, x->y plus y->x) in float64 with k-d trees."""
    total = float(np.mean(cKDTree(y).query(x)[0] ** 2))
    return total if one_sided else total + float(np.mean(cKDTree(x).query(y)[0] ** 2))


def _farthest_point_subsample(points: np.ndarray, count: int, seed: int) -> Decimation:
    """`count` farthest-point samples of a point cloud; every point maps to its nearest sample."""
    rng = np.random.default_rng(seed)
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = rng.integers(len(points))
    distance = np.full(len(points), np.inf)
    for i in range(1, count):
        distance = np.minimum(distance, ((points - points[chosen[i - 1]]) ** 2).sum(axis=1))
        chosen[i] = int(np.argmax(distance))
    samples = points[chosen]
    vertex_map = cKDTree(samples).query(points)[1].astype(np.int64)
    return Decimation(verts=samples, faces=np.zeros((0, 3), dtype=np.int64), vertex_map=vertex_map)


def _closest_points_on_mesh(
    points: np.ndarray, verts: np.ndarray, faces: np.ndarray, *, candidates: int = 16, chunk: int = 65536
) -> tuple[np.ndarray, np.ndarray]:
    """Closest surface point of every query: (face index (P,), barycentric coordinates (P, 3)).

    Candidate triangles are the `candidates` faces with the nearest centroids; the exact closest point on
    each is computed (trimesh.triangles.closest_point) and the nearest kept.
    """
    triangles = verts[faces]  # (F, 3, 3)
    k = min(candidates, len(faces))
    tree = cKDTree(triangles.mean(axis=1))
    face_index = np.empty(len(points), dtype=np.int64)
    bary = np.empty((len(points), 3))
    for start in range(0, len(points), chunk):
        query = points[start : start + chunk]
        _, cand = tree.query(query, k=k)
        cand = cand.reshape(len(query), k)
        repeated = np.repeat(query, k, axis=0)
        closest = trimesh.triangles.closest_point(triangles[cand.ravel()], repeated)
        distance = ((closest - repeated) ** 2).sum(axis=1).reshape(len(query), k)
        best = distance.argmin(axis=1)
        chosen = cand[np.arange(len(query)), best]
        on_surface = closest.reshape(len(query), k, 3)[np.arange(len(query)), best]
        face_index[start : start + chunk] = chosen
        bary[start : start + chunk] = trimesh.triangles.points_to_barycentric(triangles[chosen], on_surface)
    return face_index, bary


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
        self._templates: dict[tuple[str, int], tuple[Mesh, PreparedShape, float, list[str]]] = {}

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
        payload = load_checkpoint(path)
        config = payload["config"]
        try:
            model = UD2ENet(config.model)
            model.load_state_dict(payload["model"])
        except (RuntimeError, TypeError, ValueError, KeyError) as err:
            raise ValueError(f"checkpoint {path} does not fit its own config: {str(err).splitlines()[0]}") from None
        return cls(model, config, path, device=device, progress=progress)

    # ------------------------------------------------------------------------------------------ stages

    def _load(self, path: Path, role: str, *, allow_point_cloud: bool) -> tuple[Mesh, list[str]]:
        mesh = load_mesh(path)
        mesh, report = validate_mesh(mesh.verts, mesh.faces, name=f"{role} {path}")
        if mesh.is_point_cloud and not allow_point_cloud:
            raise ValueError(f"{role} {path} is a point cloud (no faces); the {role} must be a triangle mesh")
        return mesh, list(report.warnings)

    def _prepare(self, mesh: Mesh, scale: float, seed: int, role: str) -> PreparedShape:
        verts = mesh.verts * scale
        geometry = self.config.geometry
        generator = torch.Generator().manual_seed(seed)
        decimation = None
        if mesh.is_point_cloud and len(verts) > geometry.decimate_to:
            decimation = _farthest_point_subsample(verts, geometry.decimate_to, seed)
        try:
            return prepare_shape(
                verts, mesh.faces, geometry, network_prepare=UD2ENet.prepare, generator=generator,
                decimation=decimation,
            )
        except (ValueError, RuntimeError, IndexError) as err:
            kind = "point cloud (kNN graph)" if mesh.is_point_cloud else "mesh"
            raise ValueError(f"cannot prepare the {role} {kind} for the network: {str(err).splitlines()[0]}") from None

    def _deform(
        self, moving: PreparedShape, fixed: PreparedShape, options: MatchOptions, timings: dict[str, float]
    ) -> tuple[np.ndarray, dict]:
        """Full-resolution `moving` deformed onto `fixed` (working units, fixed's frame), and per-stage Chamfers."""
        clock = time.perf_counter()
        src, tgt = moving.prepared.to(self.device), fixed.prepared.to(self.device)
        with torch.no_grad():
            output = self.model(src.inputs, tgt.inputs, both_directions=False)
            transforms = output.transforms_st
            centred = float(alignment_chamfer(src.verts, tgt.verts, partial=options.partial))
            predicted = self._chamfer(src, tgt, transforms, options.partial)
        stages = {"network": {"chamfer_before": centred, "chamfer_after": predicted}}
        timings["network"] += time.perf_counter() - clock

        clock = time.perf_counter()
        model = self.model
        if options.adapt_steps > 0:
            adapted = adapt_network(self.model, src, tgt, self.config.losses, steps=options.adapt_steps,
                                    lr=options.adapt_lr, progress=self.progress)
            model = adapted.model
            with torch.no_grad():
                transforms = model(src.inputs, tgt.inputs, both_directions=False).transforms_st
            after = self._chamfer(src, tgt, transforms, False)
            stages["adapt"] = {"chamfer_before": predicted, "chamfer_after": after,
                               "steps": options.adapt_steps, "lr": options.adapt_lr}
        timings["adapt"] += time.perf_counter() - clock

        clock = time.perf_counter()
        if options.latent_steps > 0:
            latent = optimize_target_latent(
                model, src.inputs, tgt.inputs, src.verts, src.nodes, src.anchors, tgt.verts,
                steps=options.latent_steps, lr=options.latent_lr, partial=options.partial,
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
                steps=options.refine_steps, lr=options.refine_lr, arap_weight=weight, partial=options.partial,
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
        return deformed.numpy().astype(np.float64), stages

    @staticmethod
    def _chamfer(src, tgt, transforms: NodeTransforms, partial: bool) -> float:
        deformed = apply_embedded_deformation(src.verts, src.nodes, transforms.rot, transforms.trans, src.anchors)
        return float(alignment_chamfer(deformed, tgt.verts, partial=partial))

    def _template(
        self, path: Path, seed: int, timings: dict[str, float]
    ) -> tuple[Mesh, PreparedShape, float, list[str]]:
        key = (str(path.resolve()), seed)
        if key not in self._templates:
            clock = time.perf_counter()
            mesh, warnings = self._load(path, "template", allow_point_cloud=False)
            if not trimesh.Trimesh(mesh.verts, mesh.faces, process=False).is_watertight:
                warnings.append(f"template {path}: not watertight (the paper uses a watertight template)")
            timings["load"] += time.perf_counter() - clock
            clock = time.perf_counter()
            scale = human_scale(mesh.verts)
            self._templates[key] = (mesh, self._prepare(mesh, scale, seed + 2, "template"), scale, warnings)
            timings["prepare"] += time.perf_counter() - clock
        return self._templates[key]

    # ------------------------------------------------------------------------------------------ public

    def match(
        self, source: str | os.PathLike[str], target: str | os.PathLike[str], options: MatchOptions | None = None
    ) -> MatchResult:
        """Match one pair; nothing is written.

        Args:
            source: mesh file of the source (must have faces).
            target: mesh or point-cloud file of the target.
            options: stages and their settings.

        Returns:
            MatchResult in the inputs' units, with the report (timings except writing).

        Raises:
            ValueError: unreadable or invalid inputs (empty, non-finite, a point-cloud source or template).
        """
        options = MatchOptions() if options is None else options
        source, target = Path(source), Path(target)
        timings = dict.fromkeys(("load", "prepare", "network", "adapt", "latent", "refine", "deformation"), 0.0)
        clock = time.perf_counter()
        src_mesh, warnings = self._load(source, "source", allow_point_cloud=False)
        tgt_mesh, tgt_warnings = self._load(target, "target", allow_point_cloud=True)
        warnings += tgt_warnings
        timings["load"] += time.perf_counter() - clock

        clock = time.perf_counter()
        scale = human_scale(src_mesh.verts)
        src = self._prepare(src_mesh, scale, options.seed, "source")
        tgt = self._prepare(tgt_mesh, scale, options.seed + 1, "target")
        timings["prepare"] += time.perf_counter() - clock

        report: dict = {"format": REPORT_FORMAT, "source": str(source), "target": str(target)}
        if options.template is None:
            deformed, stages = self._deform(src, tgt, options, timings)
            stages = {"source->target": stages}
        else:
            tpl_mesh, tpl, tpl_scale, tpl_warnings = self._template(Path(options.template), options.seed, timings)
            warnings += tpl_warnings
            on_source, to_source = self._deform(tpl, src, options, timings)
            on_target, to_target = self._deform(tpl, tgt, options, timings)
            clock = time.perf_counter()
            face, bary = _closest_points_on_mesh(src.verts, on_source, tpl_mesh.faces)
            deformed = np.einsum("pk,pkd->pd", bary, on_target[tpl_mesh.faces[face]])
            timings["deformation"] += time.perf_counter() - clock
            stages = {"template->source": to_source, "template->target": to_target}
            report["template"] = {"path": str(options.template), "vertices": len(tpl_mesh.verts),
                                  "decimated": len(tpl.decimation.verts), "unit_scale": tpl_scale}
        deformed = deformed / scale
        correspondence = cKDTree(tgt_mesh.verts).query(deformed)[1].astype(np.int64)
        centred = src_mesh.verts - (src.center - tgt.center) / scale

        for stage in stages.values():  # back to input units: Chamfer is a squared distance, ARAP a distance
            for values in stage.values():
                for name in values:
                    if name.startswith(("chamfer", "arap_before", "arap_after")):
                        values[name] /= scale ** (2 if name.startswith("chamfer") else 1)
        chamfer = {"before": _chamfer_np(centred, tgt_mesh.verts), "after": _chamfer_np(deformed, tgt_mesh.verts),
                   "units": "input units squared", "before_is": "source centred on the target's centre"}
        if options.partial:
            chamfer["one_sided_before"] = _chamfer_np(tgt_mesh.verts, centred, one_sided=True)
            chamfer["one_sided_after"] = _chamfer_np(tgt_mesh.verts, deformed, one_sided=True)
        report.update({
            "checkpoint": {"path": None if self.checkpoint is None else str(self.checkpoint),
                           "config_name": self.config.name},
            "vertices": {"source": len(src_mesh.verts), "source_decimated": len(src.decimation.verts),
                         "target": len(tgt_mesh.verts), "target_decimated": len(tgt.decimation.verts),
                         "source_nodes": int(src.prepared.nodes.shape[0])},
            "target_is_point_cloud": tgt_mesh.is_point_cloud,
            "units": {"unit_scale": scale, "rescaled": scale != 1.0,
                      "source_bbox_diagonal": float(np.linalg.norm(np.ptp(src_mesh.verts, axis=0))),
                      "note": "the pair was scaled by unit_scale for the network (model trained in metres); "
                              "outputs and Chamfer distances are in the input units"},
            "chamfer": chamfer,
            "stages": stages,
            "stage_chamfer": "on the decimated meshes, input units squared; "
                             + ("one-sided, target -> deformed (--partial)" if options.partial else "symmetric"),
            "options": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(options).items()},
            "timings_s": timings,
            "warnings": warnings,
        })
        return MatchResult(src_mesh, tgt_mesh, deformed, correspondence, report)


def _is_match_result(folder: Path) -> bool:
    return folder.is_dir() and ((folder / "report.json").is_file() or not any(folder.iterdir()))


def check_result_folder(folder: Path) -> None:
    """Refuse to overwrite anything but an earlier match result (or an empty folder)."""
    if folder.exists() and not _is_match_result(folder):
        raise ValueError(f"output {folder} exists and is not a ud2e match result (no report.json); choose another")


def write_match_result(result: MatchResult, out_dir: str | os.PathLike[str], *, picture: bool = True) -> Path:
    """Write a result folder atomically: into a temporary sibling, then moved into place once complete.

    An existing result folder at `out_dir` is replaced only after the new one is complete; on failure it is
    left as it was and the temporary folder is removed.

    Returns:
        `out_dir`.
    """
    from ud2e.viz.match_picture import render_match_picture
    from ud2e.viz.render import position_colors

    out_dir = Path(out_dir)
    check_result_folder(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=out_dir.parent))
    try:
        clock = time.perf_counter()
        save_mesh(tmp / "deformed.ply", result.deformed, result.source.faces, position_colors(result.source.verts))
        np.savetxt(tmp / "correspondence.txt", result.correspondence, fmt="%d")
        write_s = time.perf_counter() - clock
        picture_s = 0.0
        if picture:
            clock = time.perf_counter()
            render_match_picture(
                tmp / "match.png", result.source, result.target, result.deformed,
                title=f"{Path(result.report['source']).name} -> {Path(result.report['target']).name}",
            )
            picture_s = time.perf_counter() - clock
        report = dict(result.report, timings_s={**result.report["timings_s"], "write": write_s, "picture": picture_s})
        (tmp / "report.json").write_text(json.dumps(report, indent=2) + "\n")
        _replace_folder(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def _replace_folder(new: Path, final: Path) -> None:
    if not final.exists():
        os.replace(new, final)
        return
    check_result_folder(final)
    old = Path(tempfile.mkdtemp(prefix=".old-", dir=final.parent))
    os.replace(final, old / final.name)
    try:
        os.replace(new, final)
    except OSError:
        os.replace(old / final.name, final)  # put the earlier result back
        raise
    finally:
        shutil.rmtree(old, ignore_errors=True)
