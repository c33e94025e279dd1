from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from experiments.runner.backends import LocalBackend
from experiments.runner.core import RunReport, UnitResult, WorkUnit, load_manifest, run_units
from experiments.runner.manifest import journal_path
from hwp_env.errors import ConfigError, LogFormatError

UNITS = [WorkUnit(str(d), d, scenario, "toy", 7) for d in range(3) for scenario in ("free", "following")]


def _toy(unit: WorkUnit, out_dir: Path) -> UnitResult:
    """Writes one file of seeded random bytes, atomically."""
    data = np.random.default_rng(unit.seed_sequence()).integers(0, 256, 1000, dtype=np.uint8).tobytes()
    name = f"{unit.driver_id}-{unit.scenario}.bin"
    tmp = out_dir / f".{name}.tmp"
    tmp.write_bytes(data)
    os.replace(tmp, out_dir / name)
    return UnitResult(files=(name,), summary={"first_byte": data[0]})


class _Counting:
    def __init__(self, fail: str | None = None) -> None:
        self.calls: list[str] = []
        self.fail = fail

    def __call__(self, unit: WorkUnit, out_dir: Path) -> UnitResult:
        self.calls.append(unit.key)
        if unit.key == self.fail:
            raise ValueError("simulated failure\nsecond line")
        return _toy(unit, out_dir)


def _raise_empty_key_error() -> None:
    raise KeyError()  # str() is empty: the message falls back to the type's name


def _fails_two_frames_deep(unit: WorkUnit, out_dir: Path) -> UnitResult:
    _raise_empty_key_error()
    return _toy(unit, out_dir)


class _Bar:
    """Stands in for tqdm: records how the runner builds and drives its progress bar."""

    def __init__(self, **kwargs) -> None:
        self.kwargs = kwargs
        self.calls: list = []

    def update(self) -> None:
        self.calls.append("update")

    def set_postfix(self, **kwargs) -> None:
        self.calls.append(("postfix", kwargs))

    def close(self) -> None:
        self.calls.append("close")


class _OtherBackend(LocalBackend):
    name = "other"


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.endswith(".timing.json")}  # wall times (docs/runner.md)


def test_manifest_records_every_unit_in_order(tmp_path) -> None:
    before = time.perf_counter()
    report = run_units(UNITS, _toy, tmp_path, run_info={"name": "toy"}, progress=False)
    after = time.perf_counter()
    assert report.ok and report.executed == [u.key for u in UNITS] and report.skipped == []
    assert report.manifest_path == tmp_path / "manifest.json" and report.backend == "local"
    assert 0.0 < report.elapsed_s <= after - before
    manifest = load_manifest(tmp_path / "manifest.json")
    assert manifest["run"] == {"name": "toy"}
    assert [e["key"] for e in manifest["units"]] == [u.key for u in UNITS]
    entry = manifest["units"][0]
    assert entry["status"] == "complete" and entry["error"] is None
    assert entry["files"][0]["path"] == "0-free.bin" and entry["files"][0]["bytes"] == 1000
    assert len(entry["files"][0]["sha256"]) == 64 and "first_byte" in entry["summary"]
    assert {k: v for k, v in entry.items() if k not in ("files", "summary")} == {
        "key": "0/free/toy/7", "driver_id": "0", "driver_index": 0, "scenario": "free", "algorithm": "toy",
        "seed": 7, "status": "complete", "error": None}


def test_seeds_come_from_the_unit_not_the_order(tmp_path) -> None:
    run_units(UNITS, _toy, tmp_path / "a", progress=False)
    run_units(UNITS[::-1], _toy, tmp_path / "b", progress=False)
    a, b = _snapshot(tmp_path / "a"), _snapshot(tmp_path / "b")
    assert {k: v for k, v in a.items() if k.endswith(".bin")} == {k: v for k, v in b.items() if k.endswith(".bin")}
    assert len({v for k, v in a.items() if k.endswith(".bin")}) == len(UNITS)  # independent streams
    assert WorkUnit("0", 0, "free", "toy", 7).seed_sequence().entropy == UNITS[0].seed_sequence().entropy


