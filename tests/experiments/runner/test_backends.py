"""The runner's backends and lock: options, local workers, Ray, identical bytes, the lock file."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from experiments.runner.backends import BackendError, LocalBackend, RunnerOptions, make_backend
from experiments.cli import main
from experiments.runner.core import LOCK_FILE, OutputLockedError, UnitResult, WorkUnit, load_manifest, output_lock, \
    run_units
from hwp_env.errors import ConfigError

UNITS = [WorkUnit(str(d), d, scenario, "toy", 5) for d in range(4) for scenario in ("free", "following")]
FAILING = "2/free/toy/5"


def toy(unit: WorkUnit, out_dir: Path) -> UnitResult:
    """One file of seeded random bytes per unit, written atomically (module level: picklable)."""
    data = np.random.default_rng(unit.seed_sequence()).integers(0, 256, 4000, dtype=np.uint8).tobytes()
    name = f"{unit.driver_id}-{unit.scenario}.bin"
    tmp = out_dir / f".{name}.tmp-{os.getpid()}"
    tmp.write_bytes(data)
    os.replace(tmp, out_dir / name)
    return UnitResult(files=(name,), summary={"first_byte": data[0]})


def toy_failing(unit: WorkUnit, out_dir: Path) -> UnitResult:
    if unit.key == FAILING:
        raise RuntimeError("injected failure")
    return toy(unit, out_dir)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.endswith(".timing.json")}  # wall times (docs/runner.md)


def test_runner_options_are_validated_in_one_line():
    assert RunnerOptions() == RunnerOptions("local", 1, None)
    with pytest.raises(ConfigError, match=r"--backend 'slurm' is unknown; use one of local, ray"):
        RunnerOptions("slurm")
    with pytest.raises(ConfigError, match=r"--workers 0 is invalid; give a number of processes >= 1"):
        RunnerOptions(workers=0)
    with pytest.raises(ConfigError, match=r"--ray-address 10.0.0.1:6379 needs --backend ray"):
        RunnerOptions(ray_address="10.0.0.1:6379")
    assert isinstance(make_backend(RunnerOptions(workers=3)), LocalBackend)


def test_local_workers_give_the_bytes_of_a_serial_run_whatever_the_priority(tmp_path):
    serial = run_units(UNITS, toy, tmp_path / "serial", run_info={"n": 1}, progress=False)
    parallel = run_units(UNITS, toy, tmp_path / "parallel", run_info={"n": 1}, workers=2, progress=False,
                         priority=lambda u: u.driver_index)  # last drivers first
    assert serial.ok and parallel.ok and parallel.backend == "local"
    assert parallel.executed == [u.key for u in UNITS]
    assert _snapshot(tmp_path / "serial") == _snapshot(tmp_path / "parallel")
    assert not (tmp_path / "serial" / LOCK_FILE).exists()  # a finished run removes its lock
    assert "8 units: 8 run now (0 failed), 0 already complete, 0 remaining" in parallel.summary_line()


def test_a_failing_unit_in_a_worker_does_not_stop_the_others_and_only_it_is_retried(tmp_path):
    out = tmp_path / "run"
    report = run_units(UNITS, toy_failing, out, workers=2, progress=False)
    assert list(report.failed) == [FAILING]
    assert report.failed[FAILING].startswith("RuntimeError: injected failure (test_backends.py:")
    statuses = {e["key"]: e["status"] for e in load_manifest(out / "manifest.json")["units"]}
    assert statuses.pop(FAILING) == "failed" and set(statuses.values()) == {"complete"}
    retry = run_units(UNITS, toy, out, workers=2, progress=False)
    assert retry.ok and retry.executed == [FAILING] and len(retry.skipped) == len(UNITS) - 1
    run_units(UNITS, toy, tmp_path / "clean", progress=False)
    assert _snapshot(out) == _snapshot(tmp_path / "clean")


def test_the_lock_is_reentrant_in_a_process_and_exclusive_across_processes(tmp_path):
    with output_lock(tmp_path / "out") as out:
        assert (out / LOCK_FILE).read_text().strip() == str(os.getpid())
        with output_lock(out):  # a command locks its folder around run_units, which locks it again
            run_units(UNITS[:1], toy, out, progress=False)
        assert (out / LOCK_FILE).exists()
        holder = subprocess.run(
            [sys.executable, "-c", textwrap.dedent(f"""
                from experiments.runner.core import output_lock
                try:
                    with output_lock({str(out)!r}):
                        print("locked")
                except Exception as exc:
                    print(type(exc).__name__, exc)
            """)], capture_output=True, text=True, check=True)
        assert holder.stdout.strip() == (f"OutputLockedError {out} is in use by another hwp run (pid {os.getpid()}); "
                                         "wait for it or choose another --out")
    assert not (out / LOCK_FILE).exists()
    # A stale lock file of a dead run (no flock held) does not block.
    (out / LOCK_FILE).write_text("999999\n")
    with output_lock(out):
        assert (out / LOCK_FILE).read_text().strip() == str(os.getpid())
    assert issubclass(OutputLockedError, ConfigError)


def test_ray_missing_is_one_line_before_any_output(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(BackendError, match=r"needs Ray, which is not installed; pip install 'hwp\[cluster\]'"):
        make_backend(RunnerOptions("ray", 2))
    out = tmp_path / "out"
    assert main(["manual", "--population", "random:2", "--out", str(out), "--backend", "ray"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hwp manual: error: --backend ray needs Ray")
    assert not out.exists()


def test_ray_backend_gives_the_bytes_of_the_local_backend_and_reports_failures(tmp_path):
    pytest.importorskip("ray")
    run_units(UNITS, toy, tmp_path / "local", progress=False)
    # Ray workers import this module by name (tests.experiments.test_backends) from the driver's sys.path.
    report = run_units(UNITS, toy_failing, tmp_path / "ray", backend="ray", workers=2, progress=False)
    assert report.backend == "ray" and list(report.failed) == [FAILING]
    assert "RuntimeError: injected failure" in report.failed[FAILING]
    retry = run_units(UNITS, toy, tmp_path / "ray", backend="ray", workers=2, progress=False)
    assert retry.executed == [FAILING]
    assert _snapshot(tmp_path / "ray") == _snapshot(tmp_path / "local")
    import ray

    assert not ray.is_initialized()  # the backend shut down the Ray it started
