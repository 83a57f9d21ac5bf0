"""`ud2e match --pairs`: a resumable batch of pairs, with an index of what happened to each.

The pairs file has one `SOURCE TARGET` per line; a relative path is taken relative to the folder of the
pairs file (not the current folder), `#` starts a comment, blank lines are skipped, and a path with spaces
is quoted as in a shell. Pair k (in line order, counting pairs only) is written to OUT/kkkk.

OUT/index.tsv lists every pair: folder, source, target (absolute paths), line and status ("pending",
"matched", "done earlier", "failed: ...", "interrupted"); it is rewritten atomically after every pair. A
second run of the same command skips the pairs already done (a folder holding the result of the same
source, target, options and checkpoint) and matches the rest, so an interrupted or partly failed batch is
resumed by running it again. A folder holding anything else stops the batch before any work, unless
--overwrite, which redoes every pair (replacing only ud2e's own files).

Shapes: none.
"""

from __future__ import annotations

import os
import shlex
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from ud2e.cli.common import UsageError, print_warnings
from ud2e.outputs import OutputError, check_output_folder, describe_os_error

INDEX_NAME = "index.tsv"
INDEX_HEADER = ("folder", "source", "target", "line", "status")


@dataclass
class PairJob:
    """One pair of the batch and what happens to it."""

    folder: Path
    source: Path
    target: Path
    line: int
    status: str = "pending"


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


def _comparable(options: dict) -> dict:
    return {k: v for k, v in options.items() if k != "picture"}  # the picture does not change the result


def _same_job(report: dict, job: PairJob, options, checkpoint: Path) -> bool:
    from ud2e.match.options import MatchOptions

    mine = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(options).items()}
    theirs = {**asdict(MatchOptions()), **report.get("options", {})}
    return (report.get("source") == str(job.source) and report.get("target") == str(job.target)
            and _comparable(theirs) == _comparable(mine)
            and report.get("checkpoint", {}).get("path") == str(checkpoint))


def plan_batch(out: Path, pairs: list[tuple[Path, Path, int]], options, checkpoint: Path, *,
               overwrite: bool) -> list[PairJob]:
    """Decide, before any work, what happens to every pair; refuse a batch that would lose anything.

    Raises:
        OutputError: OUT cannot be written, holds files that are no ud2e batch, or a pair's folder holds
            something other than that pair's result (without `overwrite`).
    """
    from ud2e.match.files import earlier_report

    check_output_folder(out, overwrite=True, option="-o")
    if out.is_dir() and not overwrite and not (out / INDEX_NAME).is_file() and any(out.iterdir()):
        raise OutputError(f"-o {out} already holds files and no {INDEX_NAME} (not a ud2e batch); give --overwrite "
                          "to write the batch among them (nothing else is touched), or choose another folder")
    jobs = []
    for index, (source, target, line) in enumerate(pairs):
        job = PairJob(out / f"{index:04d}", Path(os.path.abspath(source)), Path(os.path.abspath(target)), line)
        if job.folder.exists() and not job.folder.is_dir():
            raise OutputError(f"{job.folder} (pair of line {line}) is a file, not a folder; move it away")
        if job.folder.is_dir() and any(job.folder.iterdir()):
            report = earlier_report(job.folder)
            if report is not None and _same_job(report, job, options, checkpoint) and not overwrite:
                job.status = "done earlier"
            elif not overwrite:
                what = (f"the result of {report.get('source')} -> {report.get('target')} with other options or "
                        "checkpoint" if report is not None else "files that are not a ud2e result")
                raise OutputError(f"{job.folder} (pair of line {line}) holds {what}; give --overwrite to redo every "
                                  "pair, or choose another -o")
        jobs.append(job)
    return jobs


def write_index(out: Path, jobs: list[PairJob]) -> None:
    """OUT/index.tsv, atomically (a temporary file beside it, then renamed)."""
    rows = ["\t".join(INDEX_HEADER)]
    for job in jobs:
        status = " ".join(job.status.split())
        rows.append("\t".join((job.folder.name, str(job.source), str(job.target), str(job.line), status)))
    path = out / INDEX_NAME
    tmp = out / f".{INDEX_NAME}.{os.getpid()}.tmp"
    try:
        tmp.write_text("\n".join(rows) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"cannot write {path}: {describe_os_error(err)}") from None


def run_batch(matcher, jobs: list[PairJob], out: Path, options, *, overwrite: bool, quiet: bool,
              save_options: dict) -> int:
    """Match every pair still to do, keeping OUT/index.tsv current; returns the exit code (0 or 2)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create -o {out}: {describe_os_error(err)}") from None
    write_index(out, jobs)
    failed, earlier = [], 0
    for job in jobs:
        name = f"pair {job.folder.name} (line {job.line})"
        if job.status == "done earlier":
            earlier += 1
            print(f"{job.folder}: done earlier, skipped")
            continue
        try:
            result = matcher.match(job.source, job.target, options)
            print_warnings("match", result.report["warnings"], quiet=quiet, prefix=f"{name}: ")
            result.save(job.folder, overwrite=overwrite or job.folder.is_dir(), **save_options)
        except ValueError as err:
            message = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            print(f"ud2e match: error: {name}: {message}", file=sys.stderr)
            failed.append(f"{job.folder.name} (line {job.line})")
            job.status = f"failed: {message}"
            write_index(out, jobs)
            continue
        except KeyboardInterrupt:
            job.status = "interrupted"
            write_index(out, jobs)
            raise
        job.status = "matched"
        write_index(out, jobs)
        chamfer = result.report["chamfer"]
        print(f"{job.folder}: chamfer {chamfer['before']:.4g} -> {chamfer['after']:.4g} ({chamfer['units']})")
    done = len(jobs) - len(failed)
    again = f" ({earlier} done earlier)" if earlier else ""
    if failed:
        raise UsageError(f"{done} of {len(jobs)} pairs matched{again}; failed: {', '.join(failed)}; "
                         f"run the same command again to retry them (see {out / INDEX_NAME})")
    print(f"{done} of {len(jobs)} pairs matched{again} into {out}; index: {out / INDEX_NAME}")
    return 0
