"""Typed, immutable configuration: model shape, loss weights, training schedule.

Every run writes its `RunConfig` as JSON beside its checkpoints (`RUN_DIR/config.json`, and inside
`checkpoint.pt`); `load_config` reads a preset name or such a file back, a partial file overriding a preset.
Presets: `paper` (the paper's sizes, 3.27M parameters), `cpu` (0.34M for the paper's layers, sized to learn on 2
cores, plus the lookup stage beyond the paper: 0.44M in all) and `self-train` (the cpu network trained with the
correspondence term on a teacher's maps).
Values are checked on construction, so a wrong option fails when the file is read, not hours into a run.

Shapes: none (plain values).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

Variant = Literal["full", "ge"]
Assignment = Literal["trace", "knn"]
Schedule = Literal["constant", "cosine"]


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
        aligned_ei_ae: the EI-AE with its canonical shape C standardized over each mesh's nodes and a signed
            synthesized Y (measured: Y_t was constant over the nodes at initialization and >= 0 against a
            signed X_t). The presets use it; the default False builds the layers as first implemented, which
            checkpoints written before it (they lack the key) need.
        lookup: add the target lookup stage after the paper's decoder (ud2e.nn.lookup; beyond the paper):
            every source node attends to the target's nodes and a second decoder refines its transform.
    """

    channels: tuple[int, ...] = (64, 128, 256, 512)
    global_dim: int = 1024
    canonical_dim: int = 10
    intrinsic_hidden: int = 256
    extrinsic_hidden: tuple[int, int] = (256, 512)
    decoder_channels: int = 128
    head_hidden: int = 128
    in_channels: int = 3
    variant: Variant = "full"
    aligned_ei_ae: bool = False
    lookup: bool = False

    def __post_init__(self) -> None:
        if self.variant not in get_args(Variant):
            raise ValueError(f"ModelConfig.variant must be one of {get_args(Variant)}, got {self.variant!r}")
        widths = {"channels": self.channels, "extrinsic_hidden": self.extrinsic_hidden}
        for name, values in widths.items():
            if len(values) == 0 or any(int(v) < 1 for v in values):
                raise ValueError(f"ModelConfig.{name} must be positive widths, got {values!r}")
        _check_positive(self, "global_dim", "canonical_dim", "intrinsic_hidden", "decoder_channels",
                        "head_hidden", "in_channels")


@dataclass(frozen=True)
class LossWeights:
    """Weights of the objective (section 3.5 and 4.2 of the paper), and of the terms beyond it.

    Attributes:
        chamfer, cycle, edge, laplacian, arap, mmd: the paper's weights; mmd_beta its MMD bound. The 0.005
            of edge and laplacian belong to 3D-CODED's forms (ud2e.losses.edge, .laplacian), kept as the paper
            gives them. Measured at that weight on a real body: at 10% stretch the edge term's gradient per
            vertex is 2x Chamfer's (6.7e-5 against 3.2e-5; 4.2e-9 in the squared-metre form), and with 5 mm of
            noise the Laplacian's is 0.2x (2.1e-6 against 9.3e-6). The learning probe
            (benchmarks/learning_probe.py, 3000 steps, C_De train / held-out poses, identity 19.5 / 14.6 cm)
            gave 16.2 / 16.0 with the squared forms and the old MMD, and 15.4 / 16.1 with these forms, the
            median-unit MMD and the aligned EI-AE (issue 15 records 15.8 / 16.4 for the squared forms x1000
            with MMD off); wider sweeps of these weights were not run.
        orthogonality, commutativity, bijectivity: the label-free functional-map terms on the map the
            deformation induces (ud2e.losses.functional_map); 0 (the default) is the paper's objective.
        fmap_temperature: the soft map's temperature in units of the typical sample spacing
            (tau = fmap_temperature^2 * area / samples).
        coarse: with the lookup stage (`ModelConfig.lookup`), the weight of the same objective (without MMD)
            on the paper decoder's own prediction before refinement (deep supervision); no effect otherwise.
        correspondence: weight of the dense correspondence term (ud2e.losses.correspondence, beyond the paper):
            every decimated vertex pulled to the point a teacher's map gives it (self-training on the default
            route's maps, `ud2e teach`), weighted by the map's confidence; 0 (the default) is the paper's
            objective. Only pairs that carry goals (a teacher cache, or a shape matched onto itself) feel it.
    """

    chamfer: float = 1.0
    cycle: float = 1.0
    edge: float = 0.005
    laplacian: float = 0.005
    arap: float = 0.005
    mmd: float = 0.008
    mmd_beta: float = 0.01
    orthogonality: float = 0.0
    commutativity: float = 0.0
    bijectivity: float = 0.0
    fmap_temperature: float = 1.0
    coarse: float = 0.5
    correspondence: float = 0.0

    @property
    def uses_spectral(self) -> bool:
        """Whether any functional-map term is on (then every training mesh needs its eigenbasis)."""
        return self.orthogonality > 0 or self.commutativity > 0 or self.bijectivity > 0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"LossWeights.{f.name} must be a finite number >= 0, got {value!r}")
        if self.fmap_temperature <= 0:
            raise ValueError(f"LossWeights.fmap_temperature must be > 0, got {self.fmap_temperature!r}")


