"""Teacher maps for self-training: `ud2e match`'s maps of training pairs, in a resumable sharded cache.

`ud2e teach` runs what `ud2e match` runs (`ud2e.match.matcher.Matcher.match`: candidates of both seeds, the
network's deformation and the identity, screened, the best routed with anchored ZoomOut and the ARAP refit,
and the judge's pick) on seeded random pairs of training shapes, which needs no ground truth, and stores per
pair the map both ways with the evidence of how far to trust it. Training bodies are canonical by
construction (metres, Y up, facing +Z), so the pairs are matched in their given frame (`--frame given`) and
units. `TeacherCache` reads it back as goals of the correspondence term (`ud2e.train.goals`), kept only where
the map agrees with itself and the route would not doubt it (`TeacherFilter`).

Layout of a cache folder: ``index.json`` (format, settings: the checkpoint's sha256, the dataset's name and
size, the route's settings, the pair seed; the pairs), written first; ``shards/teacher_00000.npz``... with
``shard_size`` consecutive pairs each, written whole by one worker (`ud2e.data.shards`), so a killed run
resumes by making only the missing shards. Shard arrays, S pairs:
- ``pair_index`` (S,), ``pairs`` (S, 2) dataset indices (source, target);
- ``forward`` (sum V_s,) int16 the match's target vertex of every source vertex (`MatchResult.correspondence`),
  ``forward_offsets`` (S + 1,);
- ``backward`` (sum V_t,) int16 the source vertex whose refitted deformed position is nearest every target
  vertex (`MatchResult.target_to_source`), ``backward_offsets`` (S + 1,);
- ``forward_cycle`` (sum V_s,) float16: metres from a source vertex to where s -> t -> s brings it back;
  ``backward_cycle`` (sum V_t,) the same for t -> s -> t;
- ``orientation`` (S,) the kept map's orientation score (`ud2e.mesh.map_orientation`, the patch-based score of
  the report's "spectral" section), ``map_gap`` (S,) the refitted deformation's mean distance to its mapped
  vertices (m, the report's "fit" section), both NaN where the route did not run; ``seconds`` (S,).

Format versions: 1, the route alone after the network (`ud2e.core.route.refine_route`, one seed) scored by the
former per-triangle orientation score; 2, `Matcher.match` (candidates, judge, route) and the patch-based
score. A cache of another version is refused (`read_index`), never mixed with this one's maps.

Shapes: see above; indices refer to the training meshes (`ud2e.train.pair_stream.training_mesh`).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from ud2e.config import TrainConfig
from ud2e.core import route
from ud2e.data.shards import npz_writer, remove_stale_temporaries, write_atomic
from ud2e.train.goals import PairGoals

FORMAT = "ud2e-teacher"
FORMAT_VERSION = 2
VERSIONS = {1: "the route alone after the network (refine_route), the former per-triangle orientation score",
            2: "ud2e match's candidates, judge and route (Matcher.match), the patch-based orientation score"}
INDEX_FILE = "index.json"
SHARD_DIR = "shards"


def route_default(name: str):
    """A dataclass field whose default is `ud2e.core.route`'s constant `name`, read when the object is made:
    the teacher's route settings follow `ud2e match`'s defaults and cannot drift from them."""
    return field(default_factory=lambda: getattr(route, name))


@dataclass(frozen=True)
class TeacherSettings:
    """How teacher maps are made.

    Attributes:
        pairs: ordered pairs of distinct training shapes, drawn with `seed`.
        seed: seeds the pairs and every shape's randomized hierarchy.
        spectral_k, spectral_samples: the route's ZoomOut (`MatchOptions.spectral_k`, `spectral_samples`);
            default `ud2e match`'s (`ud2e.core.route.DEFAULT_SPECTRAL_K`, `DEFAULT_SPECTRAL_SAMPLES`).
        shard_size: pairs per shard file (the unit of work of a worker).
    """

    pairs: int = 2000
    seed: int = 0
    spectral_k: int = route_default("DEFAULT_SPECTRAL_K")
    spectral_samples: int = route_default("DEFAULT_SPECTRAL_SAMPLES")
    shard_size: int = 25

    def __post_init__(self) -> None:
        for name in ("pairs", "spectral_k", "spectral_samples", "shard_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.spectral_samples < self.spectral_k:
            raise ValueError(f"spectral_samples ({self.spectral_samples}) must be >= spectral_k ({self.spectral_k})")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")


@dataclass(frozen=True)
class TeacherFilter:
    """Which of a teacher's goals the correspondence term keeps. The defaults are `TrainConfig`'s
    (`teacher_cycle_tolerance`, `teacher_min_orientation`), so a run and a filter made alone agree.

    Attributes:
        cycle_tolerance: metres; a vertex whose round trip (s -> t by the match, back by the refitted
            deformation) lands farther than this from itself gets no goal.
        min_orientation: a pair whose map keeps the surface's orientation worse than this score gets no goals;
            None: the route's doubt threshold (`ud2e.core.route.ORIENTATION_DOUBT`, read when the filter is
            made): the teacher keeps the maps whose orientation `ud2e match` would not doubt.

    Why the doubt threshold: the orientation score is the patch-based one (`ud2e.mesh.map_orientation`), on which
    right maps of synthetic bodies in hard poses score 0.65-1.0 and wrong ones below 0.5 (the calibration of
    ORIENTATION_DOUBT). The former default, 0.5, was chosen on the former per-triangle score, where 0.6 kept
    only 15% of the synthetic pairs: on 925 pairs of synthetic training bodies scored against their ground
    truth (`benchmarks/teacher_filters.py`, a version-1 cache), unfiltered, 10.1% of the goals were more than
    10 cm off (mean 6.3 cm); 3 cm and 0.5 kept 54% of the goals with 1.4% that far off (mean 2.5 cm). The
    cycle tolerance still rests on that measurement.
    """

    cycle_tolerance: float = TrainConfig.teacher_cycle_tolerance
    min_orientation: float | None = TrainConfig.teacher_min_orientation

    def __post_init__(self) -> None:
        if self.min_orientation is None:
            object.__setattr__(self, "min_orientation", float(route.ORIENTATION_DOUBT))
        if not (np.isfinite(self.cycle_tolerance) and self.cycle_tolerance >= 0):
            raise ValueError(f"cycle_tolerance must be a finite number >= 0, got {self.cycle_tolerance!r}")
        if not np.isfinite(self.min_orientation):
            raise ValueError(f"min_orientation must be finite, got {self.min_orientation!r}")

    @classmethod
    def from_train(cls, train: TrainConfig) -> TeacherFilter:
        """The filter a run's `TrainConfig` names."""
        return cls(train.teacher_cycle_tolerance, train.teacher_min_orientation)


