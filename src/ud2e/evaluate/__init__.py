"""The evaluation flow: a checkpoint's errors on the ground-truth pairs of a dataset (`ud2e evaluate`).

`evaluation` selects the pairs, predicts them (network, identity, optionally fine-tuned or on the default
route) and writes metrics.json, metrics.md and the PCK curve; geodesic errors come from `ud2e.mesh.geodesic`,
the others from `ud2e.core.metrics`.
"""

from ud2e.evaluate.evaluation import EvaluationOptions, evaluate_checkpoint, evaluate_model, write_report

__all__ = ["EvaluationOptions", "evaluate_checkpoint", "evaluate_model", "write_report"]
