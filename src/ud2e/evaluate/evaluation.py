"""Evaluate a trained model on a dataset with ground truth: the paper's four errors and the geodesic error.

Correspondence (section 4.3): for each selected pair (source i, target j) the full-resolution source is
deformed onto the target; C_De is the mean distance of the deformed ground-truth points to their targets,
C_Pr the same after projecting each onto its nearest target vertex (the predicted map). Reconstruction (as in
Table 1): a FIXED template, shape `template_index`, is deformed onto every other shape; R_Gt is the mean
ground-truth point distance, R_Ch the Chamfer distance. All four in cm (shapes in metres times the dataset's
`scale_to_metres`). The shape-matching literature's error: the geodesic distance on the target between the
predicted and the ground-truth vertex, divided by sqrt(target area), x100; its PCK curve runs over
thresholds 0..0.1 x sqrt(area). Every number is reported next to the identity baseline: the undeformed
source, centred on the target as the network's input is, so that a table shows what the network adds. With
`adapt_steps` the model fine-tuned on each pair (`ud2e.core.adapt`, as `ud2e match --adapt`) is a third method,
"adapted"; its time is counted in the "network" seconds.

Shapes: pairs are lists of (i, j) dataset indices; per-pair errors are floats; PCK curves (T,).
"""

from __future__ import annotations

import dataclasses

import json
import time
from collections import Counter, OrderedDict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
import torch

from ud2e.config import GeometryConfig, RunConfig
from ud2e.core.adapt import adapt_network
from ud2e.core.inference import PreparedShape, full_resolution_source_anchors, predict_pair, prepare_shape
from ud2e.core.metrics import chamfer_error, deformation_error, nearest_target_vertex, projection_error
from ud2e.data.pairs import faust_pairs, sample_pairs
from ud2e.data.shape import correspondence_pairs
from ud2e.deform.assignment import Anchors
from ud2e.mesh.geodesic import METHOD_NOTES, GeodesicSolver, mesh_area
from ud2e.nn.model import UD2ENet

PairSelection = Literal["intra", "inter", "all"]
GeodesicChoice = Literal["auto", "heat", "dijkstra", "none"]
FORMAT = "ud2e-metrics-v1"
CM = 100.0
PCK_MAX = 0.1  # PCK thresholds run over 0..PCK_MAX x sqrt(target area)
CORRESPONDENCE_KEYS = ("C_De", "C_Pr", "geo")
RECONSTRUCTION_KEYS = ("R_Gt", "R_Ch")


