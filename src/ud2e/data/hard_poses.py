"""Hard body poses: postures that standing bodies never take, which confuse a body-frame estimator.

Five kinds, each with its own ranges, left/right asymmetry and spine/neck variation:

- ``"arms_up"``: standing, both arms raised above the head (a nearly symmetric up/down silhouette);
- ``"crouch"``: a deep squat, hips and knees strongly flexed, the spine flexed forward;
- ``"kneel"``: kneeling on both knees (thighs near vertical, shins back) or on one (the other leg forward);
- ``"sit"``: sitting on a chair, hips and knees 80-100 degrees, the hands above the lap, at the sides or
  on the belly;
- ``"lie"``: lying on the back (legs near straight or one knee up; each arm along the body, spread, on the
  belly or above the head) or on the side in the recovery position (the upper leg and arm forward).

The body stays in anny's canonical root frame (the pelvis never rotates); only the joint angles make a
pose crouched or lying, the body's orientation is added elsewhere. Angles use the degrees of freedom of
``ud2e.data.poses`` (``_SIDE_DOFS``, ``_CENTRAL_DOFS``): degrees from the rest A-pose, the left side's
axes mirrored for the right. Degrees of freedom a kind does not set are drawn from the quiet ranges
``QUIET_SIDE``/``QUIET_CENTRAL`` (small motions about a relaxed rest). With the hip flexed about 90
degrees, ``hip_twist`` swings the knee sideways (positive: inward) and ``hip_abduction`` the foot
(positive: outward), so seated and crouched legs keep ``hip_twist <= 0``: knees apart.

The ranges keep the skinned anny mesh sound (checked by eye and by anny's self-intersection test on the
small and the full model; on average no more triangles cross another body part than in the standard
mix): the shoulder rises up to 140 degrees from the A-pose with no fold; the clavicle raise, not the
shoulder's, stretches the upper back (30 degrees hunches the shoulders to the ears), so it stays at most
15; knees bend at most 135 degrees and hips 115 with the spine at most 40 forward (beyond, the thighs
sink into the belly and the calves into the thighs); arms of crouched and seated bodies are held clear of
the thighs (forward over the knees, hands above the lap) rather than resting on them.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ud2e.data.poses import CENTRAL_RANGES, SIDE_RANGES, PoseSample

HARD_KINDS: tuple[str, ...] = ("arms_up", "crouch", "kneel", "sit", "lie")
Ranges = Mapping[str, tuple[float, float]]

# Quiet ranges (degrees) of every degree of freedom a kind leaves free: a relaxed body near the rest pose.
QUIET_SIDE: dict[str, tuple[float, float]] = {
    "hip_flexion": (-5.0, 10.0),
    "hip_abduction": (-3.0, 8.0),
    "hip_twist": (-8.0, 8.0),
    "knee": (0.0, 10.0),
    "ankle": (-10.0, 10.0),
    "clavicle_raise": (-3.0, 5.0),
    "shoulder_raise": (-38.0, -20.0),
    "shoulder_forward": (-10.0, 15.0),
    "shoulder_twist": (-15.0, 15.0),
    "elbow": (-30.0, 10.0),
    "forearm_twist": (-30.0, 30.0),
    "wrist_flexion": (-20.0, 20.0),
    "wrist_side": (-10.0, 10.0),
}
QUIET_CENTRAL: dict[str, tuple[float, float]] = {
    "spine_flexion": (-5.0, 10.0),
    "spine_side": (-5.0, 5.0),
    "spine_twist": (-10.0, 10.0),
    "neck_flexion": (-15.0, 15.0),
    "neck_side": (-8.0, 8.0),
    "neck_twist": (-25.0, 25.0),
}

# Legs. Knees at most 135 degrees; ankles: positive lifts the toes.
STAND_LEGS: dict[str, tuple[float, float]] = {"hip_flexion": (-8.0, 12.0), "knee": (0.0, 20.0)}
CROUCH_LEGS: dict[str, tuple[float, float]] = {
    "hip_flexion": (90.0, 115.0),
    "hip_abduction": (0.0, 25.0),
    "hip_twist": (-20.0, 0.0),
    "knee": (105.0, 135.0),
    "ankle": (5.0, 25.0),
}
KNEEL_DOWN_LEG: dict[str, tuple[float, float]] = {  # the knee on the ground, thigh near vertical, shin back
    "hip_flexion": (-5.0, 25.0),
    "hip_abduction": (-3.0, 12.0),
    "knee": (80.0, 110.0),
    "ankle": (-40.0, -10.0),
}
KNEEL_FRONT_LEG: dict[str, tuple[float, float]] = {  # the other leg forward, its foot on the ground
    "hip_flexion": (70.0, 100.0),
    "hip_abduction": (-5.0, 10.0),
    "hip_twist": (-15.0, 5.0),
    "knee": (75.0, 105.0),
    "ankle": (-5.0, 20.0),
}
SIT_LEGS: dict[str, tuple[float, float]] = {
    "hip_flexion": (80.0, 100.0),
    "hip_abduction": (-5.0, 15.0),
    "hip_twist": (-18.0, 0.0),
    "knee": (80.0, 100.0),
    "ankle": (-15.0, 15.0),
}
LIE_STRAIGHT_LEG: dict[str, tuple[float, float]] = {
    "hip_flexion": (-10.0, 12.0),
    "hip_abduction": (0.0, 20.0),
    "knee": (0.0, 15.0),
    "ankle": (-35.0, -5.0),  # feet relaxed, toes pointing away
}
LIE_BENT_LEG: dict[str, tuple[float, float]] = {  # knee up, the foot flat
    "hip_flexion": (40.0, 80.0),
    "hip_abduction": (0.0, 20.0),
    "knee": (70.0, 110.0),
    "ankle": (-10.0, 15.0),
}
SIDE_LYING_LOWER_LEG: dict[str, tuple[float, float]] = {  # lying on the side (recovery position)
    "hip_flexion": (0.0, 30.0),
    "hip_abduction": (-5.0, 8.0),
    "knee": (10.0, 45.0),
    "ankle": (-25.0, 5.0),
}
SIDE_LYING_UPPER_LEG: dict[str, tuple[float, float]] = {
    "hip_flexion": (45.0, 90.0),
    "hip_abduction": (-5.0, 10.0),
    "hip_twist": (-5.0, 10.0),
    "knee": (50.0, 100.0),
    "ankle": (-25.0, 5.0),
}

# Arms. The shoulder raise is measured from the A-pose (the arm about 50 degrees below the horizontal):
# 140 would point it straight up; 135 with the clavicle raised takes the hand above the head.
OVERHEAD_ARM: dict[str, tuple[float, float]] = {
    "clavicle_raise": (0.0, 15.0),
    "shoulder_raise": (110.0, 140.0),
    "shoulder_forward": (-10.0, 25.0),
    "shoulder_twist": (-20.0, 20.0),
    "elbow": (-40.0, 0.0),
    "forearm_twist": (-40.0, 40.0),
}
SPREAD_ARM: dict[str, tuple[float, float]] = {  # flopped out to the side
    "shoulder_raise": (0.0, 60.0),
    "shoulder_forward": (-10.0, 20.0),
    "elbow": (-40.0, 30.0),
}
ALONG_BODY_ARM: dict[str, tuple[float, float]] = {  # a little away from the side, clear of a bent thigh
    "shoulder_raise": (-38.0, -20.0),
    "shoulder_forward": (-20.0, 5.0),
    "elbow": (-40.0, 0.0),
}
FORWARD_ARM: dict[str, tuple[float, float]] = {  # held ahead, over the knees (not crossing the midline)
    "shoulder_raise": (-10.0, 15.0),
    "shoulder_forward": (60.0, 100.0),
    "elbow": (-35.0, 10.0),
}
REACHING_ARM: dict[str, tuple[float, float]] = {  # lying on the side: the lower arm stretched ahead
    "shoulder_raise": (-20.0, 20.0),
    "shoulder_forward": (60.0, 110.0),
    "elbow": (-40.0, 20.0),
}
FACE_ARM: dict[str, tuple[float, float]] = {  # lying on the side: the upper hand in front of the face
    "shoulder_raise": (-20.0, 5.0),
    "shoulder_forward": (30.0, 60.0),
    "elbow": (40.0, 80.0),
}
LAP_ARM: dict[str, tuple[float, float]] = {  # forearm forward, the hand above the thigh or the lap
    "shoulder_raise": (-30.0, -10.0),
    "shoulder_forward": (10.0, 35.0),
    "elbow": (30.0, 60.0),
}
HANGING_ARM: dict[str, tuple[float, float]] = {  # hanging at the side, the hand clear of the thigh
    "shoulder_raise": (-25.0, -5.0),
    "shoulder_forward": (-15.0, 10.0),
    "elbow": (-30.0, 20.0),
}
BELLY_ARM: dict[str, tuple[float, float]] = {  # the hand on the belly or the chest
    "shoulder_raise": (-30.0, -10.0),
    "shoulder_forward": (15.0, 40.0),
    "elbow": (60.0, 90.0),
}

# Spine and neck (summed over their bones).
ARMS_UP_CENTRAL: dict[str, tuple[float, float]] = {
    "spine_flexion": (-15.0, 5.0),
    "spine_side": (-10.0, 10.0),
    "neck_flexion": (-25.0, 10.0),
}
CROUCH_CENTRAL: dict[str, tuple[float, float]] = {
    "spine_flexion": (10.0, 40.0),
    "spine_side": (-10.0, 10.0),
    "spine_twist": (-15.0, 15.0),
    "neck_flexion": (-35.0, 15.0),
}
KNEEL_CENTRAL: dict[str, tuple[float, float]] = {"spine_flexion": (-10.0, 25.0), "neck_flexion": (-20.0, 25.0)}
SIT_CENTRAL: dict[str, tuple[float, float]] = {
    "spine_flexion": (-5.0, 20.0),
    "spine_side": (-8.0, 8.0),
    "spine_twist": (-15.0, 15.0),
    "neck_flexion": (-20.0, 25.0),
}
LIE_CENTRAL: dict[str, tuple[float, float]] = {
    "spine_flexion": (-10.0, 10.0),
    "spine_side": (-10.0, 10.0),
    "neck_flexion": (-10.0, 30.0),
    "neck_twist": (-50.0, 50.0),  # the head turned to one side
}
SIDE_LYING_CENTRAL: dict[str, tuple[float, float]] = {
    "spine_flexion": (0.0, 25.0),
    "spine_side": (-10.0, 10.0),
    "neck_flexion": (-10.0, 30.0),
    "neck_side": (-15.0, 15.0),
}

# Largest left/right difference (degrees) of the degrees of freedom a kind draws nearly symmetric.
SYMMETRY_SPREAD = 12.0
Angles = dict[str, float]


def _validate_kind(kind: str | None) -> None:
    if kind is not None and kind not in HARD_KINDS:
        raise ValueError(f"hard pose kind must be one of {HARD_KINDS} or None, got {kind!r}")


def _draw(rng: np.random.Generator, part: Ranges) -> Angles:
    """Uniform angles for the degrees of freedom ``part`` names, in its order."""
    return {dof: float(rng.uniform(low, high)) for dof, (low, high) in part.items()}


def _near(rng: np.random.Generator, part: Ranges, first: Angles) -> Angles:
    """The other side's angles for ``part``: within ``SYMMETRY_SPREAD`` of ``first``, inside the ranges."""
    out = {}
    for dof, (low, high) in part.items():
        out[dof] = float(rng.uniform(max(low, first[dof] - SYMMETRY_SPREAD), min(high, first[dof] + SYMMETRY_SPREAD)))
    return out