def select_pairs(num_shapes: int, count: int, seed: int) -> np.ndarray:
    """(count, 2) distinct ordered pairs of distinct shapes among `num_shapes`, seeded."""
    if num_shapes < 2:
        raise ValueError(f"teacher pairs need at least 2 shapes, got {num_shapes}")
    possible = num_shapes * (num_shapes - 1)
    if count > possible:
        raise ValueError(f"{count} pairs asked of {num_shapes} shapes, which have {possible} ordered pairs")
    rng = np.random.default_rng([seed, 40503])
    chosen: dict[tuple[int, int], None] = {}
    while len(chosen) < count:
        a, b = rng.choice(num_shapes, size=2, replace=False)
        chosen.setdefault((int(a), int(b)))
    return np.array(list(chosen), dtype=np.int64).reshape(-1, 2)


def file_sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@runtime_checkable
class PairMatcher(Protocol):
    """What the teacher asks of a matcher: `ud2e.match.matcher.Matcher.match`, whose result has the maps both
    ways (`correspondence`, `target_to_source`) and the `report`."""

    def match(self, source: Any, target: Any, options: Any) -> Any: ...


def new_matcher(model, config) -> PairMatcher:
    """`ud2e match`'s matcher around a loaded network (its weights stay fixed; on the CPU)."""
    from ud2e.match.matcher import Matcher

    return Matcher(model, config)