@dataclass(frozen=True)
class GeometryConfig:
    """How inputs are turned into hierarchies and control nodes.

    Attributes:
        decimate_to: vertices of the decimated mesh the network sees.
        levels: mesh hierarchy levels (the coarsest is the deformation graph).
        assignment: control nodes of a vertex: "trace" (trace and propagation) or "knn" (the ablation).
        knn_anchors: k of the kNN assignment.
        spectral_k: Laplace-Beltrami eigenfunctions per training mesh for the functional-map terms (only
            computed when one of their weights is > 0).
        spectral_samples: farthest-point samples per mesh on which those terms compare the two shapes.
    """

    decimate_to: int = 2757
    levels: int = 4
    assignment: Assignment = "trace"
    knn_anchors: int = 7
    spectral_k: int = 30
    spectral_samples: int = 300

    def __post_init__(self) -> None:
        if self.assignment not in get_args(Assignment):
            choices = get_args(Assignment)
            raise ValueError(f"GeometryConfig.assignment must be one of {choices}, got {self.assignment!r}")
        _check_positive(self, "decimate_to", "levels", "knn_anchors", "spectral_k", "spectral_samples")


@dataclass(frozen=True)
class TrainConfig:
    """Optimizer and schedule.

    Attributes:
        steps: optimizer steps in total.
        pairs_per_step: forward passes per optimizer step (gradients accumulated; the way to bigger steps on
            the CPU, where packing pairs into one pass measured 1.2-1.5x slower per pair).
        batch_pairs: pairs packed into each forward pass (the way to bigger steps on a GPU); a step sees
            pairs_per_step * batch_pairs pairs.
        lr: Adam learning rate (the paper's fixed 1e-3); with the cosine schedule, the rate at step 0.
        lr_schedule: "constant" (the paper) or "cosine": from `lr` at step 0 down to `lr_final` at `steps`,
            lr_final + (lr - lr_final) (1 + cos(pi step / steps)) / 2, a pure function of the step.
        lr_final: the cosine schedule's last rate.
        cycle_patience: evaluations without improvement of the cycle term before it is switched off.
        cycle_min_steps: the cycle phase lasts at least this many steps.
        cycle_max_fraction: the cycle phase ends at the latest after this fraction of `steps`.
        val_every: steps between validation runs (and phase decisions).
        val_pairs: fixed validation pairs.
        checkpoint_every: steps between checkpoints (one is also written at the last step).
        log_every: steps averaged into one row of `log.csv` and TensorBoard.
        workers: data-loader worker processes (0: load in the training process).
        yaw_deg: augmentation, each target turned about the vertical axis by up to this many degrees (0: off;
            the paper's schedule has none).
        yaw_after: steps before the yaw augmentation starts (a warm-up on upright, unturned pairs).
        near_pairs: a pair curriculum (beyond the paper, ud2e.data.curriculum): at step 0 each target is one
            of the source's `near_pairs` nearest shapes (label-free distance fields), widening geometrically
            to uniform pairs at `near_pairs_until`; 0: uniform pairs throughout (the paper).
        near_pairs_until: the step at which pairs become uniform.
        self_pairs: fraction of training pairs that match a shape onto itself (beyond the paper; 0: none).
        seed: seeds the initial weights and the pair stream.
        teacher_cycle_tolerance: with a teacher (`losses.correspondence` > 0), metres: a vertex whose round
            trip through the teacher's maps lands farther than this from itself gets no goal
            (`ud2e.train.teacher.TeacherFilter`, whose defaults these are).
        teacher_min_orientation: with a teacher, pairs whose map scores below this orientation get no goals;
            None (the default): the route's doubt threshold (`ud2e.core.route.ORIENTATION_DOUBT`), so the
            teacher keeps the maps `ud2e match` would not doubt (the former 0.5 was set on the former
            per-triangle orientation score; see `TeacherFilter`).
    """

    steps: int = 20000
    pairs_per_step: int = 1
    batch_pairs: int = 1
    lr: float = 1e-3
    lr_schedule: Schedule = "constant"
    lr_final: float = 0.0
    cycle_patience: int = 5
    cycle_min_steps: int = 1000
    cycle_max_fraction: float = 0.1
    val_every: int = 500
    val_pairs: int = 16
    checkpoint_every: int = 250
    log_every: int = 10
    workers: int = 1
    seed: int = 0
    yaw_deg: float = 0.0
    yaw_after: int = 0
    near_pairs: int = 0
    near_pairs_until: int = 0
    self_pairs: float = 0.0
    teacher_cycle_tolerance: float = 0.03
    teacher_min_orientation: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.teacher_cycle_tolerance) and self.teacher_cycle_tolerance >= 0):
            raise ValueError(f"TrainConfig.teacher_cycle_tolerance must be >= 0, got {self.teacher_cycle_tolerance!r}")
        orientation = self.teacher_min_orientation  # a file's value arrives unconverted (an optional number)
        if orientation is not None and (isinstance(orientation, bool) or not isinstance(orientation, (int, float))
                                        or not math.isfinite(orientation)):
            raise ValueError(f"TrainConfig.teacher_min_orientation must be a finite number or null, "
                             f"got {orientation!r}")
        if isinstance(orientation, int):
            object.__setattr__(self, "teacher_min_orientation", float(orientation))
        _check_positive(self, "steps", "pairs_per_step", "batch_pairs", "cycle_patience", "val_every", "val_pairs",
                        "checkpoint_every", "log_every")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"TrainConfig.lr must be > 0, got {self.lr!r}")
        if not 0.0 <= self.cycle_max_fraction <= 1.0:
            raise ValueError(f"TrainConfig.cycle_max_fraction must be in [0, 1], got {self.cycle_max_fraction!r}")
        if self.lr_schedule not in get_args(Schedule):
            raise ValueError(f"TrainConfig.lr_schedule must be one of {get_args(Schedule)}, got {self.lr_schedule!r}")
        if not (math.isfinite(self.lr_final) and 0.0 <= self.lr_final <= self.lr):
            raise ValueError(f"TrainConfig.lr_final must be in [0, lr], got {self.lr_final!r}")
        if not 0.0 <= self.yaw_deg <= 180.0:
            raise ValueError(f"TrainConfig.yaw_deg must be in [0, 180], got {self.yaw_deg!r}")
        if self.yaw_after < 0 or self.near_pairs < 0 or self.near_pairs_until < 0:
            raise ValueError("TrainConfig.yaw_after, near_pairs and near_pairs_until must be >= 0")
        if not 0.0 <= self.self_pairs <= 1.0:
            raise ValueError(f"TrainConfig.self_pairs must be in [0, 1], got {self.self_pairs!r}")
        if self.near_pairs > 0 and self.near_pairs_until < 1:
            raise ValueError("TrainConfig.near_pairs needs near_pairs_until >= 1 (when pairs become uniform)")
        if self.cycle_min_steps < 0 or self.workers < 0:
            raise ValueError(
                f"TrainConfig.cycle_min_steps and workers must be >= 0, got {self.cycle_min_steps}, {self.workers}"
            )