def _pick(rng: np.random.Generator, options: tuple[Ranges, ...]) -> Ranges:
    return options[int(rng.integers(len(options)))]


def _pose(
    rng: np.random.Generator, kind: str, left: tuple[Angles, ...], right: tuple[Angles, ...], central: Ranges
) -> PoseSample:
    """Complete the drawn limb angles with quiet ones (left side, right side, then spine and neck)."""
    sides = []
    for parts in (left, right):
        drawn = {dof: value for part in parts for dof, value in part.items()}
        sides.append({dof: drawn[dof] if dof in drawn else float(rng.uniform(*QUIET_SIDE[dof])) for dof in SIDE_RANGES})
    ranges = {**QUIET_CENTRAL, **central}
    spine = {dof: float(rng.uniform(*ranges[dof])) for dof in CENTRAL_RANGES}
    return PoseSample("hard", sides[0], sides[1], spine, kind=kind)


def _arms_up(rng: np.random.Generator) -> PoseSample:
    legs = _draw(rng, STAND_LEGS), _draw(rng, STAND_LEGS)
    arm = _draw(rng, OVERHEAD_ARM)
    arms = arm, _near(rng, OVERHEAD_ARM, arm)
    return _pose(rng, "arms_up", (legs[0], arms[0]), (legs[1], arms[1]), ARMS_UP_CENTRAL)


