"""Output folders that never lose anything: checked before the work, written whole, errors naming the user's path.

Rules every command's result folder follows:

- a folder that does not exist is written as a hidden sibling and renamed into place when complete, so it
  either does not exist or is complete (and no half folder is left behind on failure);
- an existing folder must be empty, or `overwrite=True`; the files are then staged in a hidden folder
  inside it and moved over the old ones one by one (so mount points and folders the user may only write
  into work). Only files the tool writes are ever replaced or removed: the earlier result's own files that
  the new one does not write again (listed in `owned`) are removed, and every other file is left alone;
- before any computation `check_output_folder` says whether the folder can be written (a file in the way,
  no permission, a read-only filesystem), creating nothing;
- every OS error becomes an `OutputError` naming the folder the user gave, never a temporary path;
- folders are created with the user's umask (normal permissions, not 0700).

Shapes: none.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

__all__ = [
    "OutputError", "check_output_folder", "describe_os_error", "nearest_existing", "output_errors", "write_folder",
]

STAGING_PREFIX = ".ud2e-tmp-"


class OutputError(ValueError):
    """An output location that cannot be written; one line naming the user's path."""


def describe_os_error(err: OSError) -> str:
    """The reason of an OS error in words ("Read-only file system"), without the path it names."""
    if err.errno is not None and err.strerror:
        return err.strerror
    return str(err) or type(err).__name__


@contextlib.contextmanager
def output_errors(folder: str | os.PathLike[str]) -> Iterator[None]:
    """Turn an OS error raised inside into an `OutputError` naming `folder` (not a temporary file)."""
    try:
        yield
    except OSError as err:
        raise OutputError(f"cannot write {folder}: {describe_os_error(err)}") from None


def nearest_existing(path: Path) -> Path:
    """`path` itself when it exists, else its nearest existing ancestor."""
    path = Path(os.path.abspath(path))
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _probe(folder: Path, label: Path) -> None:
    """Create and remove a hidden folder in `folder`: fails exactly when nothing can be written there."""
    probe = folder / f"{STAGING_PREFIX}probe-{secrets.token_hex(4)}"
    try:
        os.mkdir(probe)
        os.rmdir(probe)
    except OSError as err:
        raise OutputError(f"cannot write {label}: {describe_os_error(err)} in {folder}") from None


def check_output_folder(folder: str | os.PathLike[str], *, overwrite: bool = False,
                        option: str = "the output folder") -> str:
    """Say, before any work, whether `folder` can take a result; create nothing.

    Args:
        folder: the result folder the user named.
        overwrite: allow a folder that already holds files (only the tool's own files are replaced).
        option: how messages name it ("-o OUT", say).

    Returns:
        "new" (it does not exist), "empty" or "existing" (it holds files and `overwrite` allows them).

    Raises:
        OutputError: a file in the way, a folder that holds files without `overwrite`, no permission or a
            read-only filesystem.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{option} {folder} exists and is a file, not a folder")
    base = nearest_existing(folder)
    if not base.is_dir():
        raise OutputError(f"cannot create {option} {folder}: {base} is a file, not a folder")
    _probe(base, folder)
    if base != Path(os.path.abspath(folder)):
        return "new"
    try:
        entries = [p for p in folder.iterdir() if not p.name.startswith(STAGING_PREFIX)]
    except OSError as err:
        raise OutputError(f"cannot read {option} {folder}: {describe_os_error(err)}") from None
    if not entries:
        return "empty"
    if not overwrite:
        raise OutputError(f"{option} {folder} already holds files (an earlier result?); give --overwrite to "
                          "replace ud2e's own files in it (nothing else is touched), or choose another folder")
    return "existing"


def _make_parents(folder: Path) -> list[Path]:
    """Create the missing ancestors of `folder`, returning those created (innermost last)."""
    missing = []
    parent = folder.parent
    while not parent.exists():
        missing.append(parent)
        parent = parent.parent
    for path in reversed(missing):
        os.mkdir(path)
    return list(reversed(missing))


def write_folder(
    folder: str | os.PathLike[str],
    files: dict[str, Callable[[Path], None]],
    *,
    overwrite: bool = False,
    owned: Iterable[str] = (),
    last: str | None = None,
    option: str = "the output folder",
) -> Path:
    """Write `files` (name -> writer of that file's path) into `folder` by the rules of the module docstring.

    Args:
        folder: the result folder.
        files: each writer writes one file at the path it is given (inside a staging folder).
        overwrite: allow a folder that already holds files.
        owned: names of files an earlier result in `folder` wrote; those not written again are removed.
        last: the name moved into place last (the file that marks a result as complete, say).
        option: how messages name the folder.

    Returns:
        `folder`.

    Raises:
        OutputError: the folder cannot be written (see `check_output_folder`) or an OS error while writing;
            nothing is left behind and no earlier file is lost.
    """
    folder = Path(folder)
    state = check_output_folder(folder, overwrite=overwrite, option=option)
    created: list[Path] = []
    staging: Path | None = None
    try:
        if state == "new":
            created = _make_parents(folder)
            staging = folder.parent / f"{STAGING_PREFIX}{folder.name}-{secrets.token_hex(4)}"
        else:
            staging = folder / f"{STAGING_PREFIX}{secrets.token_hex(4)}"
        os.mkdir(staging)
        for name, write in files.items():
            write(staging / name)
        if state == "new":
            os.rename(staging, folder)
            staging = None
            return folder
        order = sorted(files, key=lambda name: name == last)
        for name in order:
            os.replace(staging / name, folder / name)
        for name in set(owned) - set(files):
            (folder / name).unlink(missing_ok=True)
        os.rmdir(staging)
        staging = None
        return folder
    except OSError as err:
        raise OutputError(f"cannot write {folder}: {describe_os_error(err)}") from None
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        if staging is not None or not folder.exists():
            for path in reversed(created):
                try:
                    path.rmdir()
                except OSError:
                    pass
