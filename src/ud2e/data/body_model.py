"""The anny body model, in the FAUST/SMPL frame, at full resolution or as the small shipped asset.

anny's ``anny-noeyes-notongue`` topology (13348 vertices, one watertight genus-0 piece) is built from the
wheel's data on first use (35-115 s, 0.8 GB cache under ``ANNY_CACHE_DIR``), then loads in about a second.
The small model (``resolution="small"``, 2757 vertices) is that model re-topologised onto a QEM-decimated
rest template by ``scripts/make_body_asset.py`` and shipped in ``ud2e/assets``: it loads with no build and
no download. Nothing here ever downloads (the ``smpl``/``smplx`` topologies are never used).

Output frame (FAUST registrations): metres, Y up, the body faces +Z, +X is the body's left, centred at the
vertex mean of the full-resolution mesh (the small model uses count-weighted means that approximate it).

Shapes: ``BodyModel.pose`` returns (B, V, 3) float32 numpy vertices; faces (F, 3) int64.
"""

from __future__ import annotations

import functools
import importlib.resources
import json
import types
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from jaxtyping import Float

from ud2e.data.quiet_import import import_anny

Resolution = Literal["full", "small"]
TOPOLOGY = "anny-noeyes-notongue"
FULL_NUM_VERTS = 13348
PHENOTYPES: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")
ADULT_AGE_RANGE = (18.0, 75.0)
ASSET_MODEL = "anny_small.safetensors"
ASSET_MAPS = "anny_small_maps.npz"
ASSET_INFO = "anny_small_info.json"
# anny (Z up, faces -Y, +X left) -> FAUST (Y up, faces +Z, +X left): a -90 degree rotation about X.
ANNY_TO_FAUST = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _validate_resolution(resolution: str) -> None:
    if resolution not in ("full", "small"):
        raise ValueError(f"resolution must be 'full' or 'small', got {resolution!r}")


def asset_path(name: str) -> Path:
    """Path of a file shipped in ``ud2e/assets``."""
    return Path(str(importlib.resources.files("ud2e") / "assets" / name))


@dataclass(frozen=True, eq=False)
class BodyModel:
    """A posable anny body that outputs FAUST-frame vertices.

    Attributes:
        model: the anny model (float32, eval mode).
        resolution: "full" (13348 vertices) or "small" (2757 vertices).
        faces: (F, 3) int64 triangles of the output mesh.
        bone_labels: anny's bone labels, the order of ``pose`` transforms.
        center_weights: (V,) weights summing to 1 of the vertex mean used for centring.
        full_to_model: (13348,) the model vertex each full-resolution vertex maps to (nearest kept
            vertex on the rest template); identity at full resolution.
    """

    model: torch.nn.Module
    resolution: str
    faces: np.ndarray
    bone_labels: tuple[str, ...]
    center_weights: np.ndarray
    full_to_model: np.ndarray

    @property
    def num_verts(self) -> int:
        return int(self.center_weights.shape[0])

    @torch.no_grad()
    def pose(
        self,
        phenotypes: Sequence[dict[str, float]],
        pose_parameters: Float[np.ndarray, "B J 4 4"],
    ) -> Float[np.ndarray, "B V 3"]:
        """Posed bodies in the FAUST frame.

        Args:
            phenotypes: one dict per body with the six phenotype values in [0, 1].
            pose_parameters: (B, J, 4, 4) local-ref bone transforms (``poses.pose_parameters``).

        Returns:
            (B, V, 3) float32 vertices in metres, Y up, facing +Z, centred at the vertex mean.
        """
        if len(phenotypes) != pose_parameters.shape[0]:
            raise ValueError(
                f"got {len(phenotypes)} phenotype dicts for {pose_parameters.shape[0]} poses"
            )
        for ph in phenotypes:
            if set(ph) != set(PHENOTYPES):
                raise ValueError(f"phenotypes must have the keys {PHENOTYPES}, got {sorted(ph)}")
        kwargs = {k: torch.tensor([ph[k] for ph in phenotypes], dtype=torch.float32) for k in PHENOTYPES}
        out = self.model(pose_parameters=torch.from_numpy(pose_parameters.astype(np.float32)), phenotype_kwargs=kwargs)
        verts = out["vertices"].numpy().astype(np.float64) @ ANNY_TO_FAUST.T
        center = np.einsum("v,bvc->bc", self.center_weights, verts)
        return (verts - center[:, None, :]).astype(np.float32)

    def rest_pose(self, num: int) -> Float[np.ndarray, "B J 4 4"]:
        """Identity transforms for ``num`` bodies (anny's rest A-pose)."""
        return np.tile(np.eye(4, dtype=np.float32), (num, len(self.bone_labels), 1, 1))


def _anny_setup() -> None:
    import_anny()  # imported for its side effect of configuring warp/torch before use (quietly)

    torch.set_num_threads(1)


