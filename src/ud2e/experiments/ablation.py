"""The ablation of Table 1: the full model and four variants trained on the same budget, then evaluated.

Variants are switches on one `RunConfig` (no code copies): Ours-GE (`ModelConfig.variant="ge"`), Ours-w/oTP
(`GeometryConfig.assignment="knn"`), Ours-w/oMMD (`LossWeights.mmd=0`), Ours-3D (`ModelConfig.canonical_dim=3`)
and Ours (the base config). Table 1 ablates the paper's network, so the lookup stage (beyond the paper, and
reading the EI-AE's canonical shape that Ours-GE lacks) is off in every row, Ours included. Every variant trains in `OUT/<key>` with the same steps, seed and data; a run whose
checkpoint is at the final step is reused and a partial one resumed, so the whole ablation is resumable. Its
evaluation (`OUT/<key>/eval/metrics.json`) is reused while the checkpoint step and options are unchanged.

Shapes: a table of 5 + 1 rows (the identity baseline first) by R_Gt, R_Ch, C_De, C_Pr in cm.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from ud2e.config import RunConfig, config_to_dict
from ud2e.core.checkpoint import load_checkpoint
from ud2e.evaluate.evaluation import EvaluationOptions, check_ground_truth, evaluate_checkpoint, write_report

VARIANTS: tuple[tuple[str, str], ...] = (
    ("ge", "Ours-GE"),
    ("wo_tp", "Ours-w/oTP"),
    ("wo_mmd", "Ours-w/oMMD"),
    ("3d", "Ours-3D"),
    ("full", "Ours"),
)
COLUMNS = ("R_Gt", "R_Ch", "C_De", "C_Pr")


def variant_config(base: RunConfig, key: str) -> RunConfig:
    """The configuration of one ablation variant: the base with one switch changed.

    Args:
        base: the full model's configuration.
        key: "full", "ge", "wo_tp", "wo_mmd" or "3d".

    Returns:
        A new RunConfig: the base without the lookup stage, and for any key but "full" one switch changed.
    """
    replace = dataclasses.replace
    base = base.replace(model=replace(base.model, lookup=False))
    if key == "full":
        return base
    if key == "ge":
        return base.replace(model=replace(base.model, variant="ge"))
    if key == "wo_tp":
        return base.replace(geometry=replace(base.geometry, assignment="knn"))
    if key == "wo_mmd":
        return base.replace(losses=replace(base.losses, mmd=0.0))
    if key == "3d":
        return base.replace(model=replace(base.model, canonical_dim=3))
    raise ValueError(f"ablation variant must be one of {[k for k, _ in VARIANTS]}, got {key!r}")


def _comparable(config: RunConfig) -> dict[str, Any]:
    data = config_to_dict(config)
    data["train"].pop("steps")  # the budget is checked on its own; `train` writes steps into the config
    return data


def train_variant(
    config: RunConfig, dataset: Any, run_dir: Path, *, steps: int, val_dataset: Any = None,
    device: torch.device | None = None, progress: bool = True,
) -> str:
    """Train a variant in `run_dir`, resume it, or reuse it when its checkpoint is at step `steps`.

    Returns:
        "reused", "resumed" or "trained".

    Raises:
        ValueError: `run_dir` holds a run with another configuration or more steps than `steps`.
    """
    from ud2e.train.loop import train

    ckpt = run_dir / "checkpoint.pt"
    status = "trained"
    if ckpt.exists():
        state = load_checkpoint(ckpt)
        found, wanted = _comparable(state["config"]), _comparable(config)
        if found != wanted:
            differ = sorted(k for k in wanted if found.get(k) != wanted[k])
            raise ValueError(f"{run_dir} holds a run with another config ({', '.join(differ)} differ); use a new --out")
        if state["step"] > steps:
            raise ValueError(f"{run_dir} was trained for {state['step']} steps, more than --steps {steps}")
        if state["step"] == steps:
            return "reused"
        status = "resumed"
    train(config, dataset, run_dir, val_dataset=val_dataset, steps=steps, resume=status == "resumed",
          device=device, progress=progress)
    return status


def evaluate_variant(
    run_dir: Path, eval_dataset: Any, options: EvaluationOptions, *, device: torch.device | None = None,
    progress: bool = True,
) -> tuple[dict[str, Any], bool]:
    """Evaluate `run_dir/checkpoint.pt` into `run_dir/eval/`, or reuse that evaluation when it still fits.

    Returns:
        `(report, reused)`.
    """
    out = run_dir / "eval"
    previous = out / "metrics.json"
    step = int(load_checkpoint(run_dir / "checkpoint.pt")["step"])
    if previous.exists():
        report = json.loads(previous.read_text())
        if (
            report.get("checkpoint", {}).get("step") == step
            and report.get("options") == dataclasses.asdict(options)
            and report.get("dataset", {}).get("name") == eval_dataset.name
            and report.get("dataset", {}).get("shapes") == len(eval_dataset)
        ):
            return report, True
    report = evaluate_checkpoint(str(run_dir / "checkpoint.pt"), eval_dataset, options, device=device,
                                 progress=progress)
    write_report(report, out)
    return report, False


def ablation_table(rows: list[dict[str, Any]], *, caption: str = "") -> str:
    """Markdown table shaped like Table 1: one row per method, R_Gt, R_Ch, C_De, C_Pr (cm).

    Args:
        rows: dicts with "method" and the four COLUMNS (floats or None).
        caption: a line above the table.
    """
    lines = [caption, ""] if caption else []
    lines += ["| Method | R_Gt | R_Ch | C_De | C_Pr |", "|---|---|---|---|---|"]
    for row in rows:
        cells = ["n/a" if row[c] is None else f"{row[c]:.2f}" for c in COLUMNS]
        lines.append(f"| {row['method']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_ablation(
    base: RunConfig,
    dataset: Any,
    out_dir: str | Path,
    *,
    eval_dataset: Any,
    steps: int | None = None,
    options: EvaluationOptions = EvaluationOptions(max_pairs=20, max_targets=20, geodesic="none"),
    device: torch.device | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Train (or reuse) and evaluate the five variants; write OUT/table.md and OUT/ablation.json.

    Args:
        base: the full model's configuration (its seed and schedule are every variant's).
        dataset: training shapes.
        out_dir: ablation folder; variant `key` runs in `out_dir/key`.
        eval_dataset: shapes with ground truth to evaluate on (e.g. a held-out split).
        steps: the training budget of every variant (default `base.train.steps`).
        options: evaluation options (pairs, subset sizes, seed).
        device: where training and evaluation run.
        progress: progress bars.
        log: receives one status line per variant.

    Returns:
        {"rows" (identity first, then the variants in Table 1 order), "variants" (status, seconds), "table"}.
    """
    steps = base.train.steps if steps is None else int(steps)
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    options.validate()
    check_ground_truth(eval_dataset)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows, variants, identity = [], {}, None
    for key, label in VARIANTS:
        t0 = time.perf_counter()
        run_dir = out / key
        status = train_variant(variant_config(base, key), dataset, run_dir, steps=steps,
                               val_dataset=eval_dataset, device=device, progress=progress)
        report, reused = evaluate_variant(run_dir, eval_dataset, options, device=device, progress=progress)
        means = report["means"]
        rows.append({"method": label, "variant": key, **{c: means["model"][c] for c in COLUMNS}})
        identity = identity or {"method": "identity", "variant": "identity",
                                **{c: means["identity"][c] for c in COLUMNS}}
        seconds = time.perf_counter() - t0
        variants[key] = {"status": status, "evaluation_reused": reused, "seconds": seconds}
        if log is not None:
            log(f"{label}: {status} ({steps} steps), evaluation {'reused' if reused else 'done'}, {seconds:.1f} s")
    rows = [identity, *rows]
    caption = (f"Ablation on {getattr(dataset, 'name', 'data')} ({steps} steps, seed {base.train.seed}, "
               f"config {base.name}); evaluated on {eval_dataset.name}: {options.pairs} pairs "
               f"(at most {options.max_pairs}), fixed template {options.template_index}; errors in cm.")
    table = ablation_table(rows, caption=caption)
    (out / "table.md").write_text(table)
    summary = {"steps": steps, "seed": base.train.seed, "config": base.name, "data": getattr(dataset, "name", None),
               "eval_data": eval_dataset.name, "options": dataclasses.asdict(options), "rows": rows,
               "variants": variants}
    (out / "ablation.json").write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
    return {**summary, "table": table}
