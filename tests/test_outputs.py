"""Tests for ud2e.outputs: folders written whole, refused when in use, errors naming the user's path, no leftovers."""

import errno
import os

import pytest

import ud2e.outputs
from ud2e.outputs import OutputError, check_output_folder, output_errors, write_folder


def _writer(text):
    return lambda path: path.write_text(text)


def test_states_and_refusals(tmp_path):
    assert check_output_folder(tmp_path / "new" / "deeper") == "new"
    (tmp_path / "empty").mkdir()
    assert check_output_folder(tmp_path / "empty") == "empty"
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("x")
    with pytest.raises(OutputError, match="already holds files .*--overwrite"):
        check_output_folder(tmp_path / "used")
    assert check_output_folder(tmp_path / "used", overwrite=True) == "existing"
    (tmp_path / "file").write_text("f")
    with pytest.raises(OutputError, match="exists and is a file"):
        check_output_folder(tmp_path / "file")
    with pytest.raises(OutputError, match=f"{tmp_path / 'file'} is a file, not a folder"):
        check_output_folder(tmp_path / "file" / "below")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "file", "used"]  # nothing created


def test_a_new_folder_appears_complete_with_normal_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        out = write_folder(tmp_path / "a" / "b", {"one.txt": _writer("1"), "two.txt": _writer("2")})
    finally:
        os.umask(old)
    assert sorted(p.name for p in out.iterdir()) == ["one.txt", "two.txt"]
    assert out.stat().st_mode & 0o777 == 0o755 and (tmp_path / "a").stat().st_mode & 0o777 == 0o755
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["b"]


def test_overwrite_replaces_and_removes_only_owned_files(tmp_path):
    out = tmp_path / "out"
    write_folder(out, {"a.txt": _writer("old"), "stale.txt": _writer("old")})
    (out / "mine.txt").write_text("user")
    write_folder(out, {"a.txt": _writer("new")}, overwrite=True, owned=["a.txt", "stale.txt"])
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "mine.txt"]
    assert (out / "a.txt").read_text() == "new" and (out / "mine.txt").read_text() == "user"


@pytest.mark.parametrize("existing", [False, True])
def test_a_failing_writer_leaves_nothing_new_and_loses_nothing(tmp_path, existing):
    out = tmp_path / "p" / "out"
    if existing:
        write_folder(out, {"a.txt": _writer("old")})

    def broken(path):
        path.write_text("half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    with pytest.raises(OutputError, match=f"^cannot write {out}: No space left on device$"):
        write_folder(out, {"a.txt": _writer("new"), "b.txt": broken}, overwrite=True)
    if existing:
        assert [p.name for p in out.iterdir()] == ["a.txt"] and (out / "a.txt").read_text() == "old"
    else:
        assert list(tmp_path.iterdir()) == []  # not even the parent it had created


def test_a_read_only_place_is_found_by_the_probe(tmp_path, monkeypatch):
    def mkdir(path, *args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))

    monkeypatch.setattr(ud2e.outputs.os, "mkdir", mkdir)
    with pytest.raises(OutputError, match=f"cannot write {tmp_path / 'out'}: Read-only file system in {tmp_path}"):
        check_output_folder(tmp_path / "out")


def test_output_errors_names_the_folder(tmp_path):
    with pytest.raises(OutputError, match=f"^cannot write {tmp_path}: Permission denied$"):
        with output_errors(tmp_path):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), "/somewhere/.tmp-xyz")
