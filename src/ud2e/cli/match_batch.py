"""`ud2e match --pairs`: a resumable batch of pairs, with an index of what happened to each.

The pairs file has one `SOURCE TARGET` per line; a relative path is taken relative to the folder of the
pairs file (not the current folder), `#` starts a comment, blank lines are skipped, and a path with spaces
is quoted as in a shell. Pair k (in line order, counting pairs only) is written to OUT/kkkk.

OUT/index.tsv lists every pair: folder, source, target (absolute paths), line and status ("pending",
"matched", "done earlier", "failed: ...", "interrupted"); it is rewritten atomically after every pair. A
second run of the same command skips the pairs already done and matches the rest, so an interrupted or
partly failed batch is resumed by running it again.

"Done" is decided by content, not by names: each pair's report.json keeps a resume key ("resume": the SHA-1
of the source's, the target's, the checkpoint's and the template's bytes, and one of every option that
changes a written file: the matching options, --no-picture, --format, --npy). A folder holding the result
of the same source and target paths whose key differs (a mesh edited in place, a checkpoint retrained under
its old name, an option added) is matched again, its earlier files replaced as --overwrite replaces them
(only ud2e's own; anything else in the folder stays); so is a result of an older ud2e, which kept no key.
Each distinct file is read once a run. What does not change a written file is left out of the key (the
paths of the checkpoint and template, --workers, --threads, --device, --quiet). A folder holding anything
else (another pair's result, files that are no ud2e result) stops the batch before any work, unless
--overwrite, which redoes every pair (replacing only ud2e's own files).

`--workers N` matches N pairs at a time in N processes (the model loaded once in each, the threads shared out
between them); every pair's folder is what one process would write. `--shard K/N` takes the pairs K, K + N,
K + 2N, ... of the file (pair numbers, and so folder names, stay those of the whole file), so that N jobs of
a cluster's job array share one pairs file and one OUT; a shard keeps its own index, OUT/index.K-of-N.tsv.
K is 0-based; `--shard-from-env` reads K and N from a SLURM or SGE job array's variables instead, whether its
task ids start at 0, at 1 or elsewhere (`shard_from_env`).

Shapes: none.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shlex
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ud2e.cli.common import UsageError, print_warnings
from ud2e.outputs import OutputError, check_output_folder, describe_os_error

INDEX_NAME = "index.tsv"
INDEX_HEADER = ("folder", "source", "target", "line", "status")
RESUME_FIELD = "resume"  # the report.json section holding a pair's resume key
KEY_PARTS = {"source": "the source", "target": "the target", "checkpoint": "the checkpoint",
             "template": "the template", "options": "the options"}  # each part of the key, in words
NO_TEMPLATE = "none"  # the template part of the key of a direct match


def index_name(shard: tuple[int, int] | None) -> str:
    """OUT/index.tsv, or OUT/index.K-of-N.tsv for shard K of N."""
    return INDEX_NAME if shard is None else f"index.{shard[0]}-of-{shard[1]}.tsv"


def parse_shard(text: str) -> tuple[int, int]:
    """`K/N` (0 <= K < N) as (K, N); ValueError otherwise."""
    try:
        k, n = (int(part) for part in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard must be K/N, e.g. 0/4, got {text!r}") from None
    if not (n >= 1 and 0 <= k < n):
        raise ValueError(f"--shard K/N needs 0 <= K < N, got {text!r} (K is 0-based; for a job array's task id "
                         "that may start at 1, give --shard-from-env)")
    return k, n


def _array_integers(environ: Mapping[str, str], required: tuple[str, ...], optional: tuple[str, ...] = ()
                    ) -> dict[str, int]:
    """The job array variables `required` (all) and `optional` (those set) as integers; ValueError otherwise."""
    missing = [name for name in required if not environ.get(name, "").strip()]
    if missing:
        raise ValueError(f"--shard-from-env: {' and '.join(missing)} not set (is this a task of a job array?)")
    values = {}
    for name in (*required, *optional):
        text = environ.get(name, "").strip()
        if not text:
            continue
        try:
            values[name] = int(text)
        except ValueError:
            raise ValueError(f"--shard-from-env: {name} must be an integer, got {text!r} (is this a task of a job "
                             "array?)") from None
    return values


def _task_shard(task: int, first: int, step: int, count: int, last: int | None, names: str) -> tuple[int, int]:
    """Task id `task` of the array `first`, `first + step`, ... (`count` ids, the last `last` when known) as
    the 0-based shard (K, N); ValueError naming the variables (`names`) when they do not fit together."""
    if step < 1 or count < 1:
        raise ValueError(f"--shard-from-env: {names}: the array needs a step and a count of at least 1")
    if last is not None and first + (count - 1) * step != last:
        raise ValueError(f"--shard-from-env: {names}: {count} ids from {first} in steps of {step} do not end at "
                         f"{last}; an array of listed ids (--array=1,4,9) has no shard number: give --shard K/N")
    k, off = divmod(task - first, step)
    if off or not 0 <= k < count:
        raise ValueError(f"--shard-from-env: {names}: task id {task} is not one of the {count} ids from {first} in "
                         f"steps of {step}")
    return k, count


def shard_from_env(environ: Mapping[str, str]) -> tuple[int, int]:
    """The 0-based shard (K, N) of this task of a job array, from its scheduler's variables.

    SLURM: K = (SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN) / SLURM_ARRAY_TASK_STEP (1 when not set),
    N = SLURM_ARRAY_TASK_COUNT, checked against SLURM_ARRAY_TASK_MAX when set; so `--array=1-8` and
    `--array=0-7` alike give shards 0..7 of 8. SGE: K = (SGE_TASK_ID - SGE_TASK_FIRST) / SGE_TASK_STEPSIZE,
    N = (SGE_TASK_LAST - SGE_TASK_FIRST) // SGE_TASK_STEPSIZE + 1. PBS tells a task its index
    (PBS_ARRAY_INDEX) but not the array's size, so it takes `--shard K/N`.

    Raises:
        ValueError: no job array in `environ`, or its variables missing, not integers or inconsistent (an
            array of listed ids, a task id outside the range); one line naming them.
    """
    if environ.get("SLURM_ARRAY_TASK_ID", "").strip():
        names = ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_MIN", "SLURM_ARRAY_TASK_COUNT")
        v = _array_integers(environ, names, ("SLURM_ARRAY_TASK_MAX", "SLURM_ARRAY_TASK_STEP"))
        step = v.get("SLURM_ARRAY_TASK_STEP", 1)
        described = ", ".join(f"{name}={value}" for name, value in v.items())
        return _task_shard(v[names[0]], v[names[1]], step, v[names[2]], v.get("SLURM_ARRAY_TASK_MAX"), described)
    if environ.get("SGE_TASK_ID", "").strip():
        names = ("SGE_TASK_ID", "SGE_TASK_FIRST", "SGE_TASK_LAST")
        v = _array_integers(environ, names, ("SGE_TASK_STEPSIZE",))
        step = v.get("SGE_TASK_STEPSIZE", 1)
        described = ", ".join(f"{name}={value}" for name, value in v.items())
        if step < 1 or v[names[2]] < v[names[1]]:
            raise ValueError(f"--shard-from-env: {described}: the array needs a step of at least 1 and its last "
                             "id at or after its first")
        count = (v[names[2]] - v[names[1]]) // step + 1
        return _task_shard(v[names[0]], v[names[1]], step, count, None, described)
    pbs = next((name for name in ("PBS_ARRAY_INDEX", "PBS_ARRAYID") if environ.get(name, "").strip()), None)
    if pbs is not None:
        raise ValueError(f"--shard-from-env: PBS sets {pbs} but not the array's size; give --shard "
                         f"$(({pbs} - FIRST))/N instead (FIRST: the array's first index)")
    raise ValueError("--shard-from-env: no job array task in the environment (SLURM_ARRAY_TASK_ID or SGE_TASK_ID "
                     "not set); give --shard K/N, or run it as a task of a job array")


def file_sha1(path: str | os.PathLike[str]) -> str | None:
    """SHA-1 of a file's bytes (read in 1 MiB blocks); None when it cannot be read (the match then says why)."""
    digest = hashlib.sha1()
    try:
        with open(path, "rb") as stream:
            for block in iter(lambda: stream.read(1 << 20), b""):
                digest.update(block)
    except OSError:
        return None
    return digest.hexdigest()


