"""The pieces a match is made of: its inputs, each try of it, the kept tries, and the inputs prepared in every
frame a candidate asks for (what `Matcher.match`'s stages pass one to the next).

Shapes: source (V, 3), target (W, 3), decimated (V_d, 3); maps are int64 vertex indices.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from ud2e.core.inference import PreparedShape, rotate_prepared, self_referenced
from ud2e.core.route import RouteOutcome
from ud2e.core.spectrum import ShapeSpectrum, shape_spectrum
from ud2e.deform.embedded import NodeTransforms
from ud2e.match.candidates import Candidate
from ud2e.match.frames import FrameCandidate
from ud2e.match.options import MatchOptions
from ud2e.mesh.io import Mesh

if TYPE_CHECKING:
    from ud2e.match.matcher import Matcher

__all__ = ["MAPS_APART", "FramedShapes", "PairInputs", "Tried", "Try", "maps_apart", "size_warnings"]


@dataclass(eq=False)
class Try:
    """The pair matched in one choice of frames (before the outputs return to the target's frame)."""

    src_rot: np.ndarray
    tgt_rot: np.ndarray
    src_verts: np.ndarray
    src: PreparedShape
    tgt: PreparedShape
    deformed: np.ndarray
    stages: dict
    stage_scales: dict
    route: RouteOutcome | None
    warnings: list[str]
    report: dict

    @property
    def residual(self) -> float:
        """The ARAP residual of the deformation refitted to the route's map (inf without a refit)."""
        fit = {} if self.route is None else self.route.report.get("fit", {})
        return float(fit.get("arap_after", np.inf))


@dataclass
class PairInputs:
    """The validated inputs of one match, their unit scales, their frame estimates (None: given) and what
    loading them warned about."""

    src_mesh: Mesh
    tgt_mesh: Mesh
    names: tuple[str, str]
    source_format: str | None
    src_scale: float
    tgt_scale: float
    estimates: tuple
    warnings: list[str]
    keys: tuple[str, str]


@dataclass
class Tried:
    """The tries of a match: the kept one, every routed one with its candidate, the candidates' report rows
    (empty without a judge) and what choosing warned about."""

    best: Try
    tries: list[Try]
    candidates: list[Candidate]
    report: list[dict]
    warnings: list[str]


class FramedShapes:
    """The pair's inputs prepared for the network in every frame a candidate asks for: each prepared once (in
    the first frame asked for) and turned into the others (`ud2e.core.inference.rotate_prepared`), so every
    candidate of an input shares its decimation and hierarchy; and the network's predictions by frames, the
    source's prediction onto itself (`ud2e.core.inference.self_referenced`) once per source frame."""

    def __init__(self, matcher: Matcher, pair: PairInputs, options: MatchOptions, timings: dict) -> None:
        self._matcher, self._pair, self._options, self._timings = matcher, pair, options, timings
        self._shapes: dict[tuple[str, str], PreparedShape] = {}
        self._first: dict[str, tuple[PreparedShape, np.ndarray]] = {}
        self._predictions: dict[tuple[str, str], NodeTransforms] = {}
        self._itself: dict[str, NodeTransforms] = {}

    def key(self, role: str) -> tuple:
        """What an input's preparation depends on: its content, scale, seed and the first frame it took."""
        first = self._first[role][1]
        index = 0 if role == "source" else 1
        scale = self._pair.src_scale if role == "source" else self._pair.tgt_scale
        return self._pair.keys[index], scale, self._options.seed, tuple(np.round(first, 9).ravel())

    def get(self, role: str, frame: FrameCandidate) -> PreparedShape:
        key = (role, frame.label)
        if key not in self._shapes:
            clock = time.perf_counter()
            if role not in self._first:
                mesh, scale, content = ((self._pair.src_mesh, self._pair.src_scale, self._pair.keys[0])
                                        if role == "source" else
                                        (self._pair.tgt_mesh, self._pair.tgt_scale, self._pair.keys[1]))
                # The same seed for both: a shape is always prepared the same way, so a shape matched onto
                # itself meets the network's self-referenced prediction exactly and does not move.
                shape = self._matcher._cache.get(
                    (content, scale, self._options.seed, tuple(np.round(frame.rotation, 9).ravel()), "prepared"),
                    lambda: self._matcher._prepare(mesh, scale * mesh.verts @ frame.rotation.T, self._options.seed,
                                                   role))
                self._first[role] = (shape, frame.rotation)
            else:
                first, rotation = self._first[role]
                shape = rotate_prepared(first, frame.rotation @ rotation.T)
            self._shapes[key] = shape
            self._timings["prepare"] += time.perf_counter() - clock
        return self._shapes[key]

    def spectra(self, source: FrameCandidate, target: FrameCandidate) -> tuple[ShapeSpectrum, ShapeSpectrum]:
        """Both inputs' `ShapeSpectrum` (`ud2e.core.route.pair_spectra`), each made once per input."""
        src, tgt = self.get("source", source), self.get("target", target)
        point_cloud = len(src.decimation.faces) == 0 or len(tgt.decimation.faces) == 0
        k, count = self._options.spectral_k, self._options.spectral_samples
        return tuple(self._matcher._cache.get((*self.key(role), "spectrum", k, count, point_cloud),
                                              lambda shape=shape, role=role: shape_spectrum(
                                                  shape, k, count, point_cloud=point_cloud, role=role))
                     for role, shape in (("source", src), ("target", tgt)))

    def prediction(self, candidate: Candidate, src: PreparedShape, tgt: PreparedShape) -> NodeTransforms:
        """The network's self-referenced node transforms of the candidate's frames (CPU tensors)."""
        key = (candidate.source.label, candidate.target.label)
        if key not in self._predictions:
            model, device = self._matcher.model, self._matcher.device
            src_inputs, tgt_inputs = src.prepared.inputs.to(device), tgt.prepared.inputs.to(device)
            with torch.no_grad():
                if candidate.source.label not in self._itself:
                    def itself():
                        return NodeTransforms(*model(src_inputs, src_inputs, both_directions=False).transforms_st)

                    self._itself[candidate.source.label] = self._matcher._cache.get(
                        (*self.key("source"), "itself", tuple(np.round(candidate.source.rotation, 9).ravel())), itself)
                pair = NodeTransforms(*model(src_inputs, tgt_inputs, both_directions=False).transforms_st)
                transforms = self_referenced(pair, self._itself[candidate.source.label])
            self._predictions[key] = NodeTransforms(transforms.rot.cpu(), transforms.trans.cpu())
        return self._predictions[key]


MAPS_APART = 0.05  # two maps whose images lie this share of the target's size apart (mean) differ


def maps_apart(target: np.ndarray, first: np.ndarray, second: np.ndarray) -> float:
    """How far apart two maps onto the same target send each source vertex, on the target as given: the mean
    distance over the target's bounding-box diagonal (compared with MAPS_APART)."""
    apart = np.linalg.norm(target[first] - target[second], axis=1).mean()
    return float(apart / np.linalg.norm(np.ptp(target, axis=0)))


SIZE_MISMATCH = 3.0  # inputs whose sizes, in metres after --units, differ by this factor or more are warned about


def size_warnings(meshes: tuple[Mesh, Mesh], scales: tuple[float, float], options: MatchOptions) -> list[str]:
    """Two inputs whose sizes in metres (bounding-box diagonals after their unit scales) differ SIZE_MISMATCH
    times or more: the units given are probably wrong for one of them (a body is 1-3 m whatever its pose)."""
    sizes = [scale * float(np.linalg.norm(np.ptp(mesh.verts, axis=0))) for mesh, scale in zip(meshes, scales)]
    if min(sizes) <= 0 or max(sizes) / min(sizes) < SIZE_MISMATCH:
        return []
    return [f"the source and the target differ {max(sizes) / min(sizes):.0f}x in size with --units {options.units} "
            f"(bounding-box diagonals {sizes[0]:.3g} and {sizes[1]:.3g} m): the units are probably wrong for one of "
            "them; check --units (auto scales each input on its own)"]
