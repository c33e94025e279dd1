from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from experiments.runner.core import UnitResult, WorkUnit, load_manifest, run_units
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


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_manifest_records_every_unit_in_order(tmp_path) -> None:
    report = run_units(UNITS, _toy, tmp_path, run_info={"name": "toy"}, progress=False)
    assert report.ok and report.executed == [u.key for u in UNITS] and report.skipped == []
    manifest = load_manifest(tmp_path / "manifest.json")
    assert manifest["run"] == {"name": "toy"}
    assert [e["key"] for e in manifest["units"]] == [u.key for u in UNITS]
    entry = manifest["units"][0]
    assert entry["status"] == "complete" and entry["error"] is None
    assert entry["files"][0]["path"] == "0-free.bin" and entry["files"][0]["bytes"] == 1000
    assert len(entry["files"][0]["sha256"]) == 64 and "first_byte" in entry["summary"]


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
