"""Synthetic humans (the SURREAL stand-in): per-sample parameters, bodies, and the on-disk reader.

Sample ``i`` of a dataset with seed ``s`` uses its own generator, seeded by ``sample_seed(s, i)``: the
shape (``body_model.sample_phenotypes``) and then the pose (``poses.sample_pose``) are drawn from it, so any
sample can be regenerated alone. A directory written by ``synth_store.generate_dataset`` holds
``index.json`` and ``shards/shard_00000.npz``...; ``SyntheticHumans(dir)`` reads it.

Pose sets (the dataset setting ``poses``): ``"standard"`` draws the standard pose mix for every sample (the
only set before hard poses; its bodies are unchanged), ``"hard"`` a hard pose (``hard_poses``: arms up,
crouch, kneel, sit, lie) for every sample, ``"mixed"`` a hard pose for about ``HARD_SHARE`` of them, chosen
per sample by a stream of its own (``draws_hard_pose``), so the shape and pose draws stay those of the
sample's seed. Each sample's record says ``pose_mode`` ("hard" for hard poses, with ``pose_kind``).

Correspondence (``Shape.gt_index``):
- ``resolution="small"``: every sample has the small model's 2757-vertex topology: ``arange(2757)``.
- ``resolution="full"``: each posed 13348-vertex body is QEM-decimated on its own (connectivity differs
  per sample, as in the paper); ``gt_index`` is the stored vertex map, row k = full-resolution vertex k
  (13348 rows), so row k of two samples is the same body point up to the decimation (about 1 cm).

Shapes: ``Shape.verts`` (V, 3) float32 metres, Y up, facing +Z; ``faces`` (F, 3) int64.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ud2e.data import body_model, poses
from ud2e.data.shape import Shape

FORMAT = "ud2e-synth"
FORMAT_VERSION = 1
# Bumped whenever the sampling or meshing changes what a seed produces (adding the pose sets did not:
# "standard" gives the same bodies as before, and the set is a setting of its own).
GENERATOR_VERSION = 1
POSE_SETS: tuple[str, ...] = ("standard", "hard", "mixed")
HARD_SHARE = 0.25  # share of hard poses in a "mixed" set
_HARD_CHOICE_STREAM = 1  # the per-sample stream deciding "hard or not" in a "mixed" set
INDEX_FILE = "index.json"
SHARD_DIR = "shards"
TARGET_VERTS = 2757


def shard_name(shard: int) -> str:
    return f"shard_{shard:05d}.npz"


def sample_seed(seed: int, index: int) -> int:
    """The seed of sample ``index`` of a dataset seeded with ``seed`` (independent streams per sample)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint64)[0])


def validate_pose_set(pose_set: Any) -> None:
    if pose_set not in POSE_SETS:
        raise ValueError(f"poses must be one of {POSE_SETS}, got {pose_set!r}")


def draws_hard_pose(seed: int, pose_set: str) -> bool:
    """Whether the sample with its own seed ``seed`` takes a hard pose in a dataset of pose set ``pose_set``.

    In a "mixed" set the choice comes from a stream of its own (seeded by the sample's seed and a stream
    number), so it leaves the sample's shape and pose draws as they are.
    """
    validate_pose_set(pose_set)
    if pose_set != "mixed":
        return pose_set == "hard"
    choice = np.random.default_rng(np.random.SeedSequence([seed, _HARD_CHOICE_STREAM]))
    return bool(choice.random() < HARD_SHARE)


def record_is_hard(record: dict[str, Any]) -> bool:
    """Whether an index.json sample record holds a hard pose."""
    return record.get("pose_mode") == poses.HARD_MODE


def sample_parameters(seed: int, hard: bool = False) -> tuple[dict[str, float], poses.PoseSample]:
    """Phenotypes and pose of the sample whose own seed is ``seed``.

    Args:
        seed: the sample's seed (``sample_seed(dataset_seed, i)``).
        hard: draw a hard pose (``hard_poses``) instead of one of the standard mix.

    Returns:
        ``(phenotypes, pose)``.
    """
    rng = np.random.default_rng(seed)
    phenotypes = body_model.sample_phenotypes(rng)
    return phenotypes, poses.sample_pose(rng, poses.HARD_MODE if hard else None)


