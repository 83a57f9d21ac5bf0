"""The pair's candidates, their cheap screen, and the judge that keeps one (what `Matcher.match` tries).

A candidate is a choice of frames (each input's rotation into the network's frame, `ud2e.match.frames`) and a
seed: the network's deformation ("network") or none at all ("identity": the source placed rigidly on the
target in those frames). Seeds disagree (a network seed can lead the spectral stage into the mirror where the
identity does not, and the reverse where poses differ), and a confident frame can be upside down, so every
pair has candidates: the target in each of its frame variants with both seeds, the source in its estimate
(and, when its estimate is unsure, in its variants with the network seed).

Every candidate is screened cheaply (`screen`): ZoomOut to SCREEN_K eigenfunctions on SCREEN_SAMPLES samples
of the decimations, anchored to the seed, then the map read both ways between the decimations; the bases and
samples are the shapes' own (`ud2e.core.spectrum`), computed once for all candidates. The screen's signals:
- orientation: whether the map keeps the surface's orientation (`ud2e.mesh.map_orientation`; a mirrored map
  reverses it);
- cycle: how far source -> target -> source lands from where it started (over sqrt(area));
- coverage: the share of target vertices the map reaches;
- gap: how far the map moved from the seed's placement (over sqrt(area));
- commutativity: how far its functional map is from commuting with the Laplacians (isometry).
The network's seed in the estimated frames and the best other by `screen_score` (orientation and the frames'
prior; the best two others when an estimate is unsure) go through the whole route, and `judge_score` of the
routed maps keeps one: orientation, the ARAP residual of the refit against the lowest, and the frames' prior
(`frame_prior`), which decides where two frames fit alike (front and back).

Shapes: decimated source (V_d, 3), decimated target (W_d, 3); maps are int64 vertex indices.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from ud2e.core.inference import PreparedShape
from ud2e.core.route import ORIENTATION_DOUBT, SENSE_FACTORS
from ud2e.core.spectrum import ShapeSpectrum
from ud2e.match.frames import FrameCandidate
from ud2e.mesh.map_orientation import orientation_score
from ud2e.mesh.zoomout import anchor_features, nearest_rows, zoomout

__all__ = ["JUDGE_MARGIN", "SEEDS", "Candidate", "Screen", "frame_belief", "frame_prior", "judge_score", "screen",
           "screen_score", "settled", "shortlist", "votes"]

SEEDS = ("network", "identity")
SCREEN_K = 30  # eigenfunctions of the screen's ZoomOut
SCREEN_SAMPLES = 500  # samples per decimation it iterates on
SCREEN_STEP = 2
SHORTLIST = 2  # candidates through the whole route: the network's seed in the estimated frames and the best other
SEED_MARGIN = 0.3  # ... and the identity seed in its frames when it screens this much better (`shortlist`)
# The judge (`judge_score`), calibrated on 150 synthetic pairs with a hard pose, both shapes in random
# orientations, every candidate routed (`ud2e synth --n 300 --seed 4 --poses mixed`, never trained on;
# benchmarks/judge_calibration.py --hard --rotate both): ARAP weights 1-2 with prior weights 0-0.1 keep a map
# within 1 cm of the best candidate's in 148-149 pairs (without the ARAP term: 140); the prior decides where two
# frames fit alike, front and back (docs/BENCHMARKS.md "The judge").
ARAP_WEIGHT = 2.0
PRIOR_WEIGHT = 0.3  # of an input whose estimate is sure
UNSURE_PRIOR_WEIGHT = 0.1  # of an input whose estimate is not
SCREEN_PRIOR_WEIGHT = 0.1  # the screen's (a stronger one drops right frames of an unsure source before the route)
PRIOR_FLOOR = 1e-3
# Two routed maps the judge scores within JUDGE_MARGIN of each other, and apart: the one more candidates'
# screens reach (within AGREE of the target's size) is kept; a right map is found from many seeds and frames.
JUDGE_MARGIN = 0.05
AGREE = 0.05


@dataclass(frozen=True, eq=False)
class Candidate:
    """One way to match the pair: the source's and the target's frames and the seed."""

    source: FrameCandidate
    target: FrameCandidate
    seed: str

    @property
    def key(self) -> tuple[str, str, str]:
        return self.source.label, self.target.label, self.seed

    @property
    def label(self) -> str:
        return f"{self.seed} seed, source {self.source.label}, target {self.target.label}"

    def to_report(self) -> dict:
        return {"seed": self.seed, "source_frame": self.source.label, "target_frame": self.target.label,
                "source_confidence": self.source.confidence, "target_confidence": self.target.confidence}


class Screen(NamedTuple):
    """What the cheap screen of one candidate measured (see the module)."""

    orientation: float | None
    cycle: float
    coverage: float
    gap: float
    commutativity: float
    seed_orientation: float | None
    seconds: float
    source_to_target: np.ndarray | None = None  # (V_d,) every decimated source vertex's decimated target vertex

    def to_report(self) -> dict:
        return {name: (None if value is None else round(float(value), 4)) for name, value in self._asdict().items()
                if name != "source_to_target"}


def _area(verts: np.ndarray, faces: np.ndarray) -> float:
    corners = np.asarray(verts, dtype=np.float64)[np.asarray(faces)]
    return float(0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]),
                                      axis=1).sum())


def screen(src: PreparedShape, tgt: PreparedShape, positions: np.ndarray,
           spectra: tuple[ShapeSpectrum, ShapeSpectrum], anchor_weight: float) -> Screen:
    """The cheap screen of one candidate: ZoomOut on the decimations' samples, then every decimated source vertex
    read onto the target's samples and every target sample onto the source's.

    Args:
        src, tgt: the prepared shapes in the candidate's frames.
        positions: (V_d, 3) the decimated source as the seed places it, in the target's (network) frame.
        spectra: both shapes' eigenfunctions and samples.
        anchor_weight: weight of the seed's positions in ZoomOut (as the route's).
    """
    clock = time.perf_counter()
    s_spec, t_spec = spectra
    s_dec, t_dec = src.decimation, tgt.decimation
    s_verts, t_verts = (np.asarray(d.verts, dtype=np.float64) for d in (s_dec, t_dec))
    k = int(min(SCREEN_K, s_spec.coarse.shape[1], t_spec.coarse.shape[1]))
    phi_s, phi_t = s_spec.coarse[:, :k], t_spec.coarse[:, :k]
    s_samples, t_samples = s_spec.coarse_order[:SCREEN_SAMPLES], t_spec.coarse_order[:SCREEN_SAMPLES]
    anchors = None
    if anchor_weight > 0:
        anchors = anchor_features(positions, s_dec.faces, t_verts, anchor_weight)
    seed = cKDTree(positions[s_samples]).query(t_verts[t_samples])[1].astype(np.int64)
    sampled = None if anchors is None else (anchors[0][s_samples], anchors[1][t_samples])
    oriented = s_spec.reading is not None and t_spec.normals is not None

    def score(source_to_target):
        return orientation_score(s_verts, s_dec.faces, t_spec.verts, t_dec.faces, source_to_target,
                                 reading=s_spec.reading, normals=t_spec.normals)

    def refine(weight):
        scaled = None if sampled is None else (sampled[0] * weight, sampled[1] * weight)
        fmap, t2s = zoomout(phi_s[s_samples], phi_t[t_samples], seed, k_start=min(4, k), step=SCREEN_STEP,
                            anchor=scaled)
        mapped = phi_s @ fmap.T
        rows_s, rows_t = (mapped, phi_t[t_samples]) if anchors is None else (
            np.hstack([mapped, weight * anchors[0]]), np.hstack([phi_t[t_samples], weight * anchors[1][t_samples]]))
        on_samples = nearest_rows(rows_s, rows_t)  # every source vertex -> a target sample (its index)
        return fmap, t2s, on_samples, (score(t_samples[on_samples]) if oriented else None)

    seed_orientation = score(cKDTree(t_verts).query(positions)[1]) if oriented else None
    fmap, t2s, on_samples, orientation = refine(1.0)
    if oriented and anchors is not None and orientation < 0.0 <= seed_orientation:
        # the route's guard (`ud2e.core.route.SENSE_FACTORS`): ZoomOut settled on the mirror of its seed
        for factor in SENSE_FACTORS:
            again = refine(factor)
            if again[3] > orientation:
                fmap, t2s, on_samples, orientation = again
            if orientation >= 0.0:
                break
    s2t = t_samples[on_samples]
    size = np.sqrt(_area(s_verts, s_dec.faces))
    back = s_samples[t2s[on_samples[s_samples]]]  # source samples -> target samples -> source samples
    cycle = float(np.linalg.norm(s_verts[back] - s_verts[s_samples], axis=1).mean() / size)
    coverage = float(len(np.unique(on_samples[s_samples])) / len(t_samples))
    gap = float(np.linalg.norm(positions - t_verts[s2t], axis=1).mean() / size)
    lam_s, lam_t = s_spec.evals[:k], t_spec.evals[:k]
    commutativity = float(np.linalg.norm(fmap * lam_s[None, :] - lam_t[:, None] * fmap)
                          / (np.linalg.norm(fmap) * max(lam_t[-1], 1e-12)))
    return Screen(orientation, cycle, coverage, gap, commutativity, seed_orientation, time.perf_counter() - clock,
                  s2t)


def frame_prior(candidate: Candidate) -> float:
    """How likely the estimator makes the candidate's frames: the product of the two frames' priors
    (`FrameCandidate.prior`: an estimate's or an alternative's confidence; for the half-turn, the upside-down flip
    and the given frame, the probability the estimator left to every frame it did not name), at least
    PRIOR_FLOOR."""
    return max(candidate.source.prior * candidate.target.prior, PRIOR_FLOOR)


def frame_belief(candidate: Candidate) -> float:
    """The judge's weight of the frames' priors: for each input, the log of its frame's prior (at least
    PRIOR_FLOOR) times PRIOR_WEIGHT where its estimate was sure, UNSURE_PRIOR_WEIGHT where it was not (an
    unsure estimate's small confidences in the other frames say little)."""
    return float(sum((PRIOR_WEIGHT if frame.sure else UNSURE_PRIOR_WEIGHT) * np.log(max(frame.prior, PRIOR_FLOOR))
                     for frame in (candidate.source, candidate.target)))


def screen_score(result: Screen, prior: float) -> float:
    """How right a screened map looks: its orientation score (0 without target faces) and its frames' prior."""
    orientation = 0.0 if result.orientation is None else result.orientation
    return float(orientation + SCREEN_PRIOR_WEIGHT * np.log(prior))


def shortlist(candidates: list[Candidate], scores: list[float], *, unsure: bool = False) -> list[int]:
    """The candidates to route (indices): the first (the network's seed in the estimated frames); the best by
    screen score in other frames (the best two when an estimate is `unsure`, below FRAME_SURE); and the other
    seed in the first one's frames when it screens SEED_MARGIN better (the network's seed led into the mirror)."""
    order = [int(i) for i in np.argsort(-np.asarray(scores), kind="stable") if i != 0]
    frames = [(c.source.label, c.target.label) for c in candidates]
    elsewhere = [i for i in order if frames[i] != frames[0]]
    alike = [i for i in order if frames[i] == frames[0] and scores[i] > scores[0] + SEED_MARGIN]
    return [0, *elsewhere[:SHORTLIST - 1 + int(unsure)], *alike[:1]]


def settled(first_orientation: float | None, retried: bool, *, unsure: bool, alike: bool) -> bool:
    """Whether the first candidate's route (the network's seed in the estimated frames) is enough: both estimates
    sure, its map keeps the orientation (at least ORIENTATION_DOUBT), its spectral stage kept the seed's sense
        without a heavier anchor, and no other seed in its frames screened SEED_MARGIN better. Then the others are
    not routed: on the judge's synthetic calibration pairs with every candidate routed (benchmarks/
    judge_calibration.py; 129 such pairs with hard poses, 64 with standard ones) the first alone is never more
    than 1 cm worse than the judge's pick and the means are equal to 0.02 cm (2.746 against 2.745 and 2.990
    against 2.968 cm); on the FAUST and FAUST_r stress sets the judge kept it in all 545 such pairs."""
    orientation = -1.0 if first_orientation is None else first_orientation
    return not unsure and not retried and not alike and orientation >= ORIENTATION_DOUBT


def votes(source_to_target: np.ndarray, screens: list[Screen], target_verts: np.ndarray) -> int:
    """How many screened candidates reach the same map: their screen's map lies within AGREE (a share of the
    target's size, mean over the decimated source) of `source_to_target`. All maps: (V_d,) decimated target
    vertices; `target_verts`: the decimated target (any frame: one for all)."""
    size = float(np.linalg.norm(np.ptp(target_verts, axis=0)))
    return int(sum(np.linalg.norm(target_verts[s.source_to_target] - target_verts[source_to_target], axis=1).mean()
                   <= AGREE * size for s in screens if s.source_to_target is not None))


def judge_score(orientation: float | None, arap_ratio: float, belief: float) -> float:
    """How right a routed map looks: how far its final orientation score falls below the doubt threshold
    (`ud2e.core.route.ORIENTATION_DOUBT`; 0 above it or without target faces: the score sees mirrored and
    partly mirrored maps, and above the threshold a map turned front to back keeps the orientation as well
    as a right one), less ARAP_WEIGHT times how much its ARAP residual exceeds the lowest of the routed ones
    (`arap_ratio`: the residual over that lowest), plus the weighted log prior of its frames (`frame_belief`)."""
    shortfall = 0.0 if orientation is None else min(orientation - ORIENTATION_DOUBT, 0.0)
    return float(shortfall - ARAP_WEIGHT * (arap_ratio - 1.0) + belief)
