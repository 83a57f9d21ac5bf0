"""Typed, immutable configuration: model shape, loss weights, training schedule.

Every run writes its `RunConfig` as JSON beside its checkpoints; `load_config` reads a preset name or such a
file back. Presets: `paper` (the paper's sizes, about 3.26M parameters) and `cpu` (sized to learn on 2 cores).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

Variant = Literal["full", "ge"]
Assignment = Literal["trace", "knn"]


@dataclass(frozen=True)
class ModelConfig:
    """Shape of UD2E-Net.

    Attributes:
        channels: feature channels of the four encoder levels (finest first).
        global_dim: d, the size of the PointNet-like global feature h.
        canonical_dim: e, the dimension of the shared canonical shape C (10; 3 for the ablation).
        intrinsic_hidden: hidden width of the two-layer intrinsic encoder.
        extrinsic_hidden: hidden widths of the three-layer extrinsic decoder (its output width is channels[-1]).
        decoder_channels: width of the deformation decoder's graph EdgeConvs.
        head_hidden: hidden width of the rotation and translation MLP heads.
        in_channels: per-vertex input features (xyz).
        variant: "full" (EI-AE) or "ge" (global embedding baseline: X_s concatenated with h_t).
    """

    channels: tuple[int, int, int, int] = (64, 128, 256, 512)
    global_dim: int = 1024
    canonical_dim: int = 10
    intrinsic_hidden: int = 256
    extrinsic_hidden: tuple[int, int] = (256, 512)
    decoder_channels: int = 128
    head_hidden: int = 128
    in_channels: int = 3
    variant: Variant = "full"


@dataclass(frozen=True)
class LossWeights:
    """Weights of the objective (section 3.5 and 4.2 of the paper)."""

    chamfer: float = 1.0
    cycle: float = 1.0
    edge: float = 0.005
    laplacian: float = 0.005
    arap: float = 0.005
    mmd: float = 0.008
    mmd_beta: float = 0.01


@dataclass(frozen=True)
class GeometryConfig:
    """How inputs are turned into hierarchies and control nodes."""

    decimate_to: int = 2757
    levels: int = 4
    assignment: Assignment = "trace"
    knn_anchors: int = 7


@dataclass(frozen=True)
class TrainConfig:
    """Optimizer and schedule.

    Attributes:
        steps: optimizer steps in total.
        pairs_per_step: source/target pairs per optimizer step (gradients accumulated on the CPU).
        lr: Adam learning rate (the paper's fixed 1e-3).
        cycle_patience: evaluations without improvement of the cycle term before it is switched off.
        cycle_min_steps: the cycle phase lasts at least this many steps.
        cycle_max_fraction: the cycle phase ends at the latest after this fraction of `steps`.
        val_every: steps between validation runs; checkpoint_every likewise for checkpoints.
        workers: data-loader worker processes.
    """

    steps: int = 20000
    pairs_per_step: int = 1
    lr: float = 1e-3
    cycle_patience: int = 5
    cycle_min_steps: int = 1000
    cycle_max_fraction: float = 0.1
    val_every: int = 500
    val_pairs: int = 16
    checkpoint_every: int = 250
    log_every: int = 10
    workers: int = 1
    seed: int = 0


@dataclass(frozen=True)
class RunConfig:
    name: str = "paper"
    model: ModelConfig = field(default_factory=ModelConfig)
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    losses: LossWeights = field(default_factory=LossWeights)
    train: TrainConfig = field(default_factory=TrainConfig)

    def replace(self, **sections: Any) -> "RunConfig":
        return dataclasses.replace(self, **sections)


PRESETS: dict[str, RunConfig] = {
    "paper": RunConfig(name="paper"),
    "cpu": RunConfig(
        name="cpu",
        model=ModelConfig(
            channels=(32, 64, 96, 128),
            global_dim=256,
            intrinsic_hidden=128,
            extrinsic_hidden=(128, 128),
            decoder_channels=64,
            head_hidden=64,
        ),
        train=TrainConfig(steps=6000, cycle_min_steps=300, val_every=250, checkpoint_every=100),
    ),
}


def _from_dict(cls: type, data: dict[str, Any]) -> Any:
    kwargs = {}
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key, value in data.items():
        if key not in fields:
            raise ValueError(f"unknown {cls.__name__} option {key!r}")
        sub = {"model": ModelConfig, "geometry": GeometryConfig, "losses": LossWeights, "train": TrainConfig}
        if cls is RunConfig and key in sub:
            value = _from_dict(sub[key], value)
        elif isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        kwargs[key] = value
    return cls(**kwargs)


def config_to_dict(config: RunConfig) -> dict[str, Any]:
    return dataclasses.asdict(config)


def load_config(name_or_path: str | Path) -> RunConfig:
    """A preset by name, or a JSON file written by `save_config` (missing keys take the defaults)."""
    if str(name_or_path) in PRESETS:
        return PRESETS[str(name_or_path)]
    path = Path(name_or_path)
    if not path.is_file():
        raise ValueError(f"config {str(name_or_path)!r} is neither a preset ({', '.join(PRESETS)}) nor a file")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"config file {path} is not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"config file {path} must hold a JSON object")
    base = PRESETS.get(data.get("name", ""), RunConfig())
    merged = config_to_dict(base)
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key].update(value)
        else:
            merged[key] = value
    return _from_dict(RunConfig, merged)


def save_config(config: RunConfig, path: str | Path) -> None:
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(config_to_dict(config), indent=2) + "\n")
    tmp.replace(path)
