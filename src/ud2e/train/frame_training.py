"""Training the frame estimator without labels: canonical synthetic bodies, rotated at random.

Every step draws `batch` bodies, reads `points` surface points from each with scan defects
(`ud2e.mesh.scan_points`), and makes two problems of them:
- coarse: the body in a uniformly random rotation, put into its principal frame; the label is the axis
  rotation nearest to the one that makes that frame canonical (cross-entropy over 24);
- fine: the body turned by up to `fine_max_degrees` about a random axis; the target is the inverse turn
  (squared Frobenius distance between the predicted and the true rotation).
Validation runs the whole estimator (`ud2e.core.frame_estimator`) on clean held-out bodies, each in a fixed
random rotation: median angular error and the share within 20 degrees. The run folder holds `checkpoint.pt`
(the latest state, for `resume`), `best.pt` (the best validation so far: the file to bundle) and
`history.json`.

Shapes: points (B, P, 3).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ud2e.core.checkpoint import capture_rng, restore_rng
from ud2e.core.frame_estimator import FRAME_FORMAT, FrameEstimator, frame_payload
from ud2e.data.shards import write_atomic
from ud2e.mesh.principal_axes import AXIS_ROTATIONS, nearest_axis_rotation, principal_frame, random_rotations, rotation_angle
from ud2e.mesh.scan_points import ScanDefects, estimate_normals, point_features, rotate_features, scan_defects, surface_points
from ud2e.nn.frame_net import FrameNetConfig, FrameNets

__all__ = ["FrameTrainConfig", "frame_validation_set", "train_frame_estimator", "validate_frame_estimator"]


@dataclass(frozen=True)
class FrameTrainConfig:
    """One frame-estimator run: optimisation, samples, and validation."""

    steps: int = 3000
    batch: int = 32
    points: int = 512
    lr: float = 1e-3
    fine_max_degrees: float = 60.0
    validate_every: int = 250
    val_shapes: int = 64
    seed: int = 0

    def __post_init__(self):
        for name in ("steps", "batch", "points", "validate_every", "val_shapes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.fine_max_degrees <= 180:
            raise ValueError(f"fine_max_degrees must be in (0, 180], got {self.fine_max_degrees}")


ESTIMATED_NORMALS = 0.3  # the share of samples whose normals are estimated from the points, as for point clouds


def _training_features(shape, config: FrameTrainConfig, with_normals: bool, rng: np.random.Generator,
                       defects: ScanDefects) -> np.ndarray:
    points, normals = surface_points(shape.verts, shape.faces, 2 * config.points, rng)
    points, normals = scan_defects(points, normals, config.points, rng, defects)
    if with_normals and rng.random() < ESTIMATED_NORMALS:
        normals = estimate_normals(points)
    return point_features(points - points.mean(axis=0), normals, with_normals)


def make_batch(dataset, config: FrameTrainConfig, rng: np.random.Generator, defects: ScanDefects = ScanDefects(),
               *, with_normals: bool = False) -> dict[str, torch.Tensor]:
    """One step's coarse inputs and labels and fine inputs and targets (see the module docstring)."""
    rows = rng.integers(len(dataset), size=config.batch)
    canonical = np.stack([_training_features(dataset[int(i)], config, with_normals, rng, defects) for i in rows])
    coarse, labels = [], []
    for features, rot in zip(canonical, random_rotations(rng, config.batch)):
        seen = rotate_features(features, rot)
        center, axes = principal_frame(seen[:, :3])
        seen[:, :3] -= center
        coarse.append(rotate_features(seen, axes))
        labels.append(nearest_axis_rotation(rot.T @ axes.T))  # principal frame -> canonical
    turns = random_rotations(rng, config.batch, config.fine_max_degrees)
    fine = rotate_features(canonical, turns)
    return {"coarse": torch.as_tensor(np.stack(coarse), dtype=torch.float32),
            "labels": torch.as_tensor(labels, dtype=torch.int64),
            "fine": torch.as_tensor(fine, dtype=torch.float32),
            "targets": torch.as_tensor(turns.transpose(0, 2, 1).copy(), dtype=torch.float32)}


