"""What `Matcher.match` does beyond the network's prediction (`ud2e match`'s options)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ud2e.core.route import DEFAULT_SPECTRAL_K, DEFAULT_SPECTRAL_SAMPLES, SURFACE_ROUNDS, SpectralSettings
from ud2e.mesh.frame import validate_frame

__all__ = ["MatchOptions"]


FRAMES = ("given", "estimate", "estimate-turn")


@dataclass(frozen=True)
class MatchOptions:
    """What `Matcher.match` does beyond the network's prediction.

    Attributes:
        template: watertight mesh to match through (real scans), or None for a direct match.
        adapt_steps: Adam steps fine-tuning a copy of the network on the pair (`ud2e.core.adapt`; 0: off).
        adapt_lr: their learning rate.
        latent_steps: Adam steps on the target's global feature h_t (0: off).
        latent_lr: their learning rate.
        refine_steps: Adam steps on the node transforms (0: off).
        refine_lr: their learning rate.
        arap_weight: ARAP weight of the refinement; None takes the checkpoint's `LossWeights.arap`.
        partial: the target holds only part of a body: None (the default) detects a single view by the
            target's boundary (holed scans take the default route), True forces the partial route, False rules
            it out (`ud2e.match.partial`).
            The partial route's fit, and with True the --latent-steps and --refine stages, use a one-sided
            Chamfer from the target.
        seed: seeds the randomized Graclus of every hierarchy.
        picture: render match.png (when saved).
        up_axis: the up axis of the source and the template ("y", "z", "x", "-y", "-z", "-x"), rotated onto
            the network's +Y (`ud2e.mesh.frame`); None: not given (Y where a given frame is needed). A given
            up axis constrains the source's estimated frame to it (only the turn about it is estimated).
        target_up_axis: the target's up axis; None: `up_axis`; constrains the target's estimate likewise.
        units: "auto" (each input's own factor from its size), or "m", "cm", "mm", "in" for all inputs.
        spectral_k: eigenfunctions of the spectral refinement of the final map (`ud2e.mesh.zoomout`: ZoomOut
            seeded by the deformation's map and anchored to the deformed source; 0: off, the network alone).
            The correspondence then comes from it.
        spectral_samples: farthest-point samples per shape on which ZoomOut iterates.
        spectral_anchor: weight of the deformed source's positions in ZoomOut (0: plain ZoomOut, blind to left
            and right beyond its seed); None: `ud2e.mesh.zoomout.ANCHOR_WEIGHT` onto a mesh,
            `ud2e.core.route.POINT_CLOUD_ANCHOR_WEIGHT` onto a point cloud.
        surface_rounds: rounds of the route's dense step (`ud2e.deform.surface_fit`): the refitted deformation
            pulled onto the target mesh's surface near the refined map, the final map read from it; 0: the map
            read from the functional map anchored to the refit (the route before the dense step). No rounds onto a
            point cloud or a partial target, nor for inputs refined between their decimations (above 20,000
            vertices).
        frame: "estimate" (the default): each input's canonical frame (up and facing) is estimated by the
            bundled frame estimator (`ud2e.core.frame_estimator`), constrained to its up axis where one is
            given; the estimate, its alternatives, its half-turn, its upside-down flip and the given frame are
            candidates, each with the network's seed and the identity seed, screened, the best few routed
            and judged (`ud2e.match.candidates`; with --adapt, --latent-steps or --refine, the network's seed
            alone); "estimate-turn": every input's up axis is taken as given (Y where none is) and only its
            turn about it estimated; "given": each input is in the frame its up axis names (both seeds are
            still judged).
        turns: turns of the target about the vertical to try (1: none; 4: every 90 degrees), each matched by
            the network and scored by its refined map's orientation score; the best is kept (for bodies that
            do not face +Z); each turn is scored cheaply (`Matcher._choose_turn`).
    """

    template: Path | None = None
    adapt_steps: int = 0
    adapt_lr: float = 1e-3
    latent_steps: int = 0
    latent_lr: float = 1e-2
    refine_steps: int = 0
    refine_lr: float = 2e-3
    arap_weight: float | None = None
    partial: bool | None = None
    seed: int = 0
    picture: bool = True
    up_axis: str | None = None
    target_up_axis: str | None = None
    units: str = "auto"
    spectral_k: int = DEFAULT_SPECTRAL_K
    spectral_samples: int = DEFAULT_SPECTRAL_SAMPLES
    spectral_anchor: float | None = None
    surface_rounds: int = SURFACE_ROUNDS
    turns: int = 1
    frame: str = "estimate"

    def __post_init__(self) -> None:
        """Every check of an option lives here (the command line only passes these messages on); each names
        the option's command-line flag and its field."""
        for flag, field in (("--adapt", "adapt_steps"), ("--latent-steps", "latent_steps"), ("--refine", "refine_steps")):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"{flag} must be >= 0, got {value!r} (MatchOptions.{field})")
        for flag, field in (("--adapt-lr", "adapt_lr"), ("--latent-lr", "latent_lr"), ("--refine-lr", "refine_lr")):
            value = getattr(self, field)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{flag} must be > 0, got {value} (MatchOptions.{field})")
        if self.arap_weight is not None and not (np.isfinite(self.arap_weight) and self.arap_weight >= 0):
            raise ValueError(f"--arap-weight must be >= 0, got {self.arap_weight} (MatchOptions.arap_weight)")
        if self.spectral_k < 0 or 0 < self.spectral_k < 4:
            raise ValueError(f"--spectral must be 0 (off) or at least 4, got {self.spectral_k} (MatchOptions.spectral_k)")
        if self.spectral_samples < 10:
            raise ValueError(f"--spectral-samples must be at least 10, got {self.spectral_samples} "
                             "(MatchOptions.spectral_samples)")
        if self.spectral_k and self.spectral_samples < self.spectral_k:
            raise ValueError(f"--spectral-samples must be at least --spectral: {self.spectral_k} eigenfunctions need "
                             f"as many samples, got {self.spectral_samples} (MatchOptions.spectral_samples)")
        if isinstance(self.surface_rounds, bool) or not isinstance(self.surface_rounds, (int, np.integer)) or \
                self.surface_rounds < 0:
            raise ValueError(f"--surface-rounds must be >= 0, got {self.surface_rounds!r} (MatchOptions.surface_rounds)")
        if isinstance(self.turns, bool) or not isinstance(self.turns, int) or self.turns < 1:
            raise ValueError(f"--turns must be at least 1, got {self.turns!r} (MatchOptions.turns)")
        if self.turns > 1 and (self.spectral_k == 0 or self.template is not None):
            raise ValueError("--turns scores each turn by its spectral map: it cannot be combined with "
                             "--network-only, --spectral 0 or --template (MatchOptions.turns)")
        if self.spectral_anchor is not None and not (np.isfinite(self.spectral_anchor) and self.spectral_anchor >= 0):
            raise ValueError(f"--spectral-anchor must be a finite number >= 0, got {self.spectral_anchor} "
                             "(MatchOptions.spectral_anchor)")
        if self.partial and self.adapt_steps > 0:
            raise ValueError("--adapt / adapt_steps fine-tunes on the symmetric training objective; it cannot be "
                             "combined with --partial / partial=True")
        if self.frame not in FRAMES:
            raise ValueError(f"--frame must be one of {', '.join(FRAMES)}, got {self.frame!r} (MatchOptions.frame)")
        if self.frame != "given" and self.turns > 1:
            raise ValueError("--turns tries turns of a target in its given frame; it needs --frame given "
                             f"(MatchOptions.frame='given'), not {self.frame} (MatchOptions.frame)")
        validate_frame(self.source_up, self.units)
        if self.target_up_axis is not None:
            validate_frame(self.target_up_axis, self.units, what="target_up_axis")

    @property
    def source_up(self) -> str:
        """The source's (and template's) up axis, Y when none is given."""
        return self.up_axis or "y"

    @property
    def target_up(self) -> str:
        """The target's up axis: its own, else the source's, else Y."""
        return self.target_up_axis or self.up_axis or "y"

    def frame_mode(self, role: str) -> str:
        """How the frame of "source" or "target" is found: `frame`, or "estimate-turn" where an estimated
        frame is constrained by an up axis the caller gave."""
        given = self.up_axis if role == "source" else (self.target_up_axis or self.up_axis)
        return "estimate-turn" if self.frame == "estimate" and given is not None else self.frame

    @property
    def one_sided(self) -> bool:
        """Whether the Chamfer terms are one-sided, from the target (`partial` True)."""
        return bool(self.partial)

    @property
    def spectral(self) -> SpectralSettings:
        """The default route's settings (`ud2e.core.route.refine_route`)."""
        return SpectralSettings(self.spectral_k, self.spectral_samples, self.spectral_anchor)
