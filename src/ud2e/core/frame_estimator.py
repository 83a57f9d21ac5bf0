"""The canonical frame of a body in any orientation: the rotation that stands it up (+Y) facing +Z.

How: points drawn by area from the input (`ud2e.mesh.scan_points`) are put into their principal frame
(`ud2e.mesh.principal_axes`); the coarse network scores the 24 axis rotations that could make that frame
canonical; the best few are each corrected twice by the fine network; candidates that end within
MERGE_DEGREES of one another are merged, their probabilities summed. The confidence is the merged
probability of the chosen rotation. Learned without labels: the synthetic bodies are canonical by
construction, so any rotation applied to them is known (`ud2e.train.frame_training`).

Only the largest connected piece of a mesh is read when it holds at least half its vertices (an extra object
or debris beside a body would move the principal axes).

A known up axis (`up`, a unit vector of the input's frame that must become +Y) constrains the estimate: only
candidates within 45 degrees of it compete, and the winner keeps only its turn about the vertical.

Shapes: verts (V, 3), faces (F, 3) -> rotation (3, 3), applied to centred points as `(verts - center) @ R.T`.
"""

from __future__ import annotations

import functools
import importlib.resources
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from jaxtyping import Float, Int

from ud2e.mesh.checks import largest_component
from ud2e.mesh.principal_axes import AXIS_ROTATIONS, principal_frame, rotation_angle
from ud2e.mesh.scan_points import point_features, rotate_features, surface_points
from ud2e.nn.frame_net import FrameNetConfig, FrameNets

__all__ = ["FRAME_FORMAT", "FrameEstimate", "FrameEstimator", "bundled_frame_estimator", "bundled_frame_estimator_path",
           "frame_payload"]

FRAME_FORMAT = "ud2e-frame-v1"
POINTS = 512  # points read per input, unless the file names its training size
REFINED = 4  # axis rotations corrected by the fine network, most probable first
CORRECTIONS = 2  # passes of the fine network per candidate
MERGE_DEGREES = 20.0  # candidates ending this close are one answer


@dataclass(frozen=True)
class FrameEstimate:
    """An input's estimated canonical frame.

    rotation: (3, 3) from the input's frame to the canonical one (metres aside): `(verts - center) @ R.T`.
    center: (3,) the centroid of the points read.
    confidence: the summed probability of the candidates that ended at this rotation (0-1).
    alternatives: the other distinct answers, as (rotation, confidence), most probable first.
    """

    rotation: np.ndarray
    center: np.ndarray
    confidence: float
    alternatives: tuple[tuple[np.ndarray, float], ...] = ()

    def to_report(self) -> dict:
        """A JSON-ready summary: the rotation's rows, the input's own up and facing directions, the confidence."""
        return {"rotation": np.round(self.rotation, 6).tolist(), "confidence": round(self.confidence, 4),
                "up_in_input": np.round(self.rotation[1], 4).tolist(),
                "facing_in_input": np.round(self.rotation[2], 4).tolist(),
                "alternatives": [{"rotation": np.round(r, 6).tolist(), "confidence": round(c, 4)}
                                 for r, c in self.alternatives]}


@functools.lru_cache(maxsize=1)
def bundled_frame_estimator() -> FrameEstimator:
    """The bundled estimator, loaded once per process (the matcher, the apps and `ud2e evaluate` share it)."""
    return FrameEstimator.from_file()


def bundled_frame_estimator_path() -> Path:
    return Path(str(importlib.resources.files("ud2e") / "assets" / "frame_estimator.pt"))


def frame_payload(nets: FrameNets, **extra) -> dict:
    """What a frame-estimator file holds: format, network config, weights, and any `extra` plain values."""
    return {"format": FRAME_FORMAT, "net_config": nets.config.to_dict(), "nets": nets.state_dict(), **extra}