def frame_losses(nets: FrameNets, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The two terms: cross-entropy of the coarse choice and the fine rotation's squared Frobenius error."""
    coarse = F.cross_entropy(nets.classify(batch["coarse"]), batch["labels"])
    fine = (nets.correct(batch["fine"]) - batch["targets"]).square().sum(dim=(1, 2)).mean()
    return {"coarse": coarse, "fine": fine, "total": coarse + fine}


def frame_validation_set(dataset, count: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(verts, faces, rotation) for `count` bodies of `dataset` (spread over it), each in a seeded random
    rotation: the input's verts are `canonical @ rotation.T`, so the right answer is rotation.T."""
    rng = np.random.default_rng(seed)
    rows = np.linspace(0, len(dataset) - 1, min(count, len(dataset))).astype(int)
    rots = random_rotations(rng, len(rows))
    out = []
    for i, rot in zip(rows, rots):
        shape = dataset[int(i)]
        out.append((np.asarray(shape.verts, dtype=np.float64) @ rot.T, np.asarray(shape.faces), rot))
    return out


def validate_frame_estimator(nets: FrameNets, shapes, points: int) -> dict[str, float]:
    """Median and 90th-percentile angular error (degrees) and the share within 5 and 20 degrees."""
    estimator = FrameEstimator(nets, points=points)
    errors = np.array([rotation_angle(estimator.estimate(v, f).rotation, rot.T) for v, f, rot in shapes])
    nets.train()
    return {"median_deg": float(np.median(errors)), "p90_deg": float(np.percentile(errors, 90)),
            "within_5": float(np.mean(errors <= 5)), "within_20": float(np.mean(errors <= 20))}


def _save(path: Path, payload: dict) -> None:
    write_atomic(path, lambda tmp: torch.save(payload, tmp))


def train_frame_estimator(dataset, val_dataset, out: str | Path, config: FrameTrainConfig = FrameTrainConfig(), *,
                          net_config: FrameNetConfig = FrameNetConfig(), resume: bool = False,
                          init: str | Path | None = None, log=print) -> dict:
    """Train (or resume) a frame estimator in `out`; returns the best validation record.

    Args:
        dataset, val_dataset: synthetic bodies (canonical: Y up, facing +Z), e.g. `SyntheticHumans`.
        out: the run folder.
        config: steps, batch and the rest; on resume, the stored one is used and `steps` may grow.
        resume: continue from `out/checkpoint.pt` exactly (weights, optimizer, step, random states).
        init: start from the weights of this frame-estimator file (a fresh optimizer).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    latest = out / "checkpoint.pt"
    history: list[dict] = []
    best: dict | None = None
    step = 0
    if resume:
        if not latest.is_file():
            raise ValueError(f"nothing to resume: no {latest}")
        state = torch.load(latest, map_location="cpu", weights_only=True)
        if state.get("format") != FRAME_FORMAT:
            raise ValueError(f"{latest} is not a frame-estimator checkpoint")
        net_config = FrameNetConfig.from_dict(state["net_config"])
        config = replace(FrameTrainConfig(**state["train_config"]), steps=max(config.steps, state["train_config"]["steps"]))
    elif latest.exists():
        raise ValueError(f"{out} already holds a run; pass resume to continue it or pick another folder")
    torch.manual_seed(config.seed)
    nets = FrameNets(net_config)
    optimizer = torch.optim.Adam(nets.parameters(), lr=config.lr)
    rng = np.random.default_rng(config.seed)
    if resume:
        nets.load_state_dict(state["nets"])
        optimizer.load_state_dict(state["optimizer"])
        step, history, best = int(state["step"]), json.loads(state["history"]), json.loads(state["best"])
        restore_rng(state["rng"])
        rng.bit_generator.state = json.loads(state["numpy_generator"])
    elif init is not None:
        nets.load_state_dict(FrameEstimator.from_file(init).nets.state_dict())
    shapes = frame_validation_set(val_dataset, config.val_shapes, seed=config.seed + 1)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: float(0.5 * (1 + np.cos(np.pi * min(s, config.steps) / config.steps))), last_epoch=step - 1)
    nets.train()
    window: list[dict[str, float]] = []
    clock = time.perf_counter()
    while step < config.steps:
        losses = frame_losses(nets, make_batch(dataset, config, rng, with_normals=net_config.normals))
        optimizer.zero_grad()
        losses["total"].backward()
        optimizer.step()
        schedule.step()
        step += 1
        window.append({k: float(v.detach()) for k, v in losses.items()})
        if step % config.validate_every == 0 or step == config.steps:
            record = {"step": step, "pairs_seen": step * config.batch, "seconds": round(time.perf_counter() - clock, 1),
                      **{k: float(np.mean([w[k] for w in window])) for k in window[0]},
                      **validate_frame_estimator(nets, shapes, config.points)}
            window, history = [], history + [record]
            extra = {"train_config": asdict(config), "points": config.points, "step": step, "history": json.dumps(history)}
            if best is None or record["median_deg"] < best["median_deg"]:
                best = record
                _save(out / "best.pt", frame_payload(nets, **extra, best=json.dumps(best)))
            _save(latest, frame_payload(nets, **extra, best=json.dumps(best), optimizer=optimizer.state_dict(),
                                        rng=capture_rng(), numpy_generator=json.dumps(rng.bit_generator.state)))
            (out / "history.json").write_text(json.dumps(history, indent=1))
            log(json.dumps(record))
    return best or {}
