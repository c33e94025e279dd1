"""The manifest and its journal: the format, replay after a kill, compaction, linear cost."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import stat
from pathlib import Path

import pytest

from experiments.runner import manifest as manifest_module
from experiments.runner.core import UnitResult, WorkUnit, load_manifest, run_units
from experiments.runner.manifest import MANIFEST_SCHEMA, ManifestWriter, journal_path
from hwp_env.errors import LogFormatError
from hwp_env.io import OutputError

UNITS = [WorkUnit(str(d), d, "free", "toy", 3) for d in range(6)]
RUN = {"name": "journal"}


def _small(unit: WorkUnit, out_dir: Path) -> UnitResult:
    """One small file per unit (its key), written atomically."""
    name = f"{unit.driver_id}.txt"
    tmp = out_dir / f".{name}.tmp"
    tmp.write_text(unit.key)
    os.replace(tmp, out_dir / name)
    return UnitResult(files=(name,), summary={"index": unit.driver_index, "pair": (1, 2)})


class _Stop(BaseException):
    """Ends a run from inside a unit, as Ctrl-C would."""


def _stop_at(key: str):
    def execute(unit: WorkUnit, out_dir: Path) -> UnitResult:
        if unit.key == key:
            raise _Stop
        return _small(unit, out_dir)
    return execute


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.endswith(".timing.json")}  # wall times (docs/runner.md)


def test_journal_names():
    assert journal_path("out/manifest.json") == Path("out/manifest.jsonl")
    assert journal_path("out/pair-manifest.json") == Path("out/pair-manifest.jsonl")
    assert journal_path("out/manifest") == Path("out/manifest.jsonl")


def test_the_compacted_manifest_is_the_documented_format_and_no_journal_remains(tmp_path):
    report = run_units(UNITS, _small, tmp_path, run_info=RUN, progress=False)
    assert report.ok
    entries = []
    for unit in UNITS:
        data = unit.key.encode()
        entries.append({"key": unit.key, "driver_id": unit.driver_id, "driver_index": unit.driver_index,
                        "scenario": "free", "algorithm": "toy", "seed": 3, "status": "complete",
                        "files": [{"path": f"{unit.driver_id}.txt", "bytes": len(data),
                                   "sha256": hashlib.sha256(data).hexdigest()}],
                        "summary": {"index": unit.driver_index, "pair": [1, 2]}, "error": None})
    expected = json.dumps({"schema": MANIFEST_SCHEMA, "run": RUN, "units": entries}, indent=1) + "\n"
    assert (tmp_path / "manifest.json").read_text() == expected
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{d}.txt" for d in range(6)] + ["manifest.json",
                                                                                      "manifest.timing.json"]


def test_load_manifest_during_a_run_sees_every_unit_finished_so_far(tmp_path):
    seen: list[list[str]] = []

    def execute(unit: WorkUnit, out_dir: Path) -> UnitResult:
        seen.append([e["status"] for e in load_manifest(out_dir / "manifest.json")["units"]])
        journal = journal_path(out_dir / "manifest.json")
        lines = journal.read_bytes().splitlines() if journal.exists() else []
        assert len(lines) == len(seen) - 1  # one journal line per finished unit
        return _small(unit, out_dir)

    run_units(UNITS, execute, tmp_path, run_info=RUN, progress=False)
    assert seen == [["complete"] * i + ["pending"] * (len(UNITS) - i) for i in range(len(UNITS))]


def test_an_interrupted_run_compacts_and_its_resume_gives_the_uninterrupted_bytes(tmp_path):
    run_units(UNITS, _small, tmp_path / "clean", run_info=RUN, progress=False)
    out = tmp_path / "stopped"
    with pytest.raises(_Stop):
        run_units(UNITS, _stop_at(UNITS[3].key), out, run_info=RUN, progress=False)
    assert not journal_path(out / "manifest.json").exists()
    statuses = [e["status"] for e in json.loads((out / "manifest.json").read_text())["units"]]
    assert statuses == ["complete"] * 3 + ["pending"] * 3
    report = run_units(UNITS, _small, out, run_info=RUN, progress=False)
    assert report.executed == [u.key for u in UNITS[3:]]
    assert _snapshot(out) == _snapshot(tmp_path / "clean")


def test_after_a_kill_the_journal_is_replayed_and_a_torn_last_line_ignored(tmp_path, monkeypatch):
    run_units(UNITS, _small, tmp_path / "clean", run_info=RUN, progress=False)
    out = tmp_path / "killed"
    with monkeypatch.context() as patch:
        patch.setattr(ManifestWriter, "close", lambda self: None)  # a killed process never compacts
        with pytest.raises(_Stop):
            run_units(UNITS, _stop_at(UNITS[4].key), out, run_info=RUN, progress=False)
    manifest, journal = out / "manifest.json", journal_path(out / "manifest.json")
    lines = journal.read_bytes().splitlines(keepends=True)
    assert len(lines) == 4
    # What a crash can leave: garbage (a block of zeros) between lines, and the last line cut
    # short, here a complete entry of unit 4 whose newline never reached the file.
    (out / "4.txt").write_text(UNITS[4].key)
    torn = lines[3].replace(b'"3/free/toy/3"', b'"4/free/toy/3"').replace(b'"3.txt"', b'"4.txt"')
    journal.write_bytes(b"".join(lines[:2]) + b"\0" * 64 + b"\n" + b"".join(lines[2:]) + torn.rstrip(b"\n"))
    statuses = [e["status"] for e in load_manifest(manifest)["units"]]
    assert statuses == ["complete"] * 4 + ["pending"] * 2
    report = run_units(UNITS, _small, out, run_info=RUN, progress=False)
    assert report.executed == [u.key for u in UNITS[4:]] and len(report.skipped) == 4
    assert _snapshot(out) == _snapshot(tmp_path / "clean")


def _bytes_written() -> int:
    """Bytes this process has passed to ``write`` system calls (Linux)."""
    for line in Path("/proc/self/io").read_text().splitlines():
        if line.startswith("wchar:"):
            return int(line.split()[1])
    raise AssertionError("no wchar in /proc/self/io")


@pytest.mark.skipif(not Path("/proc/self/io").is_file(), reason="counts bytes through Linux /proc/self/io")
def test_the_bytes_written_per_unit_do_not_grow_with_the_number_of_units(tmp_path, monkeypatch):
    # A manifest rewritten per unit writes n**2 / 2 entries in all: 10 times more per unit
    # at 1000 units than at 100. Counting the bytes the process writes (every file: unit
    # files, manifest, journal) needs no timing. fsync writes no bytes; skipping it is faster.
    monkeypatch.setattr(os, "fsync", lambda fd: None)
    per_unit = {}
    for n in (100, 1000):
        units = [WorkUnit(f"u{i}", i, "free", "toy", 0) for i in range(n)]
        start = _bytes_written()
        run_units(units, _small, tmp_path / str(n), run_info=RUN, progress=False)
        per_unit[n] = (_bytes_written() - start) / n
    assert per_unit[1000] < 1.2 * per_unit[100], per_unit
    assert per_unit[1000] < 2000, per_unit  # about three entries (start, journal, end) per unit


def test_a_journal_line_cut_short_stops_the_run_in_one_line_and_a_rerun_resumes(tmp_path, monkeypatch):
    real_write = os.write

    def full_disk(fd, data):  # the third journal line only gets half its bytes on disk
        if data.startswith(b'{"key": "2/'):
            return real_write(fd, data[:len(data) // 2])
        return real_write(fd, data)

    with monkeypatch.context() as patch:
        patch.setattr(os, "write", full_disk)
        with pytest.raises(OutputError, match=r"manifest.jsonl: \d+ of \d+ bytes written; free some disk space"):
            run_units(UNITS, _small, tmp_path, run_info=RUN, progress=False)
    assert not journal_path(tmp_path / "manifest.json").exists()  # compacted on the way out
    report = run_units(UNITS, _small, tmp_path, run_info=RUN, progress=False)
    assert report.executed == [u.key for u in UNITS[3:]]


def test_load_manifest_reads_again_when_a_run_compacts_while_it_reads(tmp_path, monkeypatch):
    keys = [u.key for u in UNITS]
    writer = ManifestWriter(tmp_path / "manifest.json", RUN, keys)
    writer.start({k: {"key": k, "status": "pending"} for k in keys})
    for k in keys:
        writer.record({"key": k, "status": "complete"})
    real_replay = manifest_module._replay
    compactions = []

    def replay_after_a_compaction(document, journal):
        if not compactions:  # the manifest is read (all pending); now the run compacts
            compactions.append(writer.close())
        real_replay(document, journal)

    monkeypatch.setattr(manifest_module, "_replay", replay_after_a_compaction)
    assert [e["status"] for e in load_manifest(tmp_path / "manifest.json")["units"]] == ["complete"] * len(UNITS)
    assert len(compactions) == 1


def _writer(folder: Path, keys=("a", "b"), **kwargs) -> ManifestWriter:
    """A started writer: every unit pending, no journal yet."""
    writer = ManifestWriter(folder / "manifest.json", RUN, list(keys), **kwargs)
    writer.start({k: {"key": k, "status": "pending"} for k in keys})
    return writer


def test_a_missing_manifest_is_one_line(tmp_path):
    with pytest.raises(LogFormatError) as info:
        load_manifest(tmp_path / "manifest.json")
    assert str(info.value) == f"{tmp_path / 'manifest.json'}: manifest not found; run the experiment first"


@pytest.mark.parametrize("data, reason", [
    (b"{not json", "Expecting property name enclosed in double quotes: line 1 column 2 (char 1)"),
    (b'{"schema": "\xff"}', "'utf-8' codec can't decode byte 0xff in position 12: invalid start byte"),
])
def test_an_unreadable_manifest_is_one_line_with_the_reason(tmp_path, data, reason):
    path = tmp_path / "manifest.json"
    path.write_bytes(data)
    with pytest.raises(LogFormatError) as info:
        load_manifest(path)
    assert str(info.value) == f"{path}: unreadable manifest ({reason}); delete it to redo every unit"


@pytest.mark.parametrize("document", [
    [MANIFEST_SCHEMA, []],                                   # not an object
    {"schema": "hwp.manifest/0", "units": []},               # another schema
    {"units": []},                                           # no schema
    {"schema": MANIFEST_SCHEMA},                             # no units
    {"schema": MANIFEST_SCHEMA, "units": {"a": {}}},         # units not a list
])
def test_a_document_that_is_not_a_manifest_is_one_line(tmp_path, document):
    path = tmp_path / "manifest.json"
    path.write_text(json.dumps(document))
    with pytest.raises(LogFormatError) as info:
        load_manifest(path)
    assert str(info.value) == f"{path}: not a hwp.manifest/1 manifest; delete it to redo every unit"


def test_an_unreadable_journal_is_one_line_with_the_reason(tmp_path):
    writer = _writer(tmp_path)
    writer.journal.mkdir()  # reading a folder fails: "Is a directory"
    with pytest.raises(LogFormatError) as info:
        load_manifest(writer.path)
    assert str(info.value) == (f"{writer.journal}: unreadable journal ({os.strerror(errno.EISDIR)}); "
                               "delete it to redo the units it records")


@pytest.mark.parametrize("junk", [
    b"[1, 2]",                                   # JSON, not an entry
    b'"complete"',
    b'{"key": "nope", "status": "complete"}',    # a unit the manifest does not have
    b'{"status": "complete"}',                   # no key
    b'{"key": "a", "status": "done"}',           # not a status
    b'{"key": "a"}',                             # no status
    b'{"key": "a", "status": "comp',             # cut, then a newline
    b"\xff\xfe\0\0",                             # not UTF-8
])
def test_replay_ignores_a_line_that_is_not_an_entry_of_the_manifest_and_goes_on(tmp_path, junk):
    writer = _writer(tmp_path)
    writer.journal.write_bytes(junk + b"\n" + b'{"key": "b", "status": "complete"}\n')
    assert load_manifest(writer.path)["units"] == [{"key": "a", "status": "pending"},
                                                   {"key": "b", "status": "complete"}]


def test_load_manifest_reads_a_manifest_nobody_replaces_once(tmp_path, monkeypatch):
    writer = _writer(tmp_path)
    writer.record({"key": "a", "status": "complete"})
    real_read = manifest_module._read_document
    reads = []
    monkeypatch.setattr(manifest_module, "_read_document", lambda path: reads.append(path) or real_read(path))
    assert [e["status"] for e in load_manifest(writer.path)["units"]] == ["complete", "pending"]
    assert reads == [writer.path]
    writer.close()


@pytest.mark.skipif(os.name != "posix", reason="folders are made durable on POSIX only")
@pytest.mark.parametrize("kwargs, synced", [
    ({}, ["folder", "journal", "journal"]),  # durable by default
    ({"fsync": True}, ["folder", "journal", "journal"]),
    ({"fsync": False}, ["folder"]),  # the new journal's name is durable all the same
])
def test_record_makes_each_line_and_the_journals_name_durable(tmp_path, monkeypatch, kwargs, synced):
    writer = _writer(tmp_path, **kwargs)
    real_fsync, calls = os.fsync, []

    def spy(fd):
        status = os.fstat(fd)
        if stat.S_ISDIR(status.st_mode) and status.st_ino == tmp_path.stat().st_ino:
            calls.append("folder")
        else:
            calls.append("journal" if fd == writer._fd else "other")
        real_fsync(fd)

    with monkeypatch.context() as patch:
        patch.setattr(os, "fsync", spy)
        writer.record({"key": "a", "status": "complete"})
        writer.record({"key": "b", "status": "failed"})
    assert calls == synced
    writer.close()


@pytest.mark.skipif(os.name != "posix", reason="file modes and the umask are POSIX")
def test_the_journal_gets_the_mode_open_gives_a_new_file(tmp_path):
    writer = _writer(tmp_path)
    old_umask = os.umask(0o022)
    try:
        writer.record({"key": "a", "status": "complete"})
        (tmp_path / "opened.txt").write_text("x")
    finally:
        os.umask(old_umask)
    mode = stat.S_IMODE(writer.journal.stat().st_mode)
    assert mode == stat.S_IMODE((tmp_path / "opened.txt").stat().st_mode) == 0o644
    writer.close()


def test_the_journal_holds_exactly_one_line_per_record_even_over_a_stale_journal(tmp_path):
    writer = _writer(tmp_path)
    writer.journal.write_bytes(b'{"key": "b", "status": "complete"}\n' * 10)  # left since start
    entries = [{"key": "a", "status": "complete", "summary": {"x": 1.5}}, {"key": "b", "status": "failed"}]
    for entry in entries:
        writer.record(entry)
    assert writer.journal.read_bytes() == b"".join(json.dumps(e).encode() + b"\n" for e in entries)
    writer.close()


def test_record_refuses_a_nan_as_the_manifest_does_and_writes_nothing(tmp_path):
    writer = _writer(tmp_path)
    with pytest.raises(ValueError, match="^Out of range float values are not JSON compliant"):
        writer.record({"key": "a", "status": "complete", "summary": {"x": float("nan")}})
    assert not writer.journal.exists()
    assert writer.entries["a"] == {"key": "a", "status": "pending"}


def test_a_second_close_does_nothing(tmp_path):
    writer = _writer(tmp_path)
    writer.record({"key": "a", "status": "complete"})
    writer.close()
    manifest = writer.path.read_bytes()
    identity = (writer.path.stat().st_ino, writer.path.stat().st_mtime_ns)
    writer.close()
    assert (writer.path.stat().st_ino, writer.path.stat().st_mtime_ns) == identity
    assert writer.path.read_bytes() == manifest and not writer.journal.exists()


@pytest.mark.parametrize("step, call", [
    ("start", "unlink"),   # dropping an old journal
    ("record", "open"),    # the first line opens the journal
    ("record", "write"),
    ("record", "fsync"),
    ("close", "unlink"),   # compaction removes the journal
])
def test_a_failing_journal_call_is_one_line_naming_the_journal(tmp_path, monkeypatch, step, call):
    writer = ManifestWriter(tmp_path / "manifest.json", RUN, ["a"])
    steps = {"start": lambda: writer.start({"a": {"key": "a", "status": "pending"}}),
             "record": lambda: writer.record({"key": "a", "status": "complete"}),
             "close": writer.close}
    real = getattr(os, call)

    def fail(target, *args, **kwargs):  # fails on the journal (its path or, once open, any fd)
        if call in ("write", "fsync") or Path(target) == writer.journal:
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        return real(target, *args, **kwargs)

    for name, run in steps.items():
        if name != step:
            run()
            continue
        with monkeypatch.context() as patch:
            patch.setattr(os, call, fail)
            with pytest.raises(OutputError) as info:
                run()
        assert str(info.value) == f"cannot write {writer.journal}: {os.strerror(errno.EIO)}"
        break
    if writer._fd is not None:
        os.close(writer._fd)