def teach_pair(matcher: PairMatcher, src_mesh: tuple[np.ndarray, np.ndarray],
               tgt_mesh: tuple[np.ndarray, np.ndarray], settings: TeacherSettings, seed: int) -> dict[str, Any]:
    """`ud2e match`'s map of one pair of training meshes, both ways, and how far it agrees with itself.

    The pair is matched as `ud2e match --frame given --units m` matches it (training bodies are canonical by
    construction; both seeds are still judged), with the settings' ZoomOut and `seed` for both hierarchies.

    Args:
        matcher: the network and its run config (`new_matcher`).
        src_mesh, tgt_mesh: (verts, faces) training meshes, metres.
        settings: the route's settings.
        seed: seeds both hierarchies (`MatchOptions.seed`).

    Returns:
        "forward", "backward", "forward_cycle", "backward_cycle" arrays and "orientation", "map_gap" (NaN
        without a route), "seconds".
    """
    from ud2e.match.options import MatchOptions

    clock = time.perf_counter()
    options = MatchOptions(picture=False, units="m", frame="given", seed=seed, spectral_k=settings.spectral_k,
                           spectral_samples=settings.spectral_samples)
    result = matcher.match(src_mesh, tgt_mesh, options)
    src_verts, tgt_verts = (np.asarray(mesh[0], dtype=np.float64) for mesh in (src_mesh, tgt_mesh))
    forward, backward = result.correspondence, result.target_to_source
    if len(forward) != len(src_verts) or len(backward) != len(tgt_verts):
        raise ValueError(f"the match changed the training meshes' vertex counts ({len(src_verts)}, "
                         f"{len(tgt_verts)} -> {len(forward)}, {len(backward)}): their maps would not index them")
    score = result.report.get("spectral", {}).get("orientation_score")  # absent: no route (no eigenbasis)
    gap = result.report.get("fit", {}).get("map_gap_after")
    return {
        "forward": forward,
        "backward": backward,
        "forward_cycle": np.linalg.norm(src_verts - src_verts[backward[forward]], axis=1),
        "backward_cycle": np.linalg.norm(tgt_verts - tgt_verts[forward[backward]], axis=1),
        "orientation": np.nan if score is None else float(score),
        "map_gap": np.nan if gap is None else float(gap),
        "seconds": time.perf_counter() - clock,
    }


def shard_name(shard: int) -> str:
    return f"teacher_{shard:05d}.npz"


def _pack(results: list[dict[str, Any]], pairs: np.ndarray, first: int) -> dict[str, np.ndarray]:
    def offsets(key):
        return np.cumsum([0] + [len(r[key]) for r in results]).astype(np.int64)

    return {
        "pair_index": np.arange(first, first + len(results), dtype=np.int64),
        "pairs": pairs.astype(np.int64),
        "forward": np.concatenate([r["forward"] for r in results]).astype(np.int16),
        "forward_offsets": offsets("forward"),
        "backward": np.concatenate([r["backward"] for r in results]).astype(np.int16),
        "backward_offsets": offsets("backward"),
        "forward_cycle": np.concatenate([r["forward_cycle"] for r in results]).astype(np.float16),
        "backward_cycle": np.concatenate([r["backward_cycle"] for r in results]).astype(np.float16),
        "orientation": np.array([r["orientation"] for r in results], dtype=np.float32),
        "map_gap": np.array([r["map_gap"] for r in results], dtype=np.float32),
        "seconds": np.array([r["seconds"] for r in results], dtype=np.float32),
    }


# ------------------------------------------------------------------------------------------------ generation

_WORKER: dict[str, Any] = {}


def _init_worker(checkpoint: str, data_spec: str, threads: int) -> None:
    import functools

    import torch

    from ud2e.core.checkpoint import load_model
    from ud2e.data.spec import open_dataset
    from ud2e.train.pair_stream import training_mesh

    torch.set_num_threads(threads)
    model, config = load_model(checkpoint)
    dataset = open_dataset(data_spec)
    scale = float(getattr(dataset, "scale_to_metres", 1.0) or 1.0)

    @functools.lru_cache(maxsize=256)
    def mesh(index: int) -> tuple[np.ndarray, np.ndarray]:
        return training_mesh(dataset[index], config.geometry, scale)

    # one matcher per worker: its bounded shape cache keeps a shape's preparation and bases for the worker's
    # next pairs that share the shape (the same maps as without it)
    _WORKER.update(matcher=new_matcher(model, config), mesh=mesh)


def _make_shard(task: tuple[str, int, np.ndarray, int, dict]) -> int:
    import torch

    out, shard, pairs, first, settings = task
    settings = TeacherSettings(**settings)
    mesh = _WORKER["mesh"]
    results = []
    with torch.no_grad():
        for k, (s, t) in enumerate(pairs):
            results.append(teach_pair(_WORKER["matcher"], mesh(int(s)), mesh(int(t)), settings,
                                      seed=settings.seed * 1_000_003 + first + k))
    write_atomic(Path(out) / SHARD_DIR / shard_name(shard), npz_writer(_pack(results, pairs, first)))
    return len(pairs)


def _shard_complete(path: Path, first: int, count: int) -> bool:
    try:
        with np.load(path) as data:
            return np.array_equal(data["pair_index"], np.arange(first, first + count))
    except Exception:  # a foreign or damaged file: make it again
        return False


