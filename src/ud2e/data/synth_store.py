"""Generate a synthetic-human dataset on disk, resumably, in worker processes.

Layout of ``out_dir``: ``index.json`` (format version, settings, one record per sample: seed, phenotypes,
sex, pose mode and, for hard poses, ``pose_kind``), written first; ``shards/shard_00000.npz``... each
holding ``shard_size`` consecutive samples, written whole by one worker through a temporary file and
``os.replace``, so a shard on disk is always complete. Running the same command again after a kill
regenerates only the missing shards; the same settings give the same bytes. The settings include the pose
set (``poses``: "standard", "hard" or "mixed", see ``ud2e.data.synthetic``); an index written before pose
sets existed counts as "standard".

Shard arrays (``sample_index`` (S,), ``stature`` (S,) rest height in metres, and):
- ``resolution="full"``: the posed 13348-vertex body decimated with QEM per sample: ``verts`` (sum V, 3)
  float32, ``faces`` (sum F, 3) int16 (indices < 2757), ``vert_offsets``/``face_offsets`` (S + 1,) int64,
  ``vertex_map`` (S, 13348) int16, full-resolution vertex -> decimated vertex. About 93 KB per sample.
- ``resolution="small"``: the small model's meshes: ``verts`` (S, 2757, 3) float32, ``faces`` (5510, 3)
  int16 shared. About 33 KB per sample.
Full-resolution vertices are not stored: ``SyntheticHumans.full_resolution(i)`` regenerates them.

Shapes: see above; S = samples in the shard.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from ud2e.data import body_model
from ud2e.data.shards import npz_writer, remove_stale_temporaries, write_atomic
from ud2e.data.synthetic import (
    FORMAT,
    FORMAT_VERSION,
    GENERATOR_VERSION,
    INDEX_FILE,
    SHARD_DIR,
    TARGET_VERTS,
    SyntheticHumans,
    pose_bodies,
    record_is_hard,
    render_preview,
    sample_record,
    shard_name,
    validate_pose_set,
)

BATCH = 32  # bodies posed per anny call inside a shard (fixed, so that reruns give the same bytes)
PREVIEW_FILE = "preview.png"


def _settings(n: int, seed: int, resolution: str, shard_size: int, pose_set: str) -> dict[str, Any]:
    from ud2e.data.quiet_import import import_anny

    anny = import_anny()

    return {
        "n": n,
        "seed": seed,
        "resolution": resolution,
        "shard_size": shard_size,
        "poses": pose_set,
        "target_verts": TARGET_VERTS,
        "generator_version": GENERATOR_VERSION,
        "topology": body_model.TOPOLOGY,
        "anny_version": anny.__version__,
        "frame": "metres, Y up, facing +Z, +X body's left, centred at the vertex mean",
    }


def _validate_args(n: Any, seed: Any, workers: Any, resolution: Any, shard_size: Any, pose_set: Any) -> None:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
        raise ValueError(f"n must be a positive number of samples, got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1):
        raise ValueError(f"workers must be None or an int >= 1, got {workers!r}")
    if resolution not in ("full", "small"):
        raise ValueError(f"resolution must be 'full' or 'small', got {resolution!r}")
    if isinstance(shard_size, bool) or not isinstance(shard_size, (int, np.integer)) or shard_size <= 0:
        raise ValueError(f"shard_size must be a positive int, got {shard_size!r}")
    validate_pose_set(pose_set)


def _open_index(out: Path, settings: dict[str, Any]) -> dict[str, Any]:
    """Create ``index.json`` or check an existing one against this command's settings."""
    index_path = out / INDEX_FILE
    if index_path.is_file():
        index = json.loads(index_path.read_text())
        if index.get("format") != FORMAT or index.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"{index_path} has format {index.get('format')!r} version {index.get('format_version')!r}; "
                f"this generator writes {FORMAT!r} version {FORMAT_VERSION}: use a new --out directory"
            )
        old = {"poses": "standard", **index.get("settings", {})}  # indexes from before pose sets: standard
        diff = {k: (old.get(k), settings[k]) for k in settings if old.get(k) != settings[k]}
        if diff:
            details = ", ".join(f"{k}: existing {a!r} vs requested {b!r}" for k, (a, b) in diff.items())
            raise ValueError(f"{out} holds a dataset with other settings ({details}); use a new --out directory")
        return index
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out} exists, is not empty and has no {INDEX_FILE}: refusing to write a dataset there")
    out.mkdir(parents=True, exist_ok=True)
    samples = [sample_record(settings["seed"], i, settings["poses"]) for i in range(settings["n"])]
    index = {"format": FORMAT, "format_version": FORMAT_VERSION, "settings": settings, "samples": samples}
    write_atomic(index_path, lambda tmp: tmp.write_text(json.dumps(index) + "\n"))
    return index


def _shard_complete(path: Path, first: int, count: int) -> bool:
    try:
        with np.load(path) as data:
            return np.array_equal(data["sample_index"], np.arange(first, first + count))
    except Exception:  # a foreign or damaged file: regenerate it
        return False


