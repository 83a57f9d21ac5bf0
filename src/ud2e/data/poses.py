"""Random body poses for the synthetic-human generator (anny ships no pose prior).

Only the main joints rotate (hips, knees, ankles, clavicles, shoulders, elbows, forearm twist, wrists,
spine01-04, neck01-02, head); twist bones, fingers, toes and the pelvis stay at rest. Three standard modes,
mixed with ``MODE_PROBABILITIES`` when no mode is asked for:

- ``"gait"``: hips and arms swing in antiphase with a random phase and an amplitude of 15-45 degrees;
- ``"random"``: bounded uniform joint angles (ranges of docs/notes) with one leg nearly straight;
- ``"bent"``: a wider random mode (both legs free, ranges 1.4x wider), the stand-in for SURREAL's
  about 13% of "bent", sometimes unrealistic, poses.

and ``"hard"``, never drawn by the mix: postures standing bodies never take (arms up, crouch, kneel, sit,
lie; ``ud2e.data.hard_poses``), with the kind in ``PoseSample.kind``.

Angles are drawn for the body's left side in anny's frame (Z up, -Y forward, +X the body's left) and
mirrored for the right side. Rotations follow anny's ``"local-ref"`` parameterization: world-aligned axes
of the rest A-pose, about the bone head, carried by the parent.

Shapes: ``pose_parameters`` returns (J, 4, 4) float32 bone transforms, J = number of anny bones (104).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from jaxtyping import Float
from scipy.spatial.transform import Rotation

PoseMode = Literal["gait", "random", "bent", "hard"]
POSE_MODES: tuple[str, ...] = ("gait", "random", "bent")  # the standard modes, drawn by the mix
HARD_MODE = "hard"
# Mode probabilities: about a third gait, 13% bent as in the paper's SURREAL set, the rest bounded random.
MODE_PROBABILITIES: tuple[float, ...] = (0.33, 0.54, 0.13)
BENT_WIDENING = 1.4

_FWD = np.array([0.0, -1.0, 0.0])
_BACK = -_FWD
_UP = np.array([0.0, 0.0, 1.0])
_OUT = np.array([1.0, 0.0, 0.0])  # outward for the left side
# Rest A-pose bone directions of anny's left side (measured on its template, tests check them).
REST_DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "thigh": (0.113, -0.047, -0.992),
    "shin": (0.161, 0.086, -0.983),
    "foot": (0.076, -0.923, -0.376),
    "clavicle": (0.932, 0.362, 0.036),
    "upperarm": (0.638, 0.006, -0.770),
    "forearm": (0.522, -0.718, -0.460),
    "hand": (0.307, -0.749, -0.587),
}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _toward(bone: str, target: np.ndarray) -> np.ndarray:
    """Axis about which a positive rotation moves the rest direction of ``bone`` toward ``target``."""
    return _unit(np.cross(np.asarray(REST_DIRECTIONS[bone]), target))


def _along(bone: str) -> np.ndarray:
    return _unit(np.asarray(REST_DIRECTIONS[bone]))


# Degrees of freedom: name -> (bone label without side, rotation axis for the left side).
_SIDE_DOFS: dict[str, tuple[str, np.ndarray]] = {
    "hip_flexion": ("upperleg01", _toward("thigh", _FWD)),
    "hip_abduction": ("upperleg01", _toward("thigh", _OUT)),
    "hip_twist": ("upperleg01", _along("thigh")),
    "knee": ("lowerleg01", _toward("shin", _BACK)),
    "ankle": ("foot", _toward("foot", _UP)),
    "clavicle_raise": ("clavicle", _toward("clavicle", _UP)),
    "shoulder_raise": ("upperarm01", _toward("upperarm", _UP)),
    "shoulder_forward": ("upperarm01", _toward("upperarm", _FWD)),
    "shoulder_twist": ("upperarm01", _along("upperarm")),
    "elbow": ("lowerarm01", _unit(np.cross(_along("upperarm"), _along("forearm")))),
    "forearm_twist": ("lowerarm02", _along("forearm")),
    "wrist_flexion": ("wrist", _toward("hand", _UP)),
    "wrist_side": ("wrist", _toward("hand", _OUT)),
}
# Central chains: name -> (bones sharing the angle equally, axis).
_SPINE = ("spine01", "spine02", "spine03", "spine04")
_NECK = ("neck01", "neck02", "head")
_CENTRAL_DOFS: dict[str, tuple[tuple[str, ...], np.ndarray]] = {
    "spine_flexion": (_SPINE, _unit(np.cross(_UP, _FWD))),
    "spine_side": (_SPINE, _unit(np.cross(_UP, _OUT))),
    "spine_twist": (_SPINE, _UP),
    "neck_flexion": (_NECK, _unit(np.cross(_UP, _FWD))),
    "neck_side": (_NECK, _unit(np.cross(_UP, _OUT))),
    "neck_twist": (_NECK, _UP),
}

# Ranges in degrees (docs/notes table). The rest elbow is already bent by ~47 degrees, so elbow is
# relative to rest: -40 (nearly straight) to 90 (about 137 degrees of total flexion).
SIDE_RANGES: dict[str, tuple[float, float]] = {
    "hip_flexion": (-25.0, 100.0),
    "hip_abduction": (-15.0, 45.0),
    "hip_twist": (-35.0, 35.0),
    "knee": (0.0, 125.0),
    "ankle": (-20.0, 20.0),
    "clavicle_raise": (-5.0, 15.0),
    "shoulder_raise": (-42.0, 100.0),
    "shoulder_forward": (-45.0, 120.0),
    "shoulder_twist": (-60.0, 60.0),
    "elbow": (-40.0, 90.0),
    "forearm_twist": (-70.0, 70.0),
    "wrist_flexion": (-50.0, 50.0),
    "wrist_side": (-20.0, 20.0),
}
STANCE_RANGES: dict[str, tuple[float, float]] = {
    "hip_flexion": (-15.0, 20.0),
    "hip_abduction": (-10.0, 20.0),
    "hip_twist": (-15.0, 15.0),
    "knee": (0.0, 30.0),
}
CENTRAL_RANGES: dict[str, tuple[float, float]] = {
    "spine_flexion": (-20.0, 45.0),
    "spine_side": (-20.0, 20.0),
    "spine_twist": (-35.0, 35.0),
    "neck_flexion": (-35.0, 35.0),
    "neck_side": (-15.0, 15.0),
    "neck_twist": (-50.0, 50.0),
}
_LEG_DOFS = ("hip_flexion", "hip_abduction", "hip_twist", "knee", "ankle")


@dataclass(frozen=True)
class PoseSample:
    """One body pose: its mode and every joint angle in degrees.

    Attributes:
        mode: "gait", "random", "bent" or "hard".
        left: degrees per side degree of freedom for the body's left side.
        right: the same for the right side (mirrored axes).
        central: degrees per spine/neck degree of freedom (summed over the chain's bones).
        kind: the hard pose's kind ("arms_up", "crouch", "kneel", "sit" or "lie"); None for the
            standard modes.
    """

    mode: str
    left: dict[str, float]
    right: dict[str, float]
    central: dict[str, float]
    kind: str | None = None


def _validate_mode(mode: str | None, kind: str | None) -> None:
    if mode is not None and mode not in (*POSE_MODES, HARD_MODE):
        raise ValueError(f"pose mode must be one of {(*POSE_MODES, HARD_MODE)} or None, got {mode!r}")
    if kind is not None and mode != HARD_MODE:
        raise ValueError(f"a pose kind ({kind!r}) needs mode {HARD_MODE!r}, got mode {mode!r}")


def _uniform(rng: np.random.Generator, low: float, high: float, widen: float = 1.0) -> float:
    mid, half = 0.5 * (low + high), 0.5 * (high - low) * widen
    return float(rng.uniform(mid - half, mid + half))


def _random_pose(rng: np.random.Generator, widen: float, stance: str | None) -> PoseSample:
    sides: dict[str, dict[str, float]] = {}
    for side in ("left", "right"):
        ranges = dict(SIDE_RANGES)
        if side == stance:
            ranges.update(STANCE_RANGES)
        sides[side] = {dof: _uniform(rng, *ranges[dof], widen) for dof in SIDE_RANGES}
    central = {dof: _uniform(rng, *CENTRAL_RANGES[dof], widen) for dof in CENTRAL_RANGES}
    return PoseSample("bent" if stance is None else "random", sides["left"], sides["right"], central)


def _gait_pose(rng: np.random.Generator) -> PoseSample:
    phase = float(rng.uniform(0.0, 2.0 * np.pi))
    amplitude = float(rng.uniform(15.0, 45.0))
    sides: dict[str, dict[str, float]] = {}
    for side, side_phase in (("left", phase), ("right", phase + np.pi)):
        swing = np.sin(side_phase)
        # The knee bends most while the leg swings forward (cos > 0), little in stance.
        knee = 5.0 + 1.4 * amplitude * max(0.0, float(np.cos(side_phase)))
        sides[side] = {
            "hip_flexion": amplitude * swing,
            "hip_abduction": float(rng.uniform(-3.0, 6.0)),
            "hip_twist": float(rng.uniform(-8.0, 8.0)),
            "knee": knee,
            "ankle": float(rng.uniform(-10.0, 10.0)),
            "clavicle_raise": float(rng.uniform(-3.0, 5.0)),
            "shoulder_raise": float(rng.uniform(-38.0, -15.0)),
            "shoulder_forward": -0.8 * amplitude * swing,  # arm opposite to the same-side leg
            "shoulder_twist": float(rng.uniform(-15.0, 15.0)),
            "elbow": float(rng.uniform(-30.0, 20.0)),
            "forearm_twist": float(rng.uniform(-20.0, 20.0)),
            "wrist_flexion": float(rng.uniform(-15.0, 15.0)),
            "wrist_side": float(rng.uniform(-10.0, 10.0)),
        }
    central = {
        "spine_flexion": float(rng.uniform(-5.0, 12.0)),
        "spine_side": float(rng.uniform(-5.0, 5.0)),
        "spine_twist": -0.3 * amplitude * float(np.sin(phase)),
        "neck_flexion": float(rng.uniform(-15.0, 15.0)),
        "neck_side": float(rng.uniform(-8.0, 8.0)),
        "neck_twist": float(rng.uniform(-25.0, 25.0)),
    }
    return PoseSample("gait", sides["left"], sides["right"], central)


def sample_pose(rng: np.random.Generator, mode: str | None = None, kind: str | None = None) -> PoseSample:
    """Draw one pose.

    Args:
        rng: the sample's own generator (consumed in a fixed order, so a seed gives one pose).
        mode: force a mode; None draws a standard one with ``MODE_PROBABILITIES``; "hard" draws a hard pose.
        kind: with mode "hard", force its kind (``hard_poses.HARD_KINDS``); None draws it uniformly.

    Returns:
        The pose's mode (and kind) and joint angles in degrees.
    """
    _validate_mode(mode, kind)
    if mode == HARD_MODE:
        from ud2e.data.hard_poses import sample_hard_pose  # imports this module's building blocks

        return sample_hard_pose(rng, kind)
    drawn = str(rng.choice(POSE_MODES, p=MODE_PROBABILITIES))
    mode = drawn if mode is None else mode
    if mode == "gait":
        return _gait_pose(rng)
    if mode == "random":
        stance = "left" if rng.random() < 0.5 else "right"
        return _random_pose(rng, 1.0, stance)
    return _random_pose(rng, BENT_WIDENING, None)


def _mirror(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector of the rotation mirrored through the body's sagittal plane (x = 0)."""
    return rotvec * np.array([1.0, -1.0, -1.0])


def bone_rotations(sample: PoseSample) -> dict[str, np.ndarray]:
    """World-aligned (local-ref) rotation matrix of every rotated bone.

    Args:
        sample: a pose from ``sample_pose``.

    Returns:
        Bone label -> (3, 3) rotation; bones not listed stay at rest.
    """
    per_bone: dict[str, list[np.ndarray]] = {}
    for side, suffix in (("left", ".L"), ("right", ".R")):
        angles = getattr(sample, side)
        for dof, (bone, axis) in _SIDE_DOFS.items():
            rotvec = np.deg2rad(angles[dof]) * axis
            per_bone.setdefault(bone + suffix, []).append(rotvec if side == "left" else _mirror(rotvec))
    for dof, (bones, axis) in _CENTRAL_DOFS.items():
        for bone in bones:
            per_bone.setdefault(bone, []).append(np.deg2rad(sample.central[dof]) / len(bones) * axis)
    rotations = {}
    for bone, rotvecs in per_bone.items():
        # Compose in the order listed (flexion, then abduction, then twist), each in rest axes.
        matrix = np.eye(3)
        for rotvec in rotvecs:
            matrix = Rotation.from_rotvec(rotvec).as_matrix() @ matrix
        rotations[bone] = matrix
    return rotations


def pose_parameters(sample: PoseSample, bone_labels: Sequence[str]) -> Float[np.ndarray, "J 4 4"]:
    """Bone transforms for anny's ``pose_parameters`` (``"local-ref"``), rotation only.

    Args:
        sample: a pose from ``sample_pose``.
        bone_labels: the model's bone labels, in order.

    Returns:
        (J, 4, 4) float32 transforms, identity for bones that do not move.
    """
    labels = list(bone_labels)
    transforms = np.tile(np.eye(4, dtype=np.float32), (len(labels), 1, 1))
    for bone, matrix in bone_rotations(sample).items():
        if bone not in labels:
            raise ValueError(f"bone {bone!r} is missing from the model's bone labels ({len(labels)} bones)")
        transforms[labels.index(bone), :3, :3] = matrix
    return transforms


def pose_to_dict(sample: PoseSample) -> dict[str, object]:
    """JSON-ready form of a pose (angles rounded to 0.01 degree; the seed regenerates them exactly).

    Hard poses add ``"kind"`` after ``"mode"``; standard poses give the same dict as before hard poses.
    """
    kind = {} if sample.kind is None else {"kind": sample.kind}
    return {
        "mode": sample.mode,
        **kind,
        **{part: {k: round(v, 2) for k, v in getattr(sample, part).items()} for part in ("left", "right", "central")},
    }