class FrameEstimator:
    """Estimates the canonical frame of bodies with a trained `FrameNets` (see the module docstring)."""

    def __init__(self, nets: FrameNets, *, points: int = POINTS, seed: int = 0):
        self.nets = nets.eval()
        self.points = points
        self.seed = seed

    @classmethod
    def from_file(cls, path: str | Path | None = None) -> FrameEstimator:
        """Load a frame-estimator file (a `ud2e train-frame` checkpoint or the bundled asset when None)."""
        path = Path(path) if path is not None else bundled_frame_estimator_path()
        if not path.is_file():
            raise ValueError(f"no frame-estimator file at {path}")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # noqa: BLE001 - any unreadable file is one message
            raise ValueError(f"cannot read frame-estimator file {path}: {type(err).__name__}") from None
        if not isinstance(payload, dict) or payload.get("format") != FRAME_FORMAT:
            raise ValueError(f"{path} is not a frame-estimator file (format {FRAME_FORMAT})")
        nets = FrameNets(FrameNetConfig.from_dict(payload["net_config"]))
        nets.load_state_dict(payload["nets"])
        return cls(nets, points=int(payload.get("points", POINTS)))

    @torch.no_grad()
    def estimate(self, verts: Float[np.ndarray, "V 3"], faces: Int[np.ndarray, "F 3"] | None = None, *,
                 up: Float[np.ndarray, "3"] | None = None) -> FrameEstimate:
        """The canonical frame of one body (see the module docstring).

        Args:
            verts: (V, 3) positions in any frame and units.
            faces: (F, 3) triangles, or None / empty for a point cloud.
            up: a direction of the input's frame known to be up, or None.
        """
        faces = np.zeros((0, 3), dtype=np.int64) if faces is None else np.asarray(faces)
        points, normals = surface_points(verts, _body_faces(faces, len(verts)), self.points,
                                         np.random.default_rng(self.seed))
        center, axes = principal_frame(points)
        features = point_features(points - center, normals, self.nets.config.normals)
        logits = self.nets.classify(_tensor(rotate_features(features, axes))[None])[0]
        probs = torch.softmax(logits, dim=0).numpy().astype(np.float64)
        starts = AXIS_ROTATIONS @ axes  # (24, 3, 3): each candidate's rotation from the input frame
        if up is not None:
            up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
            near = starts[:, 1] @ up > np.cos(np.radians(45.0))
            if near.any():
                probs = np.where(near, probs, 0.0)
        order = np.argsort(-probs)[:REFINED]
        rotations = self._correct(features, starts[order])
        if up is not None:
            rotations = np.stack([_keep_turn(r, up) for r in rotations])
        return _merge(rotations, probs[order], center)

    def _correct(self, features: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        for _ in range(CORRECTIONS):
            batch = _tensor(np.stack([rotate_features(features, r) for r in rotations]))  # (R, P, C)
            turns = self.nets.correct(batch).numpy().astype(np.float64)
            rotations = turns @ rotations
        return rotations


def _body_faces(faces: np.ndarray, num_verts: int) -> np.ndarray:
    """The faces of the largest edge-connected piece when it holds at least half the vertices the faces use
    (a body with debris or an extra object beside it: those would move the principal axes); else all."""
    if len(faces) == 0:
        return faces
    main, used = largest_component(faces.astype(np.int64), num_verts)
    if len(main) == used or len(main) < 0.5 * used:
        return faces
    keep = np.zeros(num_verts, dtype=bool)
    keep[main] = True
    return faces[keep[faces[:, 0]]]


def _tensor(array: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.ascontiguousarray(array), dtype=torch.float32)


def _keep_turn(rotation: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The rotation that maps `up` exactly onto +Y and faces as `rotation` does about the vertical."""
    y = up
    z = rotation[2] - (rotation[2] @ y) * y  # the facing direction, made horizontal
    if np.linalg.norm(z) < 1e-6:
        z = rotation[0] - (rotation[0] @ y) * y
        z = np.cross(z, y)
    z /= np.linalg.norm(z)
    return np.stack([np.cross(y, z), y, z])


def _merge(rotations: np.ndarray, probs: np.ndarray, center: np.ndarray) -> FrameEstimate:
    """Candidates within MERGE_DEGREES of a more probable one join it (probabilities summed)."""
    groups: list[tuple[np.ndarray, float]] = []
    for rot, p in zip(rotations, probs):
        for i, (kept, total) in enumerate(groups):
            if rotation_angle(rot, kept) < MERGE_DEGREES:
                groups[i] = (kept, total + float(p))
                break
        else:
            groups.append((rot, float(p)))
    groups.sort(key=lambda g: -g[1])
    (best, confidence), *others = groups
    return FrameEstimate(rotation=best, center=center, confidence=min(confidence, 1.0), alternatives=tuple(others))