def options_sha1(options, save_options: dict) -> str:
    """SHA-1 of every option that changes a pair's written files: the matching options (with --no-picture),
    --format and --npy. The template's path is left out (its bytes are a part of the key of their own)."""
    fields = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(options).items() if k != "template"}
    written = {"mesh_format": save_options.get("mesh_format"), "npy": bool(save_options.get("npy"))}
    text = json.dumps({"options": fields, "save": written}, sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()


@dataclass
class PairJob:
    """One pair of the batch and what happens to it."""

    folder: Path
    source: Path
    target: Path
    line: int
    status: str = "pending"
    key: dict[str, str | None] = field(default_factory=dict)  # the resume key (KEY_PARTS), kept in report.json
    reason: str = ""  # why a pair whose folder holds its earlier result is matched again


def read_pairs(path: str | os.PathLike[str]) -> list[tuple[Path, Path, int]]:
    """Parse a pairs file: one `SOURCE TARGET` per line, `#` comments and blank lines allowed.

    Paths are taken relative to the pairs file's folder unless absolute; quote a path with spaces.

    Returns:
        (source, target, line number) per pair, in file order.

    Raises:
        ValueError: unreadable file, a line that is not two paths (naming its line number), or no pairs.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"cannot read pairs file {path}: {err}") from None
    pairs = []
    for number, line in enumerate(lines, start=1):
        try:
            fields = shlex.split(line, comments=True)
        except ValueError as err:
            raise ValueError(f"{path}:{number}: malformed pairs line ({err}): {line.strip()!r}") from None
        if not fields:
            continue
        if len(fields) != 2:
            raise ValueError(f"{path}:{number}: expected 'SOURCE TARGET', got {len(fields)} fields: {line.strip()!r}")
        source, target = (Path(f) if Path(f).is_absolute() else path.parent / f for f in fields)
        pairs.append((source, target, number))
    if not pairs:
        raise ValueError(f"pairs file {path} lists no pairs")
    return pairs


def _same_pair(report: dict, job: PairJob) -> bool:
    return report.get("source") == str(job.source) and report.get("target") == str(job.target)


def _key_changes(report: dict, job: PairJob) -> str | None:
    """None when the earlier result's resume key is the job's; else why it is matched again ("" when a file
    of the job cannot be read: its match fails and says so)."""
    if any(value is None for value in job.key.values()):
        return ""
    earlier = report.get(RESUME_FIELD)
    if not isinstance(earlier, dict):
        return "the earlier result keeps no resume key (an older ud2e)"
    changed = [words for part, words in KEY_PARTS.items() if earlier.get(part) != job.key[part]]
    return f"{' and '.join(changed)} changed since the earlier result" if changed else None


def resume_key(job: PairJob, options, checkpoint: Path, digest: Callable[[Path], str | None],
               options_digest: str) -> dict[str, str | None]:
    """The resume key of a pair (KEY_PARTS): its files' SHA-1s by `digest` (None: unreadable), `options_digest`."""
    template = NO_TEMPLATE if options.template is None else digest(Path(os.path.abspath(options.template)))
    return {"source": digest(job.source), "target": digest(job.target), "checkpoint": digest(checkpoint),
            "template": template, "options": options_digest}


def plan_batch(out: Path, pairs: list[tuple[Path, Path, int]], options, checkpoint: Path, *,
               overwrite: bool, shard: tuple[int, int] | None = None, save_options: dict | None = None
               ) -> list[PairJob]:
    """Decide, before any work, what happens to every pair (of `shard`, if given); refuse a batch that would
    lose anything.

    A pair is "done earlier" when its folder holds the result of the same source and target whose resume key
    (report.json's "resume") is the pair's key now: the bytes of its files and checkpoint, and its options
    and `save_options`. Each distinct file is hashed once, here, before any match reads it: a file edited
    while the batch runs is matched again by the next run. A result of the same pair with another key is
    matched again (`PairJob.reason` says why).

    Raises:
        OutputError: OUT cannot be written, holds files that are no ud2e batch, or a pair's folder holds
            something other than that pair's result (without `overwrite`).
    """
    import functools

    from ud2e.match.files import earlier_report

    check_output_folder(out, overwrite=True, option="-o")
    digest = functools.cache(file_sha1)  # a batch names the same meshes and checkpoint many times
    checkpoint = Path(os.path.abspath(checkpoint))
    options_digest = options_sha1(options, save_options or {})
    is_batch = out.is_dir() and any(out.glob("index*.tsv"))
    if out.is_dir() and not overwrite and not is_batch and any(out.iterdir()):
        raise OutputError(f"-o {out} already holds files and no {INDEX_NAME} (not a ud2e batch); give --overwrite "
                          "to write the batch among them (nothing else is touched), or choose another folder")
    jobs = []
    k, n = shard or (0, 1)
    for index, (source, target, line) in list(enumerate(pairs))[k::n]:
        job = PairJob(out / f"{index:04d}", Path(os.path.abspath(source)), Path(os.path.abspath(target)), line)
        job.key = resume_key(job, options, checkpoint, digest, options_digest)
        if job.folder.exists() and not job.folder.is_dir():
            raise OutputError(f"{job.folder} (pair of line {line}) is a file, not a folder; move it away")
        if job.folder.is_dir() and any(job.folder.iterdir()) and not overwrite:
            report = earlier_report(job.folder)
            if report is None or not _same_pair(report, job):
                what = (f"the result of {report.get('source')} -> {report.get('target')}" if report is not None
                        else "files that are not a ud2e result")
                raise OutputError(f"{job.folder} (pair of line {line}) holds {what}; give --overwrite to redo every "
                                  "pair, or choose another -o")
            changes = _key_changes(report, job)
            if changes is None:
                job.status = "done earlier"
            else:
                job.reason = changes
        jobs.append(job)
    return jobs


def write_index(out: Path, jobs: list[PairJob], name: str = INDEX_NAME) -> None:
    """OUT/index.tsv (or a shard's `name`), atomically (a temporary file beside it, then renamed)."""
    rows = ["\t".join(INDEX_HEADER)]
    for job in jobs:
        status = " ".join(job.status.split())
        rows.append("\t".join((job.folder.name, str(job.source), str(job.target), str(job.line), status)))
    path = out / name
    tmp = out / f".{name}.{os.getpid()}.tmp"
    try:
        tmp.write_text("\n".join(rows) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"cannot write {path}: {describe_os_error(err)}") from None


def match_pair(matcher, job: PairJob, options, *, overwrite: bool, save_options: dict) -> dict:
    """Match and save one pair; what happened, as plain values: "status" ("matched" or "failed: ..."),
    "warnings", "chamfer" (of a match)."""
    try:
        result = matcher.match(job.source, job.target, options)
        result.report[RESUME_FIELD] = dict(job.key)  # what the next run compares (`plan_batch`)
        result.save(job.folder, overwrite=overwrite or job.folder.is_dir(), **save_options)
    except ValueError as err:
        message = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        return {"status": f"failed: {message}", "warnings": [], "chamfer": None}
    return {"status": "matched", "warnings": result.report["warnings"], "chamfer": result.report["chamfer"]}


_WORKER: dict = {}


BLAS_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _blas_threads(threads: int):
    """The BLAS thread variables set to `threads` for processes started inside (each worker gets its share of
    the cores for NumPy and SciPy too, not only for torch: without it, two workers on two cores each ran two
    BLAS threads and a batch of 10 FAUST pairs took 18 s against 20 s for one worker), then restored."""
    saved = {name: os.environ.get(name) for name in BLAS_THREAD_VARIABLES}
    os.environ.update({name: str(threads) for name in BLAS_THREAD_VARIABLES})
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _init_worker(checkpoint: str, device: str, threads: int, started) -> None:
    import signal

    import torch

    from ud2e.match.matcher import Matcher

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    torch.set_num_threads(threads)
    _WORKER.update(matcher=Matcher.from_checkpoint(checkpoint, device=device), started=started)


def _init_forked_worker(threads: int, started) -> None:
    """A worker forked from the main process: it inherits the imported modules and the loaded matcher (in
    `_WORKER`), so it starts at once; its BLAS, OpenMP and torch threads are set to its share."""
    import signal

    import threadpoolctl
    import torch

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    threadpoolctl.threadpool_limits(limits=threads)
    torch.set_num_threads(threads)
    _WORKER["started"] = started


def _can_fork(device: str) -> bool:
    """Fork where it is safe and cheap: Linux, on the CPU (CUDA does not survive a fork)."""
    import multiprocessing

    return sys.platform.startswith("linux") and device == "cpu" and "fork" in multiprocessing.get_all_start_methods()


def _worker_match(task: tuple) -> tuple[int, dict]:
    number, job, options, overwrite, save_options = task
    _WORKER["started"].put(number)
    return number, match_pair(_WORKER["matcher"], job, options, overwrite=overwrite, save_options=save_options)


def _outcomes(matcher, todo: list[tuple[int, PairJob]], options, *, overwrite: bool, save_options: dict,
              workers: int, checkpoint: Path | None, device: str, threads: int, interrupted: list):
    """(number, outcome) of every pair to do, as they finish: in this process, or in `workers` processes."""
    if workers <= 1 or len(todo) <= 1:
        for number, job in todo:
            interrupted[:] = [number]
            yield number, match_pair(matcher, job, options, overwrite=overwrite, save_options=save_options)
        interrupted.clear()
        return
    import multiprocessing

    forked = matcher is not None and _can_fork(device)
    context = multiprocessing.get_context("fork" if forked else "spawn")
    started = context.Queue()
    running: set[int] = set()
    finished: set[int] = set()
    if forked:  # the workers inherit this process's matcher: no imports, no checkpoint read per worker
        _WORKER["matcher"] = matcher
        pool = context.Pool(min(workers, len(todo)), initializer=_init_forked_worker, initargs=(threads, started))
    else:
        with _blas_threads(threads):  # spawned workers read these when NumPy's and SciPy's BLAS start
            pool = context.Pool(min(workers, len(todo)), initializer=_init_worker,
                                initargs=(str(checkpoint), device, threads, started))
    try:
        tasks = [(number, job, options, overwrite, save_options) for number, job in todo]
        for number, outcome in pool.imap_unordered(_worker_match, tasks):
            finished.add(number)
            yield number, outcome
        pool.close()
    except KeyboardInterrupt:
        while not started.empty():
            running.add(started.get())
        interrupted[:] = sorted(running - finished)
        raise
    finally:
        pool.terminate()
        pool.join()


def run_batch(matcher, jobs: list[PairJob], out: Path, options, *, overwrite: bool, quiet: bool,
              save_options: dict, workers: int = 1, checkpoint: Path | None = None, device: str = "cpu",
              threads: int = 1, index: str = INDEX_NAME) -> int:
    """Match every pair still to do, keeping OUT's index current; returns the exit code (0 or 2).

    With `workers` > 1 the pairs run in that many processes with `threads` threads each: on Linux and the CPU
    forked from this one, each inheriting `matcher`; elsewhere spawned, each with its own
    `Matcher.from_checkpoint(checkpoint)` on `device`.
    """
    from ud2e.outputs import STAGING_PREFIX

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create -o {out}: {describe_os_error(err)}") from None
    write_index(out, jobs, index)
    failed, earlier = [], 0
    todo = []
    for number, job in enumerate(jobs):
        if job.status == "done earlier":
            earlier += 1
            print(f"{job.folder}: done earlier, skipped")
        else:
            if job.reason:
                print(f"{job.folder}: {job.reason}; matching it again")
            todo.append((number, job))
    interrupted: list[int] = []
    started_at = time.time() - 1.0  # file times are at least this late for what this run writes
    try:
        for number, outcome in _outcomes(matcher, todo, options, overwrite=overwrite, save_options=save_options,
                                         workers=workers, checkpoint=checkpoint, device=device, threads=threads,
                                         interrupted=interrupted):
            job = jobs[number]
            name = f"pair {job.folder.name} (line {job.line})"
            job.status = outcome["status"]
            write_index(out, jobs, index)
            if job.status != "matched":
                print(f"ud2e match: error: {name}: {job.status[len('failed: '):]}", file=sys.stderr)
                failed.append(f"{job.folder.name} (line {job.line})")
                continue
            print_warnings("match", outcome["warnings"], quiet=quiet, prefix=f"{name}: ")
            chamfer = outcome["chamfer"]
            print(f"{job.folder}: chamfer {chamfer['before']:.4g} -> {chamfer['after']:.4g} ({chamfer['units']})")
    except KeyboardInterrupt:
        import shutil

        for number in interrupted:
            job = jobs[number]
            # a worker may have finished the pair (its folder renamed into place) as the main process stopped
            report = job.folder / "report.json"
            finished = report.is_file() and report.stat().st_mtime >= started_at
            job.status = "matched" if finished else "interrupted"
            # what a stopped worker was writing for this pair: ud2e's own staging folders, never finished
            for stray in (*out.glob(f"{STAGING_PREFIX}{job.folder.name}-*"), *job.folder.glob(f"{STAGING_PREFIX}*")):
                shutil.rmtree(stray, ignore_errors=True)
        write_index(out, jobs, index)
        raise
    done = len(jobs) - len(failed)
    again = f" ({earlier} done earlier)" if earlier else ""
    if failed:
        raise UsageError(f"{done} of {len(jobs)} pairs matched{again}; failed: {', '.join(failed)}; "
                         f"run the same command again to retry them (see {out / index})")
    print(f"{done} of {len(jobs)} pairs matched{again} into {out}; index: {out / index}")
    return 0