@dataclass(frozen=True)
class EvaluationOptions:
    """What to evaluate.

    Attributes:
        pairs: "intra" (same subject), "inter" (different subjects) or "all" ordered pairs.
        max_pairs: evaluate a seeded subset of this many pairs (None: every pair of the kind); it also bounds
            the reconstructions when `max_targets` is None, so that it bounds all the work.
        seed: seeds the pair subset, the reconstruction subset and the randomized Graclus of each shape.
        template_index: dataset index of the fixed reconstruction template.
        max_targets: deform the template onto a seeded subset of this many shapes (None: every other shape).
        geodesic: "auto" (heat method when potpourri3d imports, else Dijkstra), "heat", "dijkstra" or "none".
        pck_points: number of PCK thresholds in 0..0.1.
        adapt_steps: also evaluate the model fine-tuned on each pair for this many steps (`ud2e.core.adapt`, what
            `ud2e match --adapt` does), as the method "adapted" (0: not evaluated).
        adapt_lr: the learning rate of that fine-tuning.
        spectral_k: also evaluate `ud2e match`'s default route with K eigenfunctions (`Matcher.match`: its
            candidates and judge, anchored ZoomOut, the deformation refitted to the map) as the method
            "default_route" (0: not evaluated); its geodesic error is that of its own map, not of the
            deformation's nearest vertices.
        frame: "estimate" (the default, as `ud2e match`): each shape is first turned into the network's frame by
            the bundled frame estimator (`ud2e.core.frame_estimator`), and the default route estimates frames
            as `ud2e match` does; "given": the shapes are taken in the dataset's frame (the published
            protocols' aligned shapes) and the default route runs with `--frame given` (errors do not depend
            on the frame either way).
    """

    pairs: str = "all"
    max_pairs: int | None = None
    seed: int = 0
    template_index: int = 0
    max_targets: int | None = None
    geodesic: str = "auto"
    pck_points: int = 101
    adapt_steps: int = 0
    adapt_lr: float = 1e-3
    spectral_k: int = 0
    frame: str = "estimate"

    def validate(self) -> None:
        """Raise ValueError naming the first bad option."""
        if self.pairs not in get_args(PairSelection):
            raise ValueError(f"pairs must be one of {get_args(PairSelection)}, got {self.pairs!r}")
        if self.geodesic not in get_args(GeodesicChoice):
            raise ValueError(f"geodesic must be one of {get_args(GeodesicChoice)}, got {self.geodesic!r}")
        for name in ("max_pairs", "max_targets"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if self.pck_points < 2:
            raise ValueError(f"pck_points must be >= 2, got {self.pck_points}")
        if self.spectral_k < 0 or 0 < self.spectral_k < 4:
            raise ValueError(f"spectral_k must be 0 (off) or >= 4, got {self.spectral_k}")
        if self.frame not in ("given", "estimate"):
            raise ValueError(f"frame must be given or estimate, got {self.frame!r}")
        if self.adapt_steps < 0 or not self.adapt_lr > 0:
            raise ValueError(f"adapt_steps must be >= 0 and adapt_lr > 0, got {self.adapt_steps}, {self.adapt_lr}")


def check_ground_truth(dataset: Any) -> None:
    """Raise ValueError unless `dataset` has at least 2 shapes and ground-truth correspondences."""
    name = getattr(dataset, "name", type(dataset).__name__)
    if len(dataset) < 2:
        raise ValueError(f"dataset {name} has {len(dataset)} shapes; evaluation needs at least 2")
    first = dataset[0]
    if first.gt_index is None:
        raise ValueError(
            f"dataset {name} has no ground truth (shape {first.name} has gt_index None); evaluate a dataset "
            "with correspondences (synth, faust, faust_r, dfaust, coma)"
        )


def count_pairs(subjects: list | None, n: int, kind: str) -> int:
    """Number of ordered pairs of a kind over n shapes with the given subjects."""
    total = n * (n - 1)
    if kind == "all":
        return total
    intra = sum(c * (c - 1) for c in Counter(subjects).values())
    return intra if kind == "intra" else total - intra


def select_pairs(dataset: Any, kind: str, max_pairs: int | None, seed: int) -> list[tuple[int, int]]:
    """The evaluated (source, target) pairs: every pair of the kind, or a seeded subset of `max_pairs`.

    Args:
        dataset: a dataset (`len`, and `subject(i)` for "intra" and "inter").
        kind: "intra", "inter" or "all".
        max_pairs: None for all pairs; more than exist also gives all of them.
        seed: seeds the subset.

    Returns:
        Sorted list of (i, j), i != j.
    """
    if kind not in get_args(PairSelection):
        raise ValueError(f"pairs must be one of {get_args(PairSelection)}, got {kind!r}")
    n, name = len(dataset), getattr(dataset, "name", "dataset")
    subjects = None
    if kind != "all":
        if not hasattr(dataset, "subject"):
            raise ValueError(f"dataset {name} has no subjects, so it has no {kind} pairs; use --pairs all")
        subjects = [dataset.subject(i) for i in range(n)]
        if any(s is None for s in subjects):
            raise ValueError(f"dataset {name}: some shapes have no known subject; use --pairs all")
    count = count_pairs(subjects, n, kind)
    if count == 0:
        raise ValueError(f"dataset {name} of {n} shapes has no {kind} pairs (every shape its own subject?)")
    if max_pairs is None or max_pairs >= count:
        return faust_pairs(dataset, kind)
    return sample_pairs(n, max_pairs, seed, subjects=subjects, kind=kind)


class _ShapeCache:
    """Prepared shapes by dataset index (least recently used dropped): each is decimated and prepared once."""

    def __init__(self, dataset: Any, geometry: GeometryConfig, seed: int, capacity: int = 128, *,
                 frame: str = "given"):
        self.dataset, self.geometry, self.seed, self.capacity = dataset, geometry, seed, capacity
        self.scale = float(getattr(dataset, "scale_to_metres", 1.0) or 1.0)
        self._items: OrderedDict[int, dict] = OrderedDict()
        self._estimator = None
        if frame == "estimate":
            from ud2e.core.frame_estimator import bundled_frame_estimator

            self._estimator = bundled_frame_estimator()

    def get(self, i: int) -> dict:
        if i in self._items:
            self._items.move_to_end(i)
            return self._items[i]
        shape = self.dataset[i]
        verts, dec = shape.verts * self.scale, shape.decimated
        if dec is not None and self.scale != 1.0:
            dec = type(dec)(verts=np.asarray(dec.verts) * self.scale, faces=dec.faces, vertex_map=dec.vertex_map)
        raw, rotation = np.asarray(verts, dtype=np.float64), np.eye(3)
        if self._estimator is not None:  # errors are distances: the same in any frame
            rotation = self._estimator.estimate(np.asarray(verts, dtype=np.float64), np.asarray(shape.faces)).rotation
            verts = (np.asarray(verts, dtype=np.float64) @ rotation.T).astype(np.asarray(verts).dtype)
            if dec is not None:
                dec = dec._replace(verts=np.asarray(dec.verts) @ rotation.T)
        # the randomized Graclus of shape i depends on (seed, i) only, not on the order shapes are visited in
        gen = torch.Generator().manual_seed(int(self.seed) * 1_000_003 + int(i))
        prepared = prepare_shape(verts, shape.faces, self.geometry,
                                 network_prepare=UD2ENet.prepare, generator=gen, decimation=dec)
        item = {"shape": shape, "prepared": prepared, "anchors": None, "solver": None, "metres": raw,
                "rotation": rotation}
        self._items[i] = item
        if len(self._items) > self.capacity:
            self._items.popitem(last=False)
        return item


@torch.no_grad()
def source_anchors(src: PreparedShape, geometry: GeometryConfig) -> Anchors:
    """Control nodes of every full-resolution source vertex, by the run's assignment ("trace" or "knn")."""
    if src.geometry != geometry:
        src = dataclasses.replace(src, geometry=geometry)
    return full_resolution_source_anchors(src)


def _pair(cache: _ShapeCache, i: int, j: int,
          geometry: GeometryConfig) -> tuple[dict, dict, np.ndarray, np.ndarray]:
    """Shapes i and j from the cache, their ground-truth rows, and i's full-resolution anchors (made once)."""
    a, b = cache.get(i), cache.get(j)
    gs, gt = correspondence_pairs(a["shape"], b["shape"])
    if a["anchors"] is None:
        a["anchors"] = source_anchors(a["prepared"], geometry)
    return a, b, gs, gt


def identity_deformed(src: PreparedShape, tgt: PreparedShape) -> np.ndarray:
    """The identity baseline: the source unchanged, centred where the network centres it (target's frame)."""
    return src.verts - src.center + tgt.center


def pck_curve(errors: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Fraction of errors <= each threshold (non-finite errors never count as correct)."""
    errors = np.sort(np.where(np.isfinite(errors), errors, np.inf))
    return np.searchsorted(errors, thresholds, side="right") / max(len(errors), 1)


def _entry(item: dict, deformed: dict[str, np.ndarray], gs: np.ndarray, gt: np.ndarray) -> dict[str, dict]:
    tgt = item["prepared"]
    return {
        who: {
            "C_De": CM * deformation_error(d, tgt.verts, gs, gt),
            "C_Pr": CM * projection_error(d, tgt.verts, gs, gt),
        }
        for who, d in deformed.items()
    }


def _geodesic(item: dict, deformed: dict[str, np.ndarray], gs: np.ndarray, gt: np.ndarray, method: str,
              maps: dict[str, np.ndarray] | None = None):
    """Per method: normalized geodesic errors (R,) of its map (`maps`) or of the nearest-vertex map of its
    deformed source; None for a point cloud."""
    tgt = item["prepared"]
    if len(tgt.faces) == 0:
        return None, None
    if item["solver"] is None:
        item["solver"] = (GeodesicSolver(tgt.verts, tgt.faces, method), np.sqrt(mesh_area(tgt.verts, tgt.faces)))
    solver, root_area = item["solver"]
    maps = maps or {}
    rows = np.stack([maps[who][gs] if who in maps else nearest_target_vertex(d[gs], tgt.verts)
                     for who, d in deformed.items()])
    errors = solver.pair_distances(gt, rows) / root_area
    return dict(zip(deformed, errors)), solver.method


def methods_of(adapt_steps: int, spectral_k: int = 0) -> tuple[str, ...]:
    """The evaluated methods: identity, model, with adaptation steps adapted, with spectral_k default_route."""
    return ("identity", "model") + (("adapted",) if adapt_steps else ()) + (("default_route",) if spectral_k else ())


def _predict(model: UD2ENet, config: RunConfig, a: dict, b: dict,
             options: EvaluationOptions) -> tuple[dict, dict]:
    """Full-resolution deformed source of every method for one (source, target) cache entry pair, and the maps
    of the methods that have their own (not the nearest vertex of their deformed source). The default route is
    `ud2e match`'s (`Matcher.match`: frames x seeds, the judge) on the shapes as the dataset gives them (metres),
    in `options.frame`."""
    model_deformed, _ = predict_pair(model, a["prepared"], b["prepared"], a["anchors"], self_reference=True)
    deformed = {"identity": identity_deformed(a["prepared"], b["prepared"]), "model": model_deformed}
    maps = {}
    if options.adapt_steps:
        device = next(model.parameters()).device
        src, tgt = a["prepared"].prepared.to(device), b["prepared"].prepared.to(device)
        adapted = adapt_network(model, src, tgt, config.losses, steps=options.adapt_steps, lr=options.adapt_lr)
        deformed["adapted"] = predict_pair(adapted.model, a["prepared"], b["prepared"], a["anchors"])[0]  # fitted
        # to this pair, the copy's prediction of the source onto itself means nothing: no self-reference
    if options.spectral_k:
        from ud2e.match.matcher import Matcher
        from ud2e.match.options import MatchOptions

        matcher = Matcher(model, config, device=next(model.parameters()).device)
        result = matcher.match((a["metres"], a["shape"].faces), (b["metres"], b["shape"].faces),
                               MatchOptions(picture=False, units="m", frame=options.frame,
                                            spectral_k=options.spectral_k))
        # in the frame the other methods' errors are read in (the same distances)
        deformed["default_route"] = result.deformed @ b["rotation"].T
        maps["default_route"] = result.correspondence
    return deformed, maps


def _finite_mean(values: list[float | None]) -> float | None:
    kept = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(kept)) if kept else None


def evaluate_model(
    model: UD2ENet, config: RunConfig, dataset: Any, options: EvaluationOptions = EvaluationOptions(), *,
    progress: bool = True,
) -> dict[str, Any]:
    """Every error of the module docstring, per pair and averaged, for the model and the identity baseline.

    Args:
        model: the network (any device; shapes are prepared on the CPU).
        config: the run's configuration (its geometry decides decimation and assignment).
        dataset: shapes with ground truth (`gt_index`), optionally `subject(i)` and `scale_to_metres`.
        options: pair selection, template, geodesic method.
        progress: show a tqdm bar over pairs and reconstructions.

    Returns:
        The report: "options", "dataset", "units", "geodesic_method", "means" {"model", "identity"},
        "correspondence" and "reconstruction" (per pair), "pck", "seconds".
    """
    options.validate()
    check_ground_truth(dataset)
    n = len(dataset)
    if not 0 <= options.template_index < n:
        raise ValueError(f"template_index must be in 0..{n - 1} for {dataset.name}, got {options.template_index}")
    pairs = select_pairs(dataset, options.pairs, options.max_pairs, options.seed)
    others = [j for j in range(n) if j != options.template_index]
    max_targets = options.max_targets if options.max_targets is not None else options.max_pairs
    if max_targets is not None and max_targets < len(others):
        rng = np.random.default_rng([options.seed, 104729])
        others = sorted(int(j) for j in rng.choice(others, size=max_targets, replace=False))
    cache = _ShapeCache(dataset, config.geometry, options.seed, frame=options.frame)
    thresholds = np.linspace(0.0, PCK_MAX, options.pck_points)
    methods = methods_of(options.adapt_steps, options.spectral_k)
    pck_sums = {who: np.zeros_like(thresholds) for who in methods}
    geodesic_method = None
    correspondence, reconstruction = [], []
    t_start = time.perf_counter()
    times = {"network": 0.0, "geodesic": 0.0, "other": 0.0}

    from tqdm import tqdm

    bar = tqdm(total=len(pairs) + len(others), desc="evaluate", unit="pair", disable=not progress,
               dynamic_ncols=True)
    for i, j in pairs:
        t0 = time.perf_counter()
        a, b, gs, gt = _pair(cache, i, j, config.geometry)
        t1 = time.perf_counter()
        deformed, maps = _predict(model, config, a, b, options)
        t2 = time.perf_counter()
        entry = _entry(b, deformed, gs, gt)
        t3 = time.perf_counter()
        if options.geodesic != "none":
            errors, geodesic_method = _geodesic(b, deformed, gs, gt, options.geodesic, maps)
            for who in deformed:
                mean = None if errors is None else _finite_mean(list(errors[who]))
                entry[who]["geo"] = None if mean is None else CM * mean
                if errors is not None:
                    pck_sums[who] += pck_curve(errors[who], thresholds)
        t4 = time.perf_counter()
        times["network"] += t2 - t1
        times["geodesic"] += t4 - t3
        times["other"] += (t1 - t0) + (t3 - t2)
        correspondence.append({"source": i, "target": j, "source_name": a["shape"].name,
                               "target_name": b["shape"].name, **entry, "seconds": t4 - t0})
        bar.update(1)
    template = options.template_index
    t_pairs = time.perf_counter() - t_start
    for j in others:
        t0 = time.perf_counter()
        a, b, gs, gt = _pair(cache, template, j, config.geometry)
        t1 = time.perf_counter()
        deformed, _ = _predict(model, config, a, b, options)
        t2 = time.perf_counter()
        tgt = b["prepared"].verts
        entry = {who: {"R_Gt": CM * deformation_error(d, tgt, gs, gt), "R_Ch": CM * chamfer_error(d, tgt)}
                 for who, d in deformed.items()}
        times["network"] += t2 - t1
        times["other"] += (t1 - t0) + (time.perf_counter() - t2)
        reconstruction.append({"template": template, "target": j, "target_name": b["shape"].name, **entry,
                               "seconds": time.perf_counter() - t0})
        bar.update(1)
    bar.close()

    means = {}
    for who in methods:
        row = {key: _finite_mean([p[who].get(key) for p in correspondence]) for key in CORRESPONDENCE_KEYS}
        row.update({key: _finite_mean([r[who][key] for r in reconstruction]) for key in RECONSTRUCTION_KEYS})
        means[who] = {key: row[key] for key in (*RECONSTRUCTION_KEYS, *CORRESPONDENCE_KEYS)}
    have_pck = options.geodesic != "none" and geodesic_method is not None
    return {
        "format": FORMAT,
        "options": asdict(options),
        "dataset": {"name": dataset.name, "shapes": n, "scale_to_metres": cache.scale,
                    "template_name": cache.get(template)["shape"].name},
        "units": {"R_Gt": "cm", "R_Ch": "cm", "C_De": "cm", "C_Pr": "cm",
                  "geo": "mean geodesic error of the nearest-vertex map / sqrt(target area) x 100"},
        "geodesic_method": geodesic_method if have_pck else None,
        "geodesic_note": METHOD_NOTES.get(geodesic_method) if have_pck else None,
        "means": means,
        "pck": {
            "threshold_unit": "geodesic error / sqrt(target area)",
            "thresholds": thresholds.tolist(),
            **({who: (s / len(pairs)).tolist() for who, s in pck_sums.items()} if have_pck else {}),
        },
        "counts": {"pairs": len(pairs), "reconstructions": len(reconstruction)},
        "seconds": {"total": time.perf_counter() - t_start, **times,
                    "correspondence": t_pairs, "reconstruction": time.perf_counter() - t_start - t_pairs,
                    "per_pair": float(np.mean([p["seconds"] for p in correspondence])),
                    "per_reconstruction": float(np.mean([r["seconds"] for r in reconstruction]))
                    if reconstruction else 0.0,
                    "note": "per pair and per reconstruction include preparing shapes met for the first time"},
        "correspondence": correspondence,
        "reconstruction": reconstruction,
    }


def evaluate_checkpoint(
    checkpoint: str, dataset: Any, options: EvaluationOptions = EvaluationOptions(), *,
    device: torch.device | None = None, progress: bool = True,
) -> dict[str, Any]:
    """Load a checkpoint written by `ud2e train` and evaluate it (see `evaluate_model`).

    Args:
        checkpoint: path of a `checkpoint.pt`.
        dataset: shapes with ground truth.
        options: what to evaluate.
        device: where the network runs (default CPU).
        progress: show a progress bar.

    Returns:
        The report of `evaluate_model` plus "checkpoint" {"path", "step", "config"}.
    """
    from ud2e.config import config_to_dict
    from ud2e.core.checkpoint import load_checkpoint, model_from_payload

    options.validate()
    check_ground_truth(dataset)
    payload = load_checkpoint(checkpoint)
    config: RunConfig = payload["config"]
    model = model_from_payload(payload, checkpoint).to(device or torch.device("cpu"))
    report = evaluate_model(model, config, dataset, options, progress=progress)
    return {**report, "checkpoint": {"path": str(checkpoint), "step": int(payload["step"]),
                                     "config": config_to_dict(config)}}


def _cell(value: float | None, digits: int = 2) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def metrics_markdown(report: dict[str, Any]) -> str:
    """The report as Markdown: a summary table (a row per method) and one row per pair."""
    ds, opts, counts = report["dataset"], report["options"], report["counts"]
    ckpt = report.get("checkpoint", {})
    lines = [
        f"# Evaluation of {ckpt.get('path', 'a model')} (step {ckpt.get('step', '?')}) on {ds['name']}",
        "",
        f"{counts['pairs']} {opts['pairs']} pairs (seed {opts['seed']}); reconstruction: template "
        f"{ds['template_name']} onto {counts['reconstructions']} shapes. R_Gt, R_Ch, C_De, C_Pr in cm "
        f"(scale to metres {ds['scale_to_metres']:g}); geo = mean geodesic error / sqrt(area) x 100 "
        f"({report['geodesic_method'] or 'not computed'}).",
        "",
        "| | R_Gt | R_Ch | C_De | C_Pr | geo |",
        "|---|---|---|---|---|---|",
    ]
    methods = tuple(report["means"])  # identity, model[, adapted]
    for who in methods:
        m = report["means"][who]
        lines.append(f"| {who} | " + " | ".join(_cell(m[k]) for k in ("R_Gt", "R_Ch", "C_De", "C_Pr", "geo")) + " |")
    if "model" in report["pck"]:
        thr = np.asarray(report["pck"]["thresholds"])
        picks = [k for k in (0.025, 0.05, 0.1) if np.isclose(thr, k).any()]
        if picks:
            lines += ["", "| PCK at geodesic error / sqrt(area) <= | " + " | ".join(f"{k:g}" for k in picks) + " |",
                      "|---|" + "---|" * len(picks)]
            for who in methods:
                curve = np.asarray(report["pck"][who])
                lines.append(f"| {who} | " + " | ".join(f"{curve[np.isclose(thr, k)][0]:.3f}" for k in picks) + " |")
    order = [who for who in methods if who != "identity"] + ["identity"]
    header = [k if who == "model" else f"{who} {k}" for who in order for k in CORRESPONDENCE_KEYS]
    lines += ["", "| source | target | " + " | ".join(header) + " |", "|---|---|" + "---|" * len(header)]
    for p in report["correspondence"]:
        cells = [_cell(p[who].get(k)) for who in order for k in CORRESPONDENCE_KEYS]
        lines.append(f"| {p['source_name']} | {p['target_name']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_report(report: dict[str, Any], out_dir: str | Path) -> dict[str, Path]:
    """Write OUT/metrics.json, OUT/metrics.md and (with geodesics) OUT/pck.png; return their paths."""
    from ud2e.viz.curves import plot_pck

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "metrics.json", "markdown": out / "metrics.md"}
    tmp = paths["json"].with_suffix(".json.tmp")
    tmp.write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    tmp.replace(paths["json"])
    paths["markdown"].write_text(metrics_markdown(report))
    pck = report["pck"]
    if "model" in pck:
        paths["pck"] = plot_pck(
            pck["thresholds"], {who: pck[who] for who in report["means"]}, out / "pck.png",
            xlabel="geodesic error / sqrt(target area)",
            title=f"{report['dataset']['name']}: {report['counts']['pairs']} {report['options']['pairs']} pairs",
        )
    return paths