def _open_index(out: Path, settings: dict[str, Any], pairs: np.ndarray) -> dict[str, Any]:
    index_path = out / INDEX_FILE
    if index_path.is_file():
        index = read_index(out)
        old = index["settings"]
        diff = {k: (old.get(k), settings[k]) for k in settings if old.get(k) != settings[k]}
        if diff:
            details = ", ".join(f"{k}: existing {a!r} vs requested {b!r}" for k, (a, b) in diff.items())
            raise ValueError(f"{out} holds teacher maps made with other settings ({details}); use a new --out")
        return index
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out} exists, is not empty and has no {INDEX_FILE}: refusing to write a cache there")
    out.mkdir(parents=True, exist_ok=True)
    index = {"format": FORMAT, "format_version": FORMAT_VERSION, "settings": settings, "pairs": pairs.tolist()}
    write_atomic(index_path, lambda tmp: tmp.write_text(json.dumps(index) + "\n"))
    return index


def generate_teacher(out_dir: str | Path, checkpoint: str | Path, data_spec: str, num_shapes: int,
                     settings: TeacherSettings, *, workers: int = 1, progress: bool = True) -> dict[str, Any]:
    """Make (or finish) a teacher cache: the default route on `settings.pairs` seeded pairs of training shapes.

    Args:
        out_dir: the cache folder; created, or resumed when it holds an index with the same settings.
        checkpoint: the network that seeds the route (the bundled model, or the last round's).
        data_spec: the training dataset's spec (`ud2e.data.spec.open_dataset`), re-opened in every worker.
        num_shapes: how many of its first shapes are training shapes (pairs are drawn among them).
        settings: pairs, seed, route settings, shard size.
        workers: processes (spawned; one torch thread each).
        progress: show a progress bar over pairs.

    Returns:
        Summary: out_dir, pairs, shards, generated_shards, seconds, pairs_per_s.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir {out} exists and is not a directory")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    pairs = select_pairs(num_shapes, settings.pairs, settings.seed)
    meta = {**asdict(settings), "checkpoint_sha256": file_sha256(checkpoint), "data": data_spec,
            "num_shapes": num_shapes}
    _open_index(out, meta, pairs)
    shard_dir = out / SHARD_DIR
    shard_dir.mkdir(exist_ok=True)
    remove_stale_temporaries(shard_dir)
    tasks = []
    for shard in range(-(-len(pairs) // settings.shard_size)):
        first = shard * settings.shard_size
        chunk = pairs[first:first + settings.shard_size]
        if not _shard_complete(shard_dir / shard_name(shard), first, len(chunk)):
            tasks.append((str(out), shard, chunk, first, asdict(settings)))
    done = len(pairs) - sum(len(t[2]) for t in tasks)

    from tqdm import tqdm

    start = time.perf_counter()
    bar = tqdm(total=len(pairs), initial=done, unit="pair", disable=not progress, desc="teach")
    init = (str(checkpoint), data_spec, 1)
    if workers == 1 or len(tasks) <= 1:
        _init_worker(*init)
        for task in tasks:
            bar.update(_make_shard(task))
    else:
        context = multiprocessing.get_context("spawn")
        with context.Pool(min(workers, len(tasks)), initializer=_init_worker, initargs=init) as pool:
            for count in pool.imap_unordered(_make_shard, tasks):
                bar.update(count)
    bar.close()
    seconds = time.perf_counter() - start
    made = len(pairs) - done
    return {"out_dir": str(out), "pairs": len(pairs), "shards": -(-len(pairs) // settings.shard_size),
            "generated_shards": len(tasks), "seconds": round(seconds, 1),
            "pairs_per_s": round(made / seconds, 3) if made and seconds > 0 else None}


# ------------------------------------------------------------------------------------------------ reading

def read_index(root: str | Path) -> dict[str, Any]:
    path = Path(root) / INDEX_FILE
    if not path.is_file():
        raise ValueError(f"{root} is not a teacher cache: {path} is missing (make one with ud2e teach)")
    index = json.loads(path.read_text())
    if index.get("format") != FORMAT:
        raise ValueError(f"{path}: format {index.get('format')!r}, expected {FORMAT!r}")
    version = index.get("format_version")
    if version != FORMAT_VERSION:
        made = f" ({VERSIONS[version]})" if isinstance(version, int) and version in VERSIONS else ""
        raise ValueError(f"{root} holds teacher maps of format version {version!r}{made}; this ud2e makes and "
                         f"reads version {FORMAT_VERSION} ({VERSIONS[FORMAT_VERSION]}), and never mixes the two: "
                         "make the cache again with ud2e teach into a new --out")
    return index


class CachedPair(NamedTuple):
    """One pair of a teacher cache as stored (see the module docstring: int16 maps, float16 round trips)."""

    pair: tuple[int, int]
    forward: np.ndarray
    forward_cycle: np.ndarray
    backward: np.ndarray
    backward_cycle: np.ndarray
    orientation: float
    map_gap: float


def read_pairs(root: str | Path, *, complete: bool = True) -> Iterator[CachedPair]:
    """Every pair of a teacher cache, shard by shard; `complete=False` skips missing shards (a cache still
    being made) instead of raising."""
    root = Path(root)
    index = read_index(root)
    shard_size = index["settings"]["shard_size"]
    for shard in range(-(-len(index["pairs"]) // shard_size)):
        path = root / SHARD_DIR / shard_name(shard)
        if not path.is_file():
            if not complete:
                continue
            raise ValueError(f"{root}: shard {path.name} is missing; run the same ud2e teach command again "
                             "to finish the cache")
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        fo, bo = arrays["forward_offsets"], arrays["backward_offsets"]
        for row, (s, t) in enumerate(arrays["pairs"]):
            f, b = slice(fo[row], fo[row + 1]), slice(bo[row], bo[row + 1])
            yield CachedPair((int(s), int(t)), arrays["forward"][f], arrays["forward_cycle"][f], arrays["backward"][b],
                             arrays["backward_cycle"][b], float(arrays["orientation"][row]),
                             float(arrays["map_gap"][row]))


class TeacherCache:
    """A finished teacher cache as a goal source (`ud2e.train.goals.GoalSource`) for the correspondence term.

    Every shard is read on construction and kept as stored (about 22 KB a pair). `pairs` lists the pairs that pass the filter's
    orientation test, both ways round (the maps are stored both ways); `goals` gives a pair's maps with weight
    1 where the round trip agrees within the filter's tolerance, else 0.

    Args:
        roots: one or more cache folders (e.g. the rounds so far; a pair in several takes the last one's maps).
        filter: which goals to keep (None: `TeacherFilter()`, the defaults).
    """

    def __init__(self, roots: str | Path | list, filter: TeacherFilter | None = None) -> None:
        filter = TeacherFilter() if filter is None else filter
        self.filter = filter
        self._maps: dict[tuple[int, int], tuple] = {}
        self.stats = {"pairs": 0, "kept_pairs": 0}
        self.num_shapes = None
        for root in [roots] if isinstance(roots, (str, os.PathLike)) else roots:
            self._read(Path(root))
        kept = [pair for pair, entry in self._maps.items() if entry[4] >= filter.min_orientation]
        self.pairs = np.array(sorted(kept), dtype=np.int64).reshape(-1, 2)
        self.stats["kept_pairs"] = len(self.pairs) // 2
        if not len(self.pairs):
            raise ValueError(f"no teacher pair passes the filter (orientation >= {filter.min_orientation}) "
                             f"among {self.stats['pairs']} pairs")

    def _read(self, root: Path) -> None:
        settings = read_index(root)["settings"]
        if self.num_shapes not in (None, settings["num_shapes"]):
            raise ValueError(f"{root} was made on {settings['num_shapes']} shapes, an earlier cache on "
                             f"{self.num_shapes}")
        self.num_shapes = settings["num_shapes"]
        for pair in read_pairs(root):
            s, t = pair.pair
            if (s, t) not in self._maps:
                self.stats["pairs"] += 1
            score = -1.0 if np.isnan(pair.orientation) else pair.orientation
            self._maps[(s, t)] = (pair.forward, pair.forward_cycle, pair.backward, pair.backward_cycle, score)
            self._maps[(t, s)] = (pair.backward, pair.backward_cycle, pair.forward, pair.forward_cycle, score)

    def goals(self, source: int, target: int) -> PairGoals | None:
        entry = self._maps.get((int(source), int(target)))
        if entry is None:
            return None
        forward, f_cycle, backward, b_cycle, score = entry  # as stored: int16 and float16, converted here
        forward, backward = forward.astype(np.int64), backward.astype(np.int64)
        if score < self.filter.min_orientation:
            return PairGoals(forward, np.zeros(len(forward), np.float32), backward, np.zeros(len(backward), np.float32))
        tol = self.filter.cycle_tolerance
        return PairGoals(forward, (f_cycle <= tol).astype(np.float32), backward, (b_cycle <= tol).astype(np.float32))