def _crouch(rng: np.random.Generator) -> PoseSample:
    leg = _draw(rng, CROUCH_LEGS)
    legs = leg, _near(rng, CROUCH_LEGS, leg)
    arms = _draw(rng, FORWARD_ARM), _draw(rng, FORWARD_ARM)
    return _pose(rng, "crouch", (legs[0], arms[0]), (legs[1], arms[1]), CROUCH_CENTRAL)


def _kneel(rng: np.random.Generator) -> PoseSample:
    both_knees = rng.random() < 0.5
    down = _draw(rng, KNEEL_DOWN_LEG)
    other = _near(rng, KNEEL_DOWN_LEG, down) if both_knees else _draw(rng, KNEEL_FRONT_LEG)
    legs = (down, other) if rng.random() < 0.5 else (other, down)
    arm_options = (HANGING_ARM, FORWARD_ARM, LAP_ARM)
    arms = _draw(rng, _pick(rng, arm_options)), _draw(rng, _pick(rng, arm_options))
    return _pose(rng, "kneel", (legs[0], arms[0]), (legs[1], arms[1]), KNEEL_CENTRAL)


def _sit(rng: np.random.Generator) -> PoseSample:
    leg = _draw(rng, SIT_LEGS)
    legs = leg, _near(rng, SIT_LEGS, leg)
    arm_options = (LAP_ARM, HANGING_ARM, BELLY_ARM)
    arms = _draw(rng, _pick(rng, arm_options)), _draw(rng, _pick(rng, arm_options))
    return _pose(rng, "sit", (legs[0], arms[0]), (legs[1], arms[1]), SIT_CENTRAL)