def test_resume_skips_complete_units_and_redoes_damaged_ones(tmp_path) -> None:
    run_units(UNITS, _toy, tmp_path, progress=False)
    reference = _snapshot(tmp_path)
    counting = _Counting()
    report = run_units(UNITS, counting, tmp_path, progress=False)
    assert counting.calls == [] and report.skipped == [u.key for u in UNITS]
    (tmp_path / "0-following.bin").write_bytes(b"truncated")  # corrupt
    (tmp_path / "2-free.bin").unlink()  # missing
    report = run_units(UNITS, counting, tmp_path, progress=False)
    assert counting.calls == ["0/following/toy/7", "2/free/toy/7"]
    assert _snapshot(tmp_path) == reference
    # A verify hook can reject files that hash fine.
    counting.calls.clear()
    run_units(UNITS, counting, tmp_path, progress=False,
              verify=lambda unit, out, files: unit.driver_id != "1")
    assert counting.calls == ["1/free/toy/7", "1/following/toy/7"]


def test_resume_redoes_a_unit_whose_file_changed_in_place_with_its_size_and_time(tmp_path) -> None:
    run_units(UNITS, _toy, tmp_path, progress=False)
    reference = _snapshot(tmp_path)
    path = tmp_path / "1-following.bin"
    before = path.stat()
    with open(path, "r+b") as handle:  # flip the bits of a few bytes in place
        handle.seek(100)
        flipped = bytes(b ^ 0xFF for b in handle.read(8))
        handle.seek(100)
        handle.write(flipped)
    os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns))
    assert path.stat().st_size == before.st_size and path.stat().st_mtime_ns == before.st_mtime_ns
    assert path.read_bytes() != reference["1-following.bin"]
    counting = _Counting()
    report = run_units(UNITS, counting, tmp_path, progress=False)
    assert counting.calls == ["1/following/toy/7"] and len(report.skipped) == len(UNITS) - 1
    assert _snapshot(tmp_path) == reference


def test_failed_units_are_recorded_and_redone(tmp_path) -> None:
    failing = _Counting(fail="1/free/toy/7")
    report = run_units(UNITS, failing, tmp_path, progress=False)
    assert list(report.failed) == ["1/free/toy/7"] and not report.ok
    assert report.failed["1/free/toy/7"].startswith("ValueError: simulated failure second line (test_runner.py:")
    entry = load_manifest(tmp_path / "manifest.json")["units"][2]
    assert entry["status"] == "failed" and entry["files"] == []
    assert entry == {"key": "1/free/toy/7", "driver_id": "1", "driver_index": 1, "scenario": "free",
                     "algorithm": "toy", "seed": 7, "status": "failed", "files": [], "summary": {},
                     "error": report.failed["1/free/toy/7"]}
    assert not journal_path(tmp_path / "manifest.json").exists()  # compacted although a unit failed
    retry = _Counting()
    assert run_units(UNITS, retry, tmp_path, progress=False).ok
    assert retry.calls == ["1/free/toy/7"]


def test_errors(tmp_path) -> None:
    run_units(UNITS[:1], _toy, tmp_path, run_info={"seed": 1}, progress=False)
    with pytest.raises(ConfigError, match=r"holds another run .* rerun with the same arguments to resume"):
        run_units(UNITS[:1], _toy, tmp_path, run_info={"seed": 2}, progress=False)
    with pytest.raises(ConfigError, match=r"duplicate work unit '0/free/toy/7'"):
        run_units(UNITS[:1] * 2, _toy, tmp_path / "x", progress=False)
    with pytest.raises(ConfigError, match=r"workers = 0 must be a positive integer"):
        run_units(UNITS, _toy, tmp_path / "x", workers=0, progress=False)
    with pytest.raises(ConfigError, match=r"driver_id = 'a/b' must be a non-empty name"):
        WorkUnit("a/b", 0, "free", "toy", 0)
    with pytest.raises(ConfigError, match=r"seed = -3 must be a non-negative integer"):
        WorkUnit("a", 0, "free", "toy", -3)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "manifest.json").write_text("{not json")
    with pytest.raises(LogFormatError, match=r"unreadable manifest .* delete it to redo every unit"):
        run_units(UNITS, _toy, tmp_path / "bad", progress=False)



