"""Which frames an input is tried in before the network (`MatchOptions.frame`), and how the tries are judged.

An input's frame is the rotation that brings it into the network's frame (Y up, facing +Z). With
`frame="given"` it is the one its up axis names. Otherwise the bundled frame estimator
(`ud2e.core.frame_estimator`) estimates it; an estimate at or above FRAME_SURE is used alone. Below it, the
estimate's alternatives and the given frame become candidates too (at most FRAME_CANDIDATES, none within
SAME_FRAME_DEGREES of another): the default route matches the pair in each, and the try whose refitted
deformation has the lowest ARAP residual is kept (`best_try`). Judged so, a body presented back to front
loses: its deformation must turn the body inside out, which no field of near-rigid node motions does cheaply.
Without a route to judge by (network only, a template), an estimate below FRAME_DOUBT keeps the given frame.

Measured on held-out synthetic bodies (`ud2e synth --seed 1`, never trained on; `benchmarks/frame_tries.py`,
docs/BENCHMARKS.md): below 0.9 lie 12.5% of 600 estimates in random rotations and all 21 that are more than
45 degrees off; on 48 pairs with the target turned by 0, 90, 180 and 270 degrees, the lowest ARAP residual
picked a turn whose map was within 1 cm of the best turn's in all 48, and preferred 0 to 180 degrees in all
48 (on 48 pairs of two other draws: 46 and 47).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ud2e.mesh.principal_axes import rotation_angle

__all__ = ["CLOSE_RIVAL", "FRAME_DOUBT", "FRAME_SURE", "GIVEN_CHECK_CONFIDENCE", "FrameCandidate", "best_try", "frame_candidates",
           "frame_variants"]

FRAME_SURE = 0.9  # an estimate at least this confident is used alone
FRAME_DOUBT = 0.5  # with nothing to judge candidates by, an estimate below this keeps the given frame
# `--frame given` checks an input's given frame against its estimate only when the estimate is at least this sure:
# shapes that are not bodies get estimates up to 0.59 (icosphere 0.45, capsule 0.59, ellipsoid 0.35; the bundled
# estimator), upright FAUST registrations 0.9 or more in 95% of 720 rotated inputs (benchmarks/frame_accuracy.py)
GIVEN_CHECK_CONFIDENCE = 0.7
FRAME_CANDIDATES = 3  # at most this many frames per input are tried
SAME_FRAME_DEGREES = 20.0  # frames closer than this are one candidate
CLOSE_RIVAL = 1.10  # a try whose ARAP residual is within this factor of the kept one's is a close rival


@dataclass(frozen=True)
class FrameCandidate:
    """One frame to try for an input: where it comes from ("estimate", "alternative 1", "given"), the
    rotation into the network's frame, the estimator's confidence in it (None for a frame it did not name), and
    how likely the estimator makes it (`prior`: its confidence, or for a frame it did not name the probability it
    left to all of them; 1 for the one given frame of --frame given), and whether the input's estimate was sure
    (at least FRAME_SURE: its prior then counts for more in the judge, `ud2e.match.candidates`)."""

    label: str
    rotation: np.ndarray
    confidence: float | None
    prior: float = 1.0
    sure: bool = True


def frame_candidates(estimate, given: np.ndarray, *, judged: bool) -> list[FrameCandidate]:
    """The frames to try for one input, most trusted first.

    Args:
        estimate: the input's `FrameEstimate`.
        given: (3, 3) the rotation its up axis names.
        judged: whether the tries can be judged by the route (otherwise one frame is returned).
    """
    best = FrameCandidate("estimate", estimate.rotation, estimate.confidence)
    given_frame = FrameCandidate("given", given, None)
    if estimate.confidence >= FRAME_SURE:
        return [best]
    if not judged:
        return [best if estimate.confidence >= FRAME_DOUBT else given_frame]
    pool = [best] + [FrameCandidate(f"alternative {n}", rot, conf)
                     for n, (rot, conf) in enumerate(estimate.alternatives, start=1)]
    chosen: list[FrameCandidate] = []
    for candidate in [pool[0], *pool[1:2], given_frame, *pool[2:]]:
        if len(chosen) == FRAME_CANDIDATES:
            break
        if all(rotation_angle(candidate.rotation, c.rotation) >= SAME_FRAME_DEGREES for c in chosen):
            chosen.append(candidate)
    return chosen


HALF_TURN = np.diag([-1.0, 1.0, -1.0])  # 180 degrees about the network's up (+Y): front and back swapped
UPSIDE_DOWN = np.diag([-1.0, -1.0, 1.0])  # 180 degrees about its facing axis (+Z): head and feet swapped
FRAME_VARIANTS = 5  # at most this many frames per input are candidates of `ud2e.match.candidates`


def frame_variants(estimate, given: np.ndarray, *, up_given: bool = False) -> list[FrameCandidate]:
    """Every frame an input is a candidate in, most trusted first: the estimate, its alternatives, its half-turn
    about the up axis, its upside-down flip about the facing axis (not when the up axis is given) and the given
    frame, none within SAME_FRAME_DEGREES of an earlier one, at most FRAME_VARIANTS. The two turns are the
    wrong frames that near-symmetric silhouettes get confidently (a body with both arms raised, estimated upside
    down at 0.96), so they are candidates whatever the confidence.

    Args:
        estimate: the input's `FrameEstimate`.
        given: (3, 3) the rotation its up axis names.
        up_given: the estimate was constrained to a given up axis (only turns about it are candidates).
    """
    sure = estimate.confidence >= FRAME_SURE
    pool = [FrameCandidate("estimate", estimate.rotation, estimate.confidence, estimate.confidence, sure)]
    pool += [FrameCandidate(f"alternative {n}", rot, conf, conf, sure)
             for n, (rot, conf) in enumerate(estimate.alternatives, 1)]
    left = max(1.0 - estimate.confidence - sum(conf for _, conf in estimate.alternatives), 0.0)
    pool.append(FrameCandidate("half-turn", HALF_TURN @ estimate.rotation, None, left, sure))
    if not up_given:
        pool.append(FrameCandidate("upside down", UPSIDE_DOWN @ estimate.rotation, None, left, sure))
    pool.append(FrameCandidate("given", given, None, left, sure))
    chosen: list[FrameCandidate] = []
    for candidate in pool:
        if len(chosen) < FRAME_VARIANTS and all(
                rotation_angle(candidate.rotation, c.rotation) >= SAME_FRAME_DEGREES for c in chosen):
            chosen.append(candidate)
    return chosen


def best_try(residuals: list[float]) -> tuple[int, int | None]:
    """The index of the try with the lowest ARAP residual, and of a close rival (within CLOSE_RIVAL of it), if
    any. A residual that is not finite (the try had no refit) never wins over one that is."""
    values = np.array([r if np.isfinite(r) else np.inf for r in residuals], dtype=np.float64)
    kept = int(np.argmin(values))
    rivals = [i for i in np.argsort(values) if i != kept and values[i] <= CLOSE_RIVAL * values[kept]]
    return kept, (int(rivals[0]) if rivals else None)
