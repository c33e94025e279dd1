"""The one file writer: atomic, umask-respecting, one-line errors, nothing created by checks."""

from __future__ import annotations

import json
import math
import os
import shutil
import stat
import subprocess
from pathlib import Path

import numpy as np
import pytest

from hwp_env.io import (
    OutputError,
    atomic_move,
    atomic_path,
    atomic_write_json,
    atomic_write_text,
    check_output_file,
    check_output_folder,
    ensure_folder,
    json_ready,
    new_file_mode,
)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture
def umask():
    old = os.umask(0o022)
    yield lambda mask: os.umask(mask)
    os.umask(old)


@pytest.mark.parametrize("mask, expected", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_new_files_get_the_mode_a_plain_open_would_give(tmp_path, umask, mask, expected):
    umask(mask)
    assert new_file_mode() == expected
    atomic_write_text(tmp_path / "a.txt", "x")
    with open(tmp_path / "plain.txt", "w") as handle:
        handle.write("x")
    assert _mode(tmp_path / "a.txt") == expected == _mode(tmp_path / "plain.txt")


def test_a_rewrite_keeps_the_files_mode(tmp_path, umask):
    path = tmp_path / "shared.json"
    atomic_write_json(path, {"a": 1})
    path.chmod(0o640)
    umask(0o077)
    atomic_write_json(path, {"a": 2})
    assert _mode(path) == 0o640 and json.loads(path.read_text()) == {"a": 2}


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "x.txt"
    atomic_write_text(path, "old")
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["x.txt"]


def test_missing_folders_are_created_and_the_wrong_kind_is_one_line(tmp_path):
    atomic_write_text(tmp_path / "a" / "b" / "c.txt", "x")
    assert (tmp_path / "a" / "b" / "c.txt").read_text() == "x"
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match=r"^cannot create .*/file: it is a file, not a folder; choose another path$"):
        atomic_write_text(tmp_path / "file" / "c.txt", "x")
    with pytest.raises(OutputError, match=r"^cannot create .*/file/d: .*/file is a file, not a folder"):
        ensure_folder(tmp_path / "file" / "d")
    with pytest.raises(OutputError, match=r"^cannot write .*/a: it is a folder; give a file name$"):
        atomic_write_text(tmp_path / "a", "x")


def test_checks_see_problems_before_any_work_and_create_nothing(tmp_path):
    assert check_output_folder(tmp_path / "new" / "deep") == tmp_path / "new" / "deep"
    assert check_output_file(tmp_path / "new2" / "f.json") == tmp_path / "new2" / "f.json"
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match=r"cannot create .*/file/out: .*/file is a file, not a folder"):
        check_output_folder(tmp_path / "file" / "out")
    with pytest.raises(OutputError, match=r"cannot write .*/new3: it is a folder; give a file name"):
        (tmp_path / "new3").mkdir()
        check_output_file(tmp_path / "new3")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "new3"]