@pytest.mark.parametrize("args, message", [
    (("", 0, "free", "toy", 0), "driver_id = '' must be a non-empty name of letters, digits, '_', '.' or '-'"),
    (("a", 0, "free lane", "toy", 0),
     "scenario = 'free lane' must be a non-empty name of letters, digits, '_', '.' or '-'"),
    (("a", 0, "free", 3, 0), "algorithm = 3 must be a non-empty name of letters, digits, '_', '.' or '-'"),
    (("a", True, "free", "toy", 0), "driver_index = True must be a non-negative integer"),
    (("a", 0, "free", "toy", 1.5), "seed = 1.5 must be a non-negative integer"),
    (("a", 0, "free", "toy", "3"), "seed = '3' must be a non-negative integer"),
    (("a", 0, "free", "toy", -1), "seed = -1 must be a non-negative integer"),
])
def test_work_unit_fields_are_checked_in_one_line(args, message) -> None:
    with pytest.raises(ConfigError) as caught:
        WorkUnit(*args)
    assert str(caught.value) == message


def test_work_unit_accepts_numpy_integers_and_zero_and_seeds_from_its_fields() -> None:
    unit = WorkUnit("d-1.x", np.int64(4), "free", "toy", np.uint32(0))
    assert type(unit.driver_index) is int and type(unit.seed) is int
    assert unit.key == "d-1.x/free/toy/0"
    assert unit.seed_sequence().entropy == (0, 4, zlib.crc32(b"free"), zlib.crc32(b"toy"))


@pytest.mark.parametrize("executed, skipped, failed, elapsed_s, line", [
    (["a", "b", "c"], ["d"], {"a": "x"}, 30.0,
     "4 units: 3 run now (1 failed), 1 already complete, 1 remaining; 6.0 units/min (local)"),
    (["a"], [], {}, 0.5, "1 unit: 1 run now (0 failed), 0 already complete, 0 remaining; 120.0 units/min (local)"),
    ([], ["a", "b"], {}, 0.0, "2 units: 0 run now (0 failed), 2 already complete, 0 remaining; 0.0 units/min (local)"),
])
def test_summary_line_counts_units_and_rate(executed, skipped, failed, elapsed_s, line) -> None:
    report = RunReport(Path("manifest.json"), executed=executed, skipped=skipped, failed=failed,
                       elapsed_s=elapsed_s)
    assert report.summary_line() == line


def test_run_argument_errors_name_the_value(tmp_path) -> None:
    run_units(UNITS[:1], _toy, tmp_path, run_info={"seed": 1}, progress=False)
    with pytest.raises(ConfigError) as caught:
        run_units(UNITS[:1], _toy, tmp_path, run_info={"seed": 2}, progress=False)
    assert str(caught.value) == (f"{tmp_path} holds another run (manifest.json: seed 1 there, 2 now); "
                                 "rerun with the same arguments to resume, or choose another output folder")
    with pytest.raises(ConfigError) as caught:
        run_units([UNITS[0], UNITS[1], UNITS[1]], _toy, tmp_path / "x", progress=False)
    assert str(caught.value) == ("duplicate work unit '0/following/toy/7'; "
                                 "every (driver, scenario, algorithm, seed) once")
    for workers in (True, 1.5, "2"):
        with pytest.raises(ConfigError) as caught:
            run_units(UNITS, _toy, tmp_path / "x", workers=workers, progress=False)
        assert str(caught.value) == f"workers = {workers!r} must be a positive integer"
    with pytest.raises(ConfigError) as caught:
        run_units(UNITS, _toy, tmp_path / "x", ray_address="10.0.0.1:6379", progress=False)
    assert str(caught.value) == "--ray-address 10.0.0.1:6379 needs --backend ray"
    assert not (tmp_path / "x").exists()


def test_unit_errors_are_one_line_and_recorded(tmp_path) -> None:
    unit = UNITS[0]
    report = run_units([unit], _fails_two_frames_deep, tmp_path / "deep", progress=False)
    line = _raise_empty_key_error.__code__.co_firstlineno + 1  # the innermost frame, not the execute call
    assert report.failed == {unit.key: f"KeyError: KeyError (test_runner.py:{line})"}
    report = run_units([unit], lambda u, out: {"files": []}, tmp_path / "dict", progress=False)
    assert report.failed == {unit.key: "execute returned dict, expected UnitResult"}
    report = run_units([unit], lambda u, out: UnitResult(files=("ghost.bin",)), tmp_path / "ghost", progress=False)
    message = (f"execute reported ghost.bin but {tmp_path / 'ghost' / 'ghost.bin'} does not exist; "
               "fix the unit function")
    assert report.failed == {unit.key: message} and report.executed == [unit.key]
    assert load_manifest(tmp_path / "ghost" / "manifest.json")["units"][0]["error"] == message