def _lie(rng: np.random.Generator) -> PoseSample:
    if rng.random() < 0.3:  # on the side, in the recovery position: the upper leg and arm forward
        lower = _draw(rng, SIDE_LYING_LOWER_LEG), _draw(rng, REACHING_ARM)
        upper = _draw(rng, SIDE_LYING_UPPER_LEG), _draw(rng, FACE_ARM)
        left, right = (lower, upper) if rng.random() < 0.5 else (upper, lower)
        return _pose(rng, "lie", left, right, SIDE_LYING_CENTRAL)
    # On the back: at most one knee up; each arm along the body, spread, on the belly or above the head.
    bent = int(rng.integers(3))  # 0: left knee up, 1: right knee up, 2: both legs straight
    legs = tuple(_draw(rng, LIE_BENT_LEG if side == bent else LIE_STRAIGHT_LEG) for side in (0, 1))
    arm_options = (ALONG_BODY_ARM, SPREAD_ARM, BELLY_ARM, OVERHEAD_ARM)
    arms = _draw(rng, _pick(rng, arm_options)), _draw(rng, _pick(rng, arm_options))
    return _pose(rng, "lie", (legs[0], arms[0]), (legs[1], arms[1]), LIE_CENTRAL)


_SAMPLERS = {"arms_up": _arms_up, "crouch": _crouch, "kneel": _kneel, "sit": _sit, "lie": _lie}


def sample_hard_pose(rng: np.random.Generator, kind: str | None = None) -> PoseSample:
    """Draw one hard pose (mode ``"hard"``).

    Args:
        rng: the sample's own generator (consumed in a fixed order, so a seed gives one pose).
        kind: force one of ``HARD_KINDS``; None draws it uniformly.

    Returns:
        The pose, with ``mode="hard"`` and ``kind`` set.
    """
    _validate_kind(kind)
    drawn = HARD_KINDS[int(rng.integers(len(HARD_KINDS)))]
    return _SAMPLERS[drawn if kind is None else kind](rng)