def test_an_unwritable_folder_is_seen_by_the_check(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    if os.geteuid() == 0:
        if not shutil.which("chattr") or subprocess.run(["chattr", "+i", str(locked)]).returncode:
            pytest.skip("root without chattr: no way to make a folder unwritable")
    else:
        locked.chmod(0o555)
    try:
        with pytest.raises(OutputError, match=r"cannot write .*/locked/f.json: permission denied; choose a folder"):
            check_output_file(locked / "f.json")
        with pytest.raises(OutputError, match=r"cannot create .*/locked/sub: permission denied"):
            check_output_folder(locked / "sub")
        with pytest.raises(OutputError, match=r"cannot write .*/locked/f.json: permission denied"):
            atomic_write_text(locked / "f.json", "x")
        assert list(locked.iterdir()) == []
    finally:
        if os.geteuid() == 0:
            subprocess.run(["chattr", "-i", str(locked)])
        else:
            locked.chmod(0o755)


def test_atomic_move_places_a_complete_file(tmp_path):
    source = tmp_path / ".tmp" / "f.parquet"
    atomic_write_text(source, "data")
    assert atomic_move(source, tmp_path / "out" / "f.parquet").read_text() == "data"
    assert not source.exists()


def test_json_ready_makes_plain_json():
    value = {"a": np.float64(1.5), "b": np.arange(3), "c": (1, 2), "d": math.nan, "e": [np.inf, np.int16(4)],
             "f": Path("x/y"), 3: True}
    assert json_ready(value) == {"a": 1.5, "b": [0, 1, 2], "c": [1, 2], "d": None, "e": [None, 4], "f": "x/y",
                                 "3": True}
    assert json.dumps(json_ready(value), allow_nan=False)


@pytest.mark.parametrize("mask, expected", [(0o022, 0o644), (0o077, 0o600), (0o027, 0o640)])
def test_the_umask_fallback_without_proc_gives_the_same_mode(umask, monkeypatch, mask, expected):
    """Where /proc/self/status cannot be read, the umask is read by setting and restoring it."""
    import builtins

    real_open = builtins.open

    def no_proc(file, *args, **kwargs):
        if str(file) == "/proc/self/status":
            raise OSError("no /proc here")
        return real_open(file, *args, **kwargs)

    umask(mask)
    monkeypatch.setattr(builtins, "open", no_proc)
    assert new_file_mode() == expected
    assert os.umask(mask) == mask  # the fallback put the process umask back


def test_each_output_error_is_one_exact_line(tmp_path):
    from hwp_env.io import output_error

    folder, afile = tmp_path / "dir", tmp_path / "afile"
    folder.mkdir()
    afile.write_text("x")
    assert str(output_error(folder, IsADirectoryError(21, "Is a directory"))) == (
        f"cannot write {folder}: it is a folder; give a file name")
    assert str(output_error(afile / "x.json", NotADirectoryError(20, "Not a directory"))) == (
        f"cannot write {afile / 'x.json'}: {afile} is a file, not a folder; choose another path")
    assert str(output_error(afile, FileExistsError(17, "File exists"), "create")) == (
        f"cannot create {afile}: it is a file, not a folder; choose another path")
    assert str(output_error(tmp_path / "gone" / "x", NotADirectoryError(20, "Not a directory"))) == (
        f"cannot write {tmp_path / 'gone' / 'x'}: a parent is not a folder; choose another path")
    assert str(output_error(tmp_path / "x", PermissionError(13, "Permission denied"))) == (
        f"cannot write {tmp_path / 'x'}: permission denied; choose a folder you can write to")
    assert str(output_error(tmp_path / "x", OSError(28, "No space left on device"), "read")) == (
        f"cannot read {tmp_path / 'x'}: No space left on device")
    assert str(output_error(tmp_path / "x", OSError())) == f"cannot write {tmp_path / 'x'}: OSError"


def test_json_is_written_as_given_with_two_space_indent_and_refuses_nan(tmp_path):
    document = {"b": 1, "a": [1.5, None]}
    path = atomic_write_json(tmp_path / "d.json", document)
    assert path.read_text() == '{\n  "b": 1,\n  "a": [\n    1.5,\n    null\n  ]\n}\n'
    assert atomic_write_json(tmp_path / "s.json", document, indent=None, sort_keys=True).read_text() \
        == '{"a": [1.5, null], "b": 1}\n'
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError, match="^Out of range float values are not JSON compliant"):
            atomic_write_json(tmp_path / "nan.json", {"x": bad})
    assert not (tmp_path / "nan.json").exists()


def _refuse(*args, **kwargs):
    raise PermissionError(13, "Permission denied")


def test_a_folder_that_is_a_file_and_a_folder_that_refuses_files(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError) as caught:
        check_output_folder(tmp_path / "file")
    assert str(caught.value) == f"cannot create {tmp_path / 'file'}: it is a file, not a folder; choose another path"

    monkeypatch.setattr("hwp_env.io.tempfile.mkstemp", _refuse)  # what a read-only mount does
    with pytest.raises(OutputError) as caught:
        check_output_folder(tmp_path)
    assert str(caught.value) == (f"cannot write into {tmp_path}: permission denied; "
                                 "choose a folder you can write to")


def test_a_failed_move_or_mkdir_is_one_exact_line(tmp_path, monkeypatch):
    source = atomic_write_text(tmp_path / "src.txt", "data")

    (tmp_path / "old.txt").write_text("old")  # an existing target is not "a file in the way"
    for target in (tmp_path / "out.txt", tmp_path / "old.txt"):
        with monkeypatch.context() as patch:
            patch.setattr("hwp_env.io.os.replace", _refuse)
            with pytest.raises(OutputError) as caught:
                atomic_move(source, target)
        assert str(caught.value) == f"cannot write {target}: permission denied; choose a folder you can write to"
    assert source.read_text() == "data" and not (tmp_path / "out.txt").exists()
    assert (tmp_path / "old.txt").read_text() == "old"
    with monkeypatch.context() as patch:
        patch.setattr(Path, "mkdir", _refuse)
        with pytest.raises(OutputError) as caught:
            ensure_folder(tmp_path / "new")
    assert str(caught.value) == (f"cannot create {tmp_path / 'new'}: permission denied; "
                                 "choose a folder you can write to")
    with monkeypatch.context() as patch:  # a file appearing where the folder was just made
        patch.setattr(Path, "mkdir", lambda self, *args, **kwargs: None)
        with pytest.raises(OutputError) as caught:
            ensure_folder(source)
    assert str(caught.value) == f"cannot create {source}: it is a file, not a folder; choose another path"


@pytest.mark.skipif(os.name != "posix", reason="directories are fsynced on POSIX only")
def test_the_rename_is_made_durable_by_fsyncing_the_folder(tmp_path, monkeypatch):
    synced: list[bool] = []
    real_fsync = os.fsync

    def fsync(fd):
        synced.append(stat.S_ISDIR(os.fstat(fd).st_mode))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    source = atomic_write_text(tmp_path / "a.txt", "x")
    assert synced[-1] is True  # the file, then its folder
    synced.clear()
    atomic_move(source, tmp_path / "b.txt")
    assert synced == [True]