def test_a_unit_without_files_or_with_files_verify_rejects_is_redone(tmp_path) -> None:
    empty = _Counting()
    run_units(UNITS[:1], lambda u, out: UnitResult(files=()), tmp_path / "empty", progress=False)
    assert run_units(UNITS[:1], empty, tmp_path / "empty", progress=False).executed == [UNITS[0].key]
    assert empty.calls == [UNITS[0].key]
    run_units(UNITS[:2], _toy, tmp_path, progress=False)
    seen = []

    def verify(unit, out, files):
        seen.append((unit.key, out, files))
        if unit.scenario == "following":
            raise LogFormatError("the file does not load")  # a damaged file: redo, do not skip
        return True

    counting = _Counting()
    report = run_units(UNITS[:2], counting, tmp_path, progress=False, verify=verify)
    assert seen == [("0/free/toy/7", tmp_path, ["0-free.bin"]), ("0/following/toy/7", tmp_path, ["0-following.bin"])]
    assert counting.calls == ["0/following/toy/7"] and report.skipped == ["0/free/toy/7"]


def test_priority_orders_execution_not_output(tmp_path) -> None:
    counting = _Counting()
    report = run_units(UNITS, counting, tmp_path, progress=False, priority=lambda u: u.driver_index)
    assert counting.calls == [f"{d}/{s}/toy/7" for d in (2, 1, 0) for s in ("free", "following")]  # ties: unit order
    assert report.executed == [u.key for u in UNITS]
    assert [e["key"] for e in load_manifest(tmp_path / "manifest.json")["units"]] == [u.key for u in UNITS]


def test_progress_bar_counts_every_unit_from_the_complete_ones(tmp_path, monkeypatch) -> None:
    bars: list[_Bar] = []
    monkeypatch.setattr("experiments.runner.core.tqdm", lambda **kwargs: bars.append(_Bar(**kwargs)) or bars[-1])
    monkeypatch.setattr("experiments.runner.core.progress_mode", lambda progress: "bar" if progress else "off")
    run_units(UNITS, _Counting(fail="1/free/toy/7"), tmp_path)
    assert bars[0].kwargs == {"total": 6, "initial": 0, "desc": "units", "unit": "unit", "disable": False,
                              "dynamic_ncols": True}  # shown on a terminal only
    postfix = ("postfix", {"failed": 1, "refresh": False})
    assert bars[0].calls == ["update"] * 3 + [postfix, "update", postfix, "update", postfix, "update", postfix,
                                              "close"]
    run_units(UNITS, _toy, tmp_path, progress=False, description="episodes")
    assert bars[1].kwargs == {"total": 6, "initial": 5, "desc": "episodes", "unit": "unit", "disable": True,
                              "dynamic_ncols": True}
    assert bars[1].calls == ["update", "close"]