def _decimated_shard(body: body_model.BodyModel, posed: np.ndarray) -> dict[str, np.ndarray]:
    from ud2e.mesh.decimate import decimate_mesh

    verts, faces, maps = [], [], []
    for v in posed:
        dec = decimate_mesh(v.astype(np.float64), body.faces, target_verts=TARGET_VERTS)
        verts.append(dec.verts.astype(np.float32))
        faces.append(dec.faces.astype(np.int16))
        maps.append(dec.vertex_map.astype(np.int16))
    return {
        "verts": np.concatenate(verts),
        "faces": np.concatenate(faces),
        "vert_offsets": np.cumsum([0] + [len(v) for v in verts]).astype(np.int64),
        "face_offsets": np.cumsum([0] + [len(f) for f in faces]).astype(np.int64),
        "vertex_map": np.stack(maps),
    }


def generate_shard(
    out_dir: str | Path, shard: int, seeds: list[int], first: int, resolution: str, hard: list[bool] | None = None
) -> int:
    """Generate and write one complete shard (the unit of work of a worker).

    Args:
        out_dir: dataset directory.
        shard: shard number.
        seeds: per-sample seeds of its samples, in order.
        first: index of its first sample.
        resolution: "full" or "small".
        hard: per sample, whether it takes a hard pose (from its record); None: none does.

    Returns:
        The number of samples written.
    """
    body = body_model.load_body_model(resolution)
    hard = [False] * len(seeds) if hard is None else hard
    posed, statures = [], []
    for start in range(0, len(seeds), BATCH):
        p, s = pose_bodies(body, seeds[start : start + BATCH], hard[start : start + BATCH])
        posed.append(p)
        statures.append(s)
    posed_all = np.concatenate(posed)
    if resolution == "small":
        arrays = {"verts": posed_all, "faces": body.faces.astype(np.int16)}
    else:
        arrays = _decimated_shard(body, posed_all)
    arrays["sample_index"] = np.arange(first, first + len(seeds), dtype=np.int64)
    arrays["stature"] = np.concatenate(statures)
    write_atomic(Path(out_dir) / SHARD_DIR / shard_name(shard), npz_writer(arrays))
    return len(seeds)


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def _run_task(task: tuple) -> int:
    return generate_shard(*task)


def generate_dataset(
    out_dir: str | Path,
    n: int,
    *,
    seed: int = 0,
    workers: int | None = None,
    resolution: str = "full",
    preview: bool = False,
    progress: bool = True,
    shard_size: int = 256,
    poses: str = "standard",
) -> dict[str, Any]:
    """Generate (or finish) a synthetic-human dataset.

    Args:
        out_dir: output directory; created, or resumed when it holds an index with the same settings.
        n: number of samples (> 0).
        seed: dataset seed; sample i uses ``sample_seed(seed, i)``.
        workers: worker processes (spawned, one torch thread each); None uses every core.
        resolution: "full" (13348-vertex bodies, QEM-decimated per sample to 2757 vertices) or "small"
            (the shipped 2757-vertex model, one topology).
        preview: also write ``preview.png``, a 4 x 6 contact sheet of the first bodies.
        progress: show a tqdm bar over samples.
        shard_size: samples per shard file.
        poses: the pose set: "standard" (the standard pose mix), "hard" (every body in a hard pose: arms
            up, crouch, kneel, sit, lie) or "mixed" (about ``synthetic.HARD_SHARE`` of them hard).

    Returns:
        Summary: out_dir, n, resolution, shards, generated_shards, seconds, samples_per_s, bytes,
        bytes_per_sample (and preview when written).
    """
    _validate_args(n, seed, workers, resolution, shard_size, poses)
    n, seed, shard_size = int(n), int(seed), int(shard_size)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir {out} exists and is not a directory")
    index = _open_index(out, _settings(n, seed, resolution, shard_size, poses))
    shard_dir = out / SHARD_DIR
    shard_dir.mkdir(exist_ok=True)
    remove_stale_temporaries(shard_dir)

    num_shards = -(-n // shard_size)
    seeds = [s["seed"] for s in index["samples"]]
    hard = [record_is_hard(s) for s in index["samples"]]
    tasks = []
    for shard in range(num_shards):
        first = shard * shard_size
        count = min(shard_size, n - first)
        if not _shard_complete(shard_dir / shard_name(shard), first, count):
            rows = slice(first, first + count)
            tasks.append((str(out), shard, seeds[rows], first, resolution, hard[rows]))
    done = n - sum(len(t[2]) for t in tasks)

    from tqdm import tqdm

    start = time.perf_counter()
    bar = tqdm(total=n, initial=done, unit="body", disable=not progress, desc=f"synth {resolution}")
    num_workers = min(workers or os.cpu_count() or 1, max(len(tasks), 1))
    if num_workers == 1:
        for task in tasks:
            bar.update(_run_task(task))
    else:
        context = multiprocessing.get_context("spawn")
        with context.Pool(num_workers, initializer=_init_worker) as pool:
            for count in pool.imap_unordered(_run_task, tasks):
                bar.update(count)
    bar.close()
    seconds = time.perf_counter() - start

    total_bytes = sum(p.stat().st_size for p in shard_dir.glob("shard_*.npz"))
    summary: dict[str, Any] = {
        "out_dir": str(out),
        "n": n,
        "resolution": resolution,
        "shards": num_shards,
        "generated_shards": len(tasks),
        "seconds": round(seconds, 2),
        "samples_per_s": round((n - done) / seconds, 1) if tasks and seconds > 0 else None,
        "bytes": total_bytes,
        "bytes_per_sample": total_bytes // n,
    }
    if preview:
        summary["preview"] = str(render_preview(SyntheticHumans(out), out / PREVIEW_FILE))
    return summary