@dataclass(frozen=True)
class RunConfig:
    """Everything a training run depends on; saved beside its checkpoints.

    Attributes:
        name: the preset it started from (a partial config file overrides that preset).
        model, geometry, losses, train: the sections.
    """

    name: str = "paper"
    model: ModelConfig = field(default_factory=ModelConfig)
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    losses: LossWeights = field(default_factory=LossWeights)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self) -> None:
        if len(self.model.channels) != self.geometry.levels:
            raise ValueError(
                f"model.channels has {len(self.model.channels)} levels but geometry.levels is {self.geometry.levels}"
            )

    def replace(self, **sections: Any) -> "RunConfig":
        """A copy with whole sections replaced (`config.replace(losses=LossWeights(...))`)."""
        return dataclasses.replace(self, **sections)

    def with_train(self, **changes: Any) -> "RunConfig":
        """A copy with some `TrainConfig` fields changed (`config.with_train(steps=100)`)."""
        return dataclasses.replace(self, train=dataclasses.replace(self.train, **changes))


def _check_positive(section: Any, *names: str) -> None:
    for name in names:
        value = getattr(section, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{type(section).__name__}.{name} must be an integer >= 1, got {value!r}")


PRESETS: dict[str, RunConfig] = {
    "paper": RunConfig(name="paper", model=ModelConfig(aligned_ei_ae=True)),
    "cpu": RunConfig(
        name="cpu",
        model=ModelConfig(
            channels=(32, 64, 96, 128),
            global_dim=256,
            intrinsic_hidden=128,
            extrinsic_hidden=(128, 128),
            decoder_channels=64,
            head_hidden=64,
            aligned_ei_ae=True,
            # Measured on synth6k (the same 16 held-out pairs, identity 35.8 cm): validation C_De 27.5 cm
            # after 2000 steps with the lookup stage against 34.3 without (34.3 still at 3000).
            lookup=True,
        ),
        # About an hour on 2 cores. The paper drops the cycle term once it stops decreasing, after 10% of
        # 4.6M pairs. 12k pairs are 0.3% of that budget, and measured here Chamfer alone then undoes the
        # correspondence (validation C_De 31.7 -> 35.3 cm within 500 steps of the switch), so the cpu
        # preset keeps the cycle term for the whole run (cycle_min_steps = steps).
        train=TrainConfig(
            steps=12000, cycle_min_steps=12000, cycle_max_fraction=1.0, cycle_patience=6,
            val_every=500, val_pairs=12, checkpoint_every=250, self_pairs=0.05,
        ),
    ),
}
# Self-training (`ud2e self-train`, `ud2e train --teacher`): the cpu preset's network with the correspondence term
# on a teacher's maps beside the paper's terms, a cosine schedule, and 30 validation pairs for the curves.
PRESETS["self-train"] = dataclasses.replace(
    PRESETS["cpu"], name="self-train", losses=LossWeights(correspondence=1.0),
    train=dataclasses.replace(PRESETS["cpu"].train, steps=10000, cycle_min_steps=20000, lr_schedule="cosine",
                              lr_final=1e-5, val_pairs=30),
)


_SECTIONS: dict[str, type] = {
    "model": ModelConfig,
    "geometry": GeometryConfig,
    "losses": LossWeights,
    "train": TrainConfig,
}


def _convert(owner: str, key: str, hint: Any, value: Any) -> Any:
    """Check one JSON value against its field type; lists become tuples. ValueError names the option."""
    where = f"{owner}.{key}"
    origin = get_origin(hint)
    if origin is Literal:
        if value not in get_args(hint):
            raise ValueError(f"{where} must be one of {get_args(hint)}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where} must be a list, got {value!r}")
        args = get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        if len(args) != len(value):
            raise ValueError(f"{where} must hold {len(args)} values, got {len(value)}")
        return tuple(_convert(owner, key, a, v) for a, v in zip(args, value))
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{where} must be a string, got {value!r}")
        return value
    return value


def _from_dict(cls: type, data: Any) -> Any:
    """Build a config dataclass from plain (JSON) data, refusing unknown keys and wrong types."""
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__} must be a JSON object, got {data!r}")
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        if key not in names:
            raise ValueError(f"unknown {cls.__name__} option {key!r} (known: {', '.join(sorted(names))})")
        if cls is RunConfig and key in _SECTIONS:
            kwargs[key] = _from_dict(_SECTIONS[key], value)
        else:
            kwargs[key] = _convert(cls.__name__, key, hints[key], value)
    return cls(**kwargs)