def test_the_report_names_the_backend_that_ran(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr("experiments.runner.core.make_backend", lambda options: _OtherBackend(options.workers))
    assert run_units(UNITS[:1], _toy, tmp_path, progress=False).backend == "other"


_KILLED_RUN = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    sys.path.insert(0, {test_dir!r})
    import test_runner as t

    def execute(unit, out_dir):
        if unit.key == "1/free/toy/7":
            (out_dir / "1-free.bin").write_bytes(b"half a fi")  # a partial write ...
            os.kill(os.getpid(), signal.SIGKILL)                # ... and the process dies
        return t._toy(unit, out_dir)

    t.run_units(t.UNITS, execute, Path(sys.argv[1]), run_info={{"name": "toy"}}, progress=False)
""")


def test_resume_after_a_killed_run_equals_an_uninterrupted_run(tmp_path) -> None:
    run_units(UNITS, _toy, tmp_path / "clean", run_info={"name": "toy"}, progress=False)
    script = _KILLED_RUN.format(test_dir=str(Path(__file__).parent))
    killed = subprocess.run([sys.executable, "-c", script, str(tmp_path / "killed")], capture_output=True)
    assert killed.returncode == -9
    # The killed run wrote its manifest once, at the start; the journal beside it holds
    # the latest state, and load_manifest replays it.
    path = tmp_path / "killed" / "manifest.json"
    assert [e["status"] for e in json.loads(path.read_text())["units"]] == ["pending"] * 6
    assert len(journal_path(path).read_bytes().splitlines()) == 2
    assert [e["status"] for e in load_manifest(path)["units"]] == ["complete"] * 2 + ["pending"] * 4
    resumed = _Counting()
    run_units(UNITS, resumed, tmp_path / "killed", run_info={"name": "toy"}, progress=False)
    assert resumed.calls == [u.key for u in UNITS[2:]]
    assert _snapshot(tmp_path / "killed") == _snapshot(tmp_path / "clean")
    assert not journal_path(path).exists()


def _toy_chunk(units, out_dir: Path) -> list[UnitResult]:
    return [_toy(u, out_dir) for u in units]


def _chunk_sizes_seen(sizes: list[int]):
    def execute(units, out_dir: Path) -> list[UnitResult]:
        sizes.append(len(units))
        assert len({(u.scenario, u.algorithm) for u in units}) == 1  # one key per chunk
        return _toy_chunk(units, out_dir)
    return execute


@pytest.mark.parametrize("chunk_size", [1, 2, 5])
def test_chunked_units_write_the_files_of_single_units(tmp_path, chunk_size) -> None:
    run_units(UNITS, _toy, tmp_path / "single", progress=False)
    sizes: list[int] = []
    report = run_units(UNITS, None, tmp_path / "chunked", progress=False, execute_chunk=_chunk_sizes_seen(sizes),
                       chunk_size=chunk_size)
    assert report.ok and report.executed == [u.key for u in UNITS]
    # 3 units per scenario: chunks never mix scenarios.
    assert sorted(sizes) == sorted([min(chunk_size, 3 - i) for _ in range(2) for i in range(0, 3, chunk_size)])
    single, chunked = load_manifest(tmp_path / "single" / "manifest.json"), \
        load_manifest(tmp_path / "chunked" / "manifest.json")
    assert chunked["units"] == single["units"] and chunked["chunk_size"] == chunk_size
    assert "chunk_size" not in single
    for name in ("0-free.bin", "2-following.bin"):
        assert (tmp_path / "single" / name).read_bytes() == (tmp_path / "chunked" / name).read_bytes()


def _failing_chunk(units, out_dir: Path) -> list[UnitResult]:
    if any(u.driver_id == "1" for u in units):
        raise ValueError("chunk failure")
    return _toy_chunk(units, out_dir)


def test_a_failing_chunk_fails_its_units_and_a_rerun_resumes(tmp_path) -> None:
    report = run_units(UNITS, None, tmp_path, progress=False, execute_chunk=_failing_chunk, chunk_size=2)
    assert sorted(report.failed) == ["0/following/toy/7", "0/free/toy/7", "1/following/toy/7", "1/free/toy/7"]
    assert all(e.startswith("ValueError: chunk failure (test_runner.py:") for e in report.failed.values())
    again = run_units(UNITS, None, tmp_path, progress=False, execute_chunk=_toy_chunk, chunk_size=3)
    assert again.ok and sorted(again.skipped) == ["2/following/toy/7", "2/free/toy/7"]


def test_chunk_arguments_are_checked(tmp_path) -> None:
    with pytest.raises(ConfigError, match="pass exactly one of execute and execute_chunk"):
        run_units(UNITS, _toy, tmp_path, execute_chunk=_toy_chunk)
    with pytest.raises(ConfigError, match="chunk_size = 0 must be a positive integer"):
        run_units(UNITS, None, tmp_path, execute_chunk=_toy_chunk, chunk_size=0)


def test_another_run_is_named_by_the_settings_that_differ_not_a_raw_dict(tmp_path) -> None:
    run_units(UNITS[:1], _toy, tmp_path, run_info={"settings": {"seed": 0, "exp": True}, "pairs": [["a", "1"]]},
              progress=False)
    with pytest.raises(ConfigError) as caught:
        run_units(UNITS[:1], _toy, tmp_path, run_info={"settings": {"seed": 3, "exp": True}, "pairs": [["a", "1"]]},
                  progress=False)
    assert str(caught.value) == (f"{tmp_path} holds another run (manifest.json: settings.seed 0 there, 3 now); "
                                 "rerun with the same arguments to resume, or choose another output folder")