def sample_record(dataset_seed: int, index: int, pose_set: str = "standard") -> dict[str, Any]:
    """The index.json entry of one sample: seed, phenotypes, sex, pose mode (and kind, for hard poses)."""
    seed = sample_seed(dataset_seed, index)
    phenotypes, pose = sample_parameters(seed, draws_hard_pose(seed, pose_set))
    sex = "male" if phenotypes["gender"] <= 0.5 else "female"
    record = {"index": index, "seed": seed, "phenotypes": phenotypes, "sex": sex, "pose_mode": pose.mode}
    if pose.kind is not None:  # standard records stay as they were before hard poses
        record["pose_kind"] = pose.kind
    return record


def pose_bodies(
    body: body_model.BodyModel, seeds: Sequence[int], hard: Sequence[bool] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Posed and rest-pose vertices of the samples with these seeds, in one batch.

    Args:
        body: the body model.
        seeds: per-sample seeds.
        hard: per sample, whether it takes a hard pose (``record_is_hard``); None: none does.

    Returns:
        ``(posed, statures)``: (B, V, 3) float32 FAUST-frame vertices and (B,) float32 rest heights (m).
    """
    hard = [False] * len(seeds) if hard is None else list(hard)
    if len(hard) != len(seeds):
        raise ValueError(f"got {len(hard)} hard-pose flags for {len(seeds)} seeds")
    params = [sample_parameters(s, h) for s, h in zip(seeds, hard)]
    phenotypes = [p for p, _ in params]
    transforms = np.stack([poses.pose_parameters(pose, body.bone_labels) for _, pose in params])
    posed = body.pose(phenotypes, transforms)
    rest = body.pose(phenotypes, body.rest_pose(len(seeds)))
    return posed, np.array([body_model.stature(r) for r in rest], dtype=np.float32)


def read_index(root: str | Path) -> dict[str, Any]:
    """Read and check ``index.json`` of a synthetic dataset directory."""
    path = Path(root) / INDEX_FILE
    if not path.is_file():
        raise ValueError(f"{root} is not a synthetic-human dataset: {path} is missing")
    index = json.loads(path.read_text())
    if index.get("format") != FORMAT or index.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: format {index.get('format')!r} version {index.get('format_version')!r}, "
            f"expected {FORMAT!r} version {FORMAT_VERSION}"
        )
    return index


class SyntheticHumans:
    """A generated synthetic-human dataset, read shard by shard (recently used shards stay cached).

    Args:
        root: directory written by ``ud2e.data.synth_store.generate_dataset``.
        cache_shards: how many shards to keep in memory (about 24 MB each at full resolution); training
            draws random pairs, so a cache that holds the whole training set avoids re-reading shards.
    """

    def __init__(self, root: str | Path, *, cache_shards: int = 32) -> None:
        self.root = Path(root)
        self.index = read_index(self.root)
        self.settings: dict[str, Any] = self.index["settings"]
        self.samples: list[dict[str, Any]] = self.index["samples"]
        self.resolution: str = self.settings["resolution"]
        self.pose_set: str = self.settings.get("poses", "standard")  # sets written before hard poses
        self.shard_size: int = self.settings["shard_size"]
        num_shards = -(-len(self.samples) // self.shard_size)
        missing = [s for s in range(num_shards) if not self._shard_path(s).is_file()]
        if missing:
            raise ValueError(
                f"{self.root}: {len(missing)} of {num_shards} shards are missing (first: "
                f"{self._shard_path(missing[0])}); run the same `ud2e synth` command again to finish it"
            )
        self._load_shard = functools.lru_cache(maxsize=cache_shards)(self._read_shard)

    @property
    def name(self) -> str:
        return f"synth:{self.root.name}"

    def __len__(self) -> int:
        return len(self.samples)

    def subject(self, i: int) -> int:
        """Person id of sample ``i``: every sample has its own body shape."""
        return self._check(i)

    def _check(self, i: int) -> int:
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range for {len(self)} samples")
        return i % len(self)

    def _shard_path(self, shard: int) -> Path:
        return self.root / SHARD_DIR / shard_name(shard)

    def _read_shard(self, shard: int) -> dict[str, np.ndarray]:
        with np.load(self._shard_path(shard)) as data:
            return {k: data[k] for k in data.files}

    def sample_arrays(self, i: int) -> dict[str, np.ndarray]:
        """Stored arrays of sample ``i``: ``verts``, ``faces``, ``stature`` and, at full resolution,
        ``vertex_map`` (13348,) full-resolution vertex -> decimated vertex."""
        i = self._check(i)
        shard, row = divmod(i, self.shard_size)
        data = self._load_shard(shard)
        if int(data["sample_index"][row]) != i:
            raise ValueError(f"{self._shard_path(shard)}: row {row} holds sample {data['sample_index'][row]}, not {i}")
        out = {"stature": np.asarray(data["stature"][row])}
        if self.resolution == "small":
            out["verts"], out["faces"] = data["verts"][row], data["faces"].astype(np.int64)
            return out
        v0, v1 = data["vert_offsets"][row], data["vert_offsets"][row + 1]
        f0, f1 = data["face_offsets"][row], data["face_offsets"][row + 1]
        out["verts"], out["faces"] = data["verts"][v0:v1], data["faces"][f0:f1].astype(np.int64)
        out["vertex_map"] = data["vertex_map"][row].astype(np.int64)
        return out

    def __getitem__(self, i: int) -> Shape:
        arrays = self.sample_arrays(i)
        gt_index = arrays.get("vertex_map", np.arange(len(arrays["verts"]), dtype=np.int64))
        return Shape(name=f"synth_{self._check(i):06d}", verts=arrays["verts"], faces=arrays["faces"], gt_index=gt_index)

    def full_resolution(self, i: int) -> Shape:
        """Sample ``i`` at full resolution (13348 vertices), regenerated from its seed with the full model.

        Builds anny's full model on first use (35-115 s once per machine). ``gt_index`` is ``arange(13348)``
        and ``decimated`` holds the stored mesh as a ``Decimation`` (full-resolution samples: the stored
        per-sample decimation; small ones: the small mesh with the shipped nearest-vertex map).
        """
        from ud2e.mesh.decimate import Decimation

        i = self._check(i)
        arrays = self.sample_arrays(i)
        full = body_model.load_body_model("full")
        posed, _ = pose_bodies(full, [self.samples[i]["seed"]], [record_is_hard(self.samples[i])])
        vertex_map = arrays.get("vertex_map", body_model.load_asset_maps()["full_to_small"])
        decimated = Decimation(arrays["verts"].astype(np.float64), arrays["faces"], vertex_map.astype(np.int64))
        return Shape(
            name=f"synth_{i:06d}_full",
            verts=posed[0],
            faces=full.faces,
            gt_index=np.arange(posed.shape[1], dtype=np.int64),
            decimated=decimated,
        )


def render_preview(dataset: SyntheticHumans, path: str | Path, rows: int = 4, cols: int = 6) -> Path:
    """Contact sheet of the first ``rows * cols`` bodies seen from the front, Lambert-shaded triangles.

    Args:
        dataset: the dataset to show.
        path: PNG file to write.
        rows: grid rows.
        cols: grid columns.

    Returns:
        The written path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    path = Path(path)
    fig, axes = plt.subplots(rows, cols, figsize=(2.0 * cols, 3.0 * rows), squeeze=False)
    light = np.array([0.3, 0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0])
    for k, ax in enumerate(axes.ravel()):
        ax.set_xlim(-0.95, 0.95)
        ax.set_ylim(-1.15, 1.15)
        ax.set_aspect("equal")
        ax.axis("off")
        if k >= len(dataset):
            continue
        shape, info = dataset[k], dataset.samples[k]
        tri = shape.verts[shape.faces].astype(np.float64)
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
        front = normal[:, 2] > 0  # back faces are hidden behind front faces of a closed body
        order = np.argsort(tri[front, :, 2].mean(axis=1))  # painter's algorithm: far (-z) first
        shade = np.clip(normal[front] @ light, 0.0, 1.0)[order]
        colors = plt.cm.bone(0.15 + 0.75 * shade)
        ax.add_collection(PolyCollection(tri[front][order][:, :, :2], facecolors=colors, edgecolors="none"))
        stature = float(dataset.sample_arrays(k)["stature"])
        pose = info.get("pose_kind", info["pose_mode"])
        ax.set_title(f"{k}: {info['sex'][0].upper()} {stature:.2f} m {pose}", fontsize=8)
    fig.suptitle(f"{dataset.name}: {len(dataset)} bodies, {dataset.resolution} resolution (front view)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
