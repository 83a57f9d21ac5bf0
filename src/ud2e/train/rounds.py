"""Self-training in rounds: the network learns from `ud2e match`'s maps, which it then seeds better.

Round r makes a teacher cache (`ud2e.train.teacher`) with the network of round r - 1 (round 1: a given
checkpoint, the bundled model by default), on new seeded pairs, and then trains with the correspondence term on
the caches of every round so far, starting from round r - 1's weights (round 1: from `init`, random weights by
default). Every stage resumes: a cache makes only its missing shards, a run continues from its checkpoint, a
finished stage is skipped, so the same call after a kill goes on where it stopped.

Layout: ``OUT/round_1/teacher/`` (a cache), ``OUT/round_1/train/`` (a run directory), ``OUT/round_2/...``,
``OUT/rounds.json`` (what each finished round reached on validation).

Shapes: none (folders).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ud2e.config import RunConfig
from ud2e.core.checkpoint import load_checkpoint
from ud2e.data.shards import write_atomic
from ud2e.train.loop import CHECKPOINT_NAME, train
from ud2e.train.teacher import TeacherCache, TeacherFilter, TeacherSettings, generate_teacher, route_default

RECORD = "rounds.json"


@dataclass(frozen=True)
class RoundPlan:
    """What every round does.

    Attributes:
        rounds: how many rounds.
        pairs: teacher pairs made per round (round r draws them with seed r).
        steps: training steps per round.
        spectral_k, spectral_samples: the teacher route's ZoomOut (`TeacherSettings`); default `ud2e match`'s.
    """

    rounds: int = 3
    pairs: int = 2000
    steps: int = 5000
    spectral_k: int = route_default("DEFAULT_SPECTRAL_K")
    spectral_samples: int = route_default("DEFAULT_SPECTRAL_SAMPLES")

    def __post_init__(self) -> None:
        for name in ("rounds", "pairs", "steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


def round_dir(out: Path, r: int) -> Path:
    return out / f"round_{r}"


def _finished(run: Path, steps: int) -> bool:
    path = run / CHECKPOINT_NAME
    return path.is_file() and load_checkpoint(path)["step"] >= steps


def self_train(config: RunConfig, dataset, data_spec: str, num_shapes: int, out_dir: str | Path, plan: RoundPlan, *,
               val_dataset=None, teacher_checkpoint: str | Path, init: str | Path | None = None,
               workers: int = 1, device=None, progress: bool = True) -> dict[str, Any]:
    """Run (or resume) every round of `plan`.

    Args:
        config: the training config; its correspondence weight must be > 0 (the self-train preset).
        dataset: the training shapes (the first `num_shapes` shapes of `data_spec`).
        data_spec: the dataset's spec, for the teacher's workers.
        num_shapes: the training shapes' count.
        out_dir: the rounds' folder (see the module docstring).
        plan: rounds, pairs, steps.
        val_dataset: held-out shapes with ground truth for validation (the curve of every round).
        teacher_checkpoint: the network that seeds round 1's teacher.
        init: round 1's initial weights (None: random).
        workers: the teacher's worker processes (on the CPU).
        device: where the network trains (default CUDA if available).
        progress: progress bars.

    Returns:
        The record written to OUT/rounds.json: per finished round its steps, teacher pairs and validation.
    """
    if config.losses.correspondence <= 0:
        raise ValueError("self-training needs a config that weighs the correspondence term "
                         "(losses.correspondence > 0, e.g. the self-train preset)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config = config.with_train(steps=plan.steps)
    filter = TeacherFilter.from_train(config.train)
    record: dict[str, Any] = {"plan": plan.__dict__, "rounds": []}
    seed_network = Path(teacher_checkpoint)
    for r in range(1, plan.rounds + 1):
        here = round_dir(out, r)
        settings = TeacherSettings(pairs=plan.pairs, seed=r, spectral_k=plan.spectral_k,
                                   spectral_samples=plan.spectral_samples)
        generate_teacher(here / "teacher", seed_network, data_spec, num_shapes, settings, workers=workers,
                         progress=progress)
        goals = TeacherCache([round_dir(out, k) / "teacher" for k in range(1, r + 1)], filter)
        run = here / "train"
        if not _finished(run, plan.steps):
            resume = (run / CHECKPOINT_NAME).is_file()
            start = None if resume else (init if r == 1 else round_dir(out, r - 1) / "train" / CHECKPOINT_NAME)
            train(config, dataset, run, val_dataset=val_dataset, resume=resume, init=start, goals=goals,
                  device=device, progress=progress)
        seed_network = run / CHECKPOINT_NAME
        validation = []
        if (run / "validation.jsonl").is_file():
            validation = [json.loads(line) for line in (run / "validation.jsonl").read_text().splitlines() if line]
        record["rounds"].append({"round": r, "steps": plan.steps, "teacher": {**goals.stats},
                                 "validation": validation[-1] if validation else None})
        write_atomic(out / RECORD, lambda tmp: tmp.write_text(json.dumps(record, indent=1) + "\n"))
    return record
