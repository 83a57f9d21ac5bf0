"""The two phases of training (section 4.2 of the paper): "cycle" (Chamfer + cycle consistency), then
"chamfer" once the cycle term stops improving; `PhaseTracker` decides when, from the cycle term measured at
every validation check (`ud2e.train.loop`).

Shapes: none (scalars).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ud2e.config import TrainConfig

PHASES = ("cycle", "chamfer")


@dataclass
class PhaseTracker:
    """Decides when the cycle phase ends.

    The cycle phase ends at the first check at or after `cycle_min_steps` where the cycle term has not
    improved by 0.5% on its best value for `cycle_patience` checks in a row, and at the latest at the first
    check at or after `cycle_max_fraction * steps`. Once "chamfer", it stays so. Checks before
    `cycle_min_steps` are not counted: the network starts at the identity, where the cycle term is 0, so
    it first rises while the deformations grow, and "stops decreasing" only means something afterwards.

    Attributes:
        phase: "cycle" or "chamfer".
        best: best cycle value seen so far.
        bad_checks: checks in a row without improvement.
    """

    phase: str = "cycle"
    best: float = math.inf
    bad_checks: int = 0

    def update(self, step: int, cycle_value: float, train: TrainConfig) -> str:
        """Record the cycle term measured at `step`; returns the phase for the following steps.

        Args:
            step: optimizer steps taken.
            cycle_value: the cycle term (a non-finite value counts as no improvement).
            train: the schedule (patience, minimum and maximum length of the cycle phase).
        """
        if self.phase != "cycle":
            return self.phase
        if step < train.cycle_min_steps:
            return self.phase
        if math.isfinite(cycle_value) and cycle_value < self.best * 0.995:
            self.best, self.bad_checks = float(cycle_value), 0
        else:
            self.bad_checks += 1
        patience_over = step >= train.cycle_min_steps and self.bad_checks >= train.cycle_patience
        if patience_over or step >= train.cycle_max_fraction * train.steps:
            self.phase = "chamfer"
        return self.phase

    def state(self) -> dict[str, Any]:
        """Plain values for a checkpoint."""
        return {"phase": self.phase, "best": float(self.best), "bad_checks": int(self.bad_checks)}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> PhaseTracker:
        """Inverse of `state` (ValueError for a malformed one)."""
        if not isinstance(state, dict) or state.get("phase") not in PHASES:
            raise ValueError(f"phase tracker state must name a phase in {PHASES}, got {state!r}")
        return cls(phase=state["phase"], best=float(state["best"]), bad_checks=int(state["bad_checks"]))