def _build_full() -> torch.nn.Module:
    import os
    import sys
    import time

    anny = import_anny()
    cache = Path(os.environ.get("ANNY_CACHE_DIR", Path.home() / ".cache" / "anny"))
    first = not any(cache.rglob("build_compact_model_data_*.safetensors")) if cache.is_dir() else True
    if first:  # say why nothing seems to happen: the first build takes about a minute (measured 35-57 s)
        print(f"building the full body model once (about a minute; cached in {cache}) ...", file=sys.stderr, flush=True)
    start = time.perf_counter()
    model = anny.Anny(topology=TOPOLOGY).to(dtype=torch.float32).eval()
    if first:
        print(f"body model built in {time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True)
    return model


def _load_small() -> tuple[torch.nn.Module, dict[str, np.ndarray]]:
    anny = import_anny()
    from anny.models.model_data import ModelData

    model_file, maps_file = asset_path(ASSET_MODEL), asset_path(ASSET_MAPS)
    for path in (model_file, maps_file):
        if not path.is_file():
            raise ValueError(f"the shipped body asset {path} is missing; run scripts/make_body_asset.py")
    data = ModelData.load_safetensors(model_file)
    info = json.loads(asset_path(ASSET_INFO).read_text())
    model = anny.Anny.from_model_data(data, **info["from_model_data"])
    with np.load(maps_file) as maps:
        return model.to(dtype=torch.float32).eval(), {k: maps[k] for k in maps.files}


@functools.lru_cache(maxsize=2)
def load_body_model(resolution: str = "full") -> BodyModel:
    """Load the anny body model (cached per process).

    Args:
        resolution: "full" builds or loads anny's own cache (13348 vertices; first build 35-115 s);
            "small" loads the shipped 2757-vertex asset with no build and no download.

    Returns:
        The posable body model.
    """
    _validate_resolution(resolution)
    _anny_setup()
    if resolution == "full":
        model = _build_full()
        num = model.template_vertices.shape[0]
        if num != FULL_NUM_VERTS:
            raise ValueError(f"anny {TOPOLOGY} has {num} vertices, expected {FULL_NUM_VERTS}")
        weights = np.full(num, 1.0 / num)
        full_to_model = np.arange(num, dtype=np.int64)
    else:
        model, maps = _load_small()
        weights, full_to_model = maps["center_weights"], maps["full_to_small"]
    return BodyModel(
        model=model,
        resolution=resolution,
        faces=model.faces.numpy().astype(np.int64),
        bone_labels=tuple(model.bone_labels),
        center_weights=weights.astype(np.float64),
        full_to_model=full_to_model.astype(np.int64),
    )


def load_asset_maps() -> dict[str, np.ndarray]:
    """The shipped maps between full-resolution and small-model vertices.

    Returns:
        ``full_to_small`` (13348,) nearest small vertex of each full vertex on the rest template;
        ``small_to_full`` (2757,) the full vertex nearest to each small vertex (its representative);
        ``reference_index``/``reference_weight`` (2757, 3): each small rest vertex as barycentric
        coordinates on a full-resolution triangle; ``center_weights`` (2757,).
    """
    with np.load(asset_path(ASSET_MAPS)) as maps:
        return {k: maps[k] for k in maps.files}


@functools.lru_cache(maxsize=1)
def _shape_distribution() -> object:
    from anny.shape_distribution import SimpleShapeDistribution

    owner = types.SimpleNamespace(dtype=torch.float64, device=torch.device("cpu"), phenotype_labels=list(PHENOTYPES))
    return SimpleShapeDistribution(owner)


def sample_phenotypes(rng: np.random.Generator) -> dict[str, float]:
    """Draw an adult body shape with anny's calibrated (WHO-matched) conditional distributions.

    The morphological age is uniform in 18-75 years, gender uniform in [0, 1] (<= 0.5 is male, anny's
    rule), then height, weight, muscle and proportions from anny's age- and sex-conditional Beta laws,
    drawn with ``rng`` so that the sample's seed fixes them.

    Args:
        rng: the sample's own generator.

    Returns:
        The six phenotype values in [0, 1].
    """
    dist = _shape_distribution()
    morph_age = torch.tensor([rng.uniform(*ADULT_AGE_RANGE)], dtype=torch.float64)
    age = dist.morphological_age_mapping.morphological_to_anny_age(morph_age)
    gender = float(rng.uniform(0.0, 1.0))
    prefix = "boys" if gender <= 0.5 else "girls"
    values = {"gender": gender, "age": float(np.clip(age.item(), 0.0, 1.0))}
    for key in ("height", "weight", "muscle", "proportions"):
        law = getattr(dist, f"{prefix}_conditional_{key}_distribution")
        alpha, beta = law.get_distribution_params(age)
        values[key] = float(np.clip(rng.beta(alpha.item(), beta.item()), 0.0, 1.0))
    return {k: values[k] for k in PHENOTYPES}


def stature(verts: Float[np.ndarray, "V 3"]) -> float:
    """Height in metres of a rest-pose body (Y extent)."""
    return float(verts[:, 1].max() - verts[:, 1].min())