def config_to_dict(config: RunConfig) -> dict[str, Any]:
    """Plain nested dict of a RunConfig (tuples stay tuples; JSON turns them into lists)."""
    return dataclasses.asdict(config)


def config_from_dict(data: dict[str, Any]) -> RunConfig:
    """Inverse of `config_to_dict` (missing keys take the defaults).

    Raises:
        ValueError: an unknown key, a value of the wrong type, or an invalid combination.
    """
    return _from_dict(RunConfig, data)


def load_config(name_or_path: str | Path) -> RunConfig:
    """A preset by name, or a JSON file such as the `config.json` of a run.

    A file may hold only some keys: they override the preset named by its "name" key (default "paper"),
    section by section, so `{"name": "cpu", "train": {"steps": 100}}` is the cpu preset with 100 steps.

    Args:
        name_or_path: a preset name (`PRESETS`) or a path to a JSON file.

    Returns:
        The configuration.

    Raises:
        ValueError: neither a preset nor a readable JSON object, an unknown key, or a wrongly typed value.
    """
    if str(name_or_path) in PRESETS:
        return PRESETS[str(name_or_path)]
    path = Path(name_or_path)
    if not path.is_file():
        raise ValueError(f"config {str(name_or_path)!r} is neither a preset ({', '.join(PRESETS)}) nor a file")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"config file {path} is not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"config file {path} must hold a JSON object, got {type(data).__name__}")
    base_name = data.get("name", "paper")
    base = PRESETS.get(base_name, PRESETS["paper"])
    merged = config_to_dict(base)
    for key, value in data.items():
        if key in _SECTIONS and isinstance(value, dict):
            merged[key].update(value)
        else:
            merged[key] = value
    try:
        return config_from_dict(merged)
    except ValueError as err:
        raise ValueError(f"config file {path}: {err}") from None


def save_config(config: RunConfig, path: str | Path) -> None:
    """Write `config` as JSON, atomically (a temporary file renamed over `path`).

    Args:
        config: the configuration.
        path: destination, conventionally `RUN_DIR/config.json`.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(config_to_dict(config), indent=2) + "\n")
    os.replace(tmp, path)
