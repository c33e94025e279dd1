"""The resumable experiment runner: units of work in, one set of files per unit out.

A :class:`WorkUnit` is one episode or calibration; a function ``execute(unit, out_dir) ->
UnitResult`` runs it and writes its files atomically. :func:`run_units` calls it for every
unit not already complete in the folder (serially, in worker processes or on Ray:
:mod:`experiments.runner.backends`), records each finished unit in the folder's manifest
(:mod:`experiments.runner.manifest`: ``manifest.json`` plus an append-only journal while a
run goes) and holds the folder's lock (:func:`output_lock`) meanwhile. Seeds come from the
unit, never from the order of execution, so every backend and worker count writes the same
bytes. The manifest format, the resume rules, durability and the lock: docs/runner.md.
"""

from __future__ import annotations

import errno
import fcntl
import functools
import json
import os
import re
import time
import traceback
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from experiments.runner.backends import Backend, RunnerOptions, make_backend
from experiments.runner.manifest import MANIFEST_SCHEMA, ManifestWriter, load_manifest
from experiments.runner.progress import heartbeat, progress_mode, stage_line
from experiments.runner.timing import describe_runs, record_run, timing_path
from hwp_env.io import check_output_folder, ensure_folder, file_sha256
from hwp_env.errors import ConfigError, HwpError, LogFormatError
from hwp_env.checks import show_value
from hwp_env.messages import echo, plural

__all__ = [
    "MANIFEST_SCHEMA",
    "WorkUnit",
    "UnitResult",
    "RunReport",
    "RunnerOptions",
    "OutputLockedError",
    "output_lock",
    "run_units",
    "load_manifest",
]

LOCK_FILE = ".hwp.lock"
_KEY_PART = re.compile(r"[A-Za-z0-9_.-]+")


def _stable_id(text: str) -> int:
    """A process-independent integer for a string (``hash()`` is salted per process)."""
    return zlib.crc32(text.encode("utf-8"))


@dataclass(frozen=True)
class WorkUnit:
    """One episode to run.

    Attributes:
        driver_id: Driver (file-name safe: letters, digits, ``_``, ``.``, ``-``).
        driver_index: Position of the driver in its population (enters the seed).
        scenario: Scenario name, e.g. ``"following"``.
        algorithm: Who drives, e.g. ``"human"`` or ``"P"``.
        seed: Base seed of the run, >= 0.
    """

    driver_id: str
    driver_index: int
    scenario: str
    algorithm: str
    seed: int

    def __post_init__(self) -> None:
        for name in ("driver_id", "scenario", "algorithm"):
            value = getattr(self, name)
            if not isinstance(value, str) or not _KEY_PART.fullmatch(value):
                raise ConfigError(f"{name} = {value!r} must be a non-empty name of letters, digits, '_', '.' or '-'")
        for name in ("driver_index", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ConfigError(f"{name} = {value!r} must be a non-negative integer")
            object.__setattr__(self, name, int(value))

    @property
    def key(self) -> str:
        """Unique name of the unit in a manifest."""
        return f"{self.driver_id}/{self.scenario}/{self.algorithm}/{self.seed}"

    def seed_sequence(self) -> np.random.SeedSequence:
        """The unit's own seed sequence (independent of execution order and worker)."""
        return np.random.SeedSequence(
            (self.seed, self.driver_index, _stable_id(self.scenario), _stable_id(self.algorithm)))


@dataclass(frozen=True)
class UnitResult:
    """What ``execute`` returns.

    Attributes:
        files: Paths of the files written, relative to ``out_dir`` (POSIX style).
        summary: JSON-serialisable facts about the unit for the manifest (no timings, so
            reruns are identical).
    """

    files: tuple[str, ...]
    summary: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class RunReport:
    """Outcome of :func:`run_units`.

    Attributes:
        manifest_path: The manifest written.
        executed: Keys of the units run now, in the given order.
        skipped: Keys of the units found complete and not rerun.
        failed: Key -> one-line error of the units that raised.
        backend: Name of the backend that ran them.
        elapsed_s: Wall time of the run [s] (not in the manifest: reruns stay identical).
        runs: Every run into the folder so far, this one last (the timing file beside the
            manifest, :mod:`experiments.runner.timing`).
    """

    manifest_path: Path
    executed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    backend: str = "local"
    elapsed_s: float = 0.0
    runs: list[dict[str, Any]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed

    @property
    def total_elapsed_s(self) -> float:
        """Wall time of every run into the folder [s] (the original run and each resume)."""
        return float(sum(r["elapsed_s"] for r in self.runs)) if self.runs else self.elapsed_s

    def time_line(self) -> str:
        """``"251 s"``, or ``"257 s in 2 runs (first 251 s, resumed 6 s)"`` after a resume."""
        return describe_runs(self.runs or [{"elapsed_s": self.elapsed_s}])

    def summary_line(self) -> str:
        """``"12 units: 9 run now (1 failed), 3 already complete, 0 remaining; 41.2 units/min (local)"``."""
        total = len(self.executed) + len(self.skipped)
        rate = len(self.executed) / self.elapsed_s * 60.0 if self.elapsed_s > 0 else 0.0
        return (f"{plural(total, 'unit')}: {len(self.executed)} run now ({len(self.failed)} failed), "
                f"{len(self.skipped)} already complete, {len(self.failed)} remaining; "
                f"{rate:.1f} units/min ({self.backend})")


class OutputLockedError(ConfigError):
    """Another hwp run holds the output folder."""


#: Locks this process holds: resolved folder -> [file descriptor, depth].
_HELD_LOCKS: dict[Path, list[int]] = {}


@contextmanager
def output_lock(out_dir: str | os.PathLike[str]) -> Iterator[Path]:
    """Hold the exclusive lock of ``out_dir`` (created if missing) for the ``with`` block.

    Re-entrant within one process (a command may lock its folder around
    :func:`run_units`, which locks it again).

    Raises:
        OutputLockedError: Another process holds it.
    """
    out = ensure_folder(check_output_folder(out_dir))
    key = out.resolve()
    if key in _HELD_LOCKS:
        _HELD_LOCKS[key][1] += 1
        try:
            yield out
        finally:
            _HELD_LOCKS[key][1] -= 1
        return
    path = out / LOCK_FILE
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise ConfigError(f"cannot lock {out} ({exc.strerror}); choose another --out") from None
            try:
                pid = path.read_text(encoding="ascii").strip() or "unknown"
            except OSError:
                pid = "unknown"
            raise OutputLockedError(f"{out} is in use by another hwp run (pid {pid}); "
                                    "wait for it or choose another --out") from None
        # The holder before us may have removed the file between our open and our lock:
        # then we locked an orphaned inode and must retry on the new file.
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode("ascii"))
    _HELD_LOCKS[key] = [fd, 1]
    try:
        yield out
    finally:
        del _HELD_LOCKS[key]
        # Unlink while still holding the lock, then release (see the retry above).
        path.unlink(missing_ok=True)
        os.close(fd)


def _entry(unit: WorkUnit, status: str = "pending", files: Sequence[Mapping[str, Any]] = (),
           summary: Mapping[str, Any] | None = None, error: str | None = None) -> dict[str, Any]:
    return {"key": unit.key, "driver_id": unit.driver_id, "driver_index": unit.driver_index,
            "scenario": unit.scenario, "algorithm": unit.algorithm, "seed": unit.seed,
            "status": status, "files": list(files), "summary": dict(summary or {}), "error": error}


def _file_records(out_dir: Path, files: Iterable[str]) -> list[dict[str, Any]]:
    records = []
    for name in files:
        path = out_dir / name
        if not path.is_file():
            raise LogFormatError(f"execute reported {name} but {path} does not exist; fix the unit function")
        records.append({"path": Path(name).as_posix(), "bytes": path.stat().st_size, "sha256": file_sha256(path)})
    return records


def _is_complete(entry: Mapping[str, Any] | None, unit: WorkUnit, out_dir: Path,
                 verify: Callable[[WorkUnit, Path, Sequence[str]], bool] | None) -> bool:
    if not entry or entry.get("status") != "complete" or not entry.get("files"):
        return False
    try:
        for record in entry["files"]:
            path = out_dir / record["path"]
            if not path.is_file() or path.stat().st_size != record["bytes"] or file_sha256(path) != record["sha256"]:
                return False
        return verify is None or bool(verify(unit, out_dir, [r["path"] for r in entry["files"]]))
    except (HwpError, OSError, KeyError, TypeError):
        # A damaged file or entry means "not complete": the unit is redone, not skipped.
        return False


def _one_line(exc: Exception) -> str:
    """An exception as the manifest's one-line error: type, message, where it was raised."""
    where = traceback.extract_tb(exc.__traceback__)[-1]
    message = " ".join(str(exc).split()) or type(exc).__name__
    return f"{type(exc).__name__}: {message} ({Path(where.filename).name}:{where.lineno})"


def _execute_one(execute: Callable[[WorkUnit, Path], UnitResult], unit: WorkUnit,
                 out_dir: Path) -> tuple[UnitResult | None, str | None]:
    """Runs one unit; an exception becomes a one-line error for the manifest."""
    try:
        result = execute(unit, out_dir)
    except Exception as exc:  # recorded as a failed unit and reported, never swallowed
        return None, _one_line(exc)
    if not isinstance(result, UnitResult):
        return None, f"execute returned {type(result).__name__}, expected UnitResult"
    return result, None


#: Episodes simulated together by default (an ``execute_chunk`` unit of work): enough
#: copies for the batched simulator's speed, few enough to share work among workers.
DEFAULT_CHUNK_SIZE = 128


def run_units(
    units: Sequence[WorkUnit],
    execute: Callable[[WorkUnit, Path], UnitResult] | None,
    out_dir: str | os.PathLike[str],
    *,
    run_info: Mapping[str, Any] | None = None,
    workers: int = 1,
    backend: str = "local",
    ray_address: str | None = None,
    options: RunnerOptions | None = None,
    verify: Callable[[WorkUnit, Path, Sequence[str]], bool] | None = None,
    priority: Callable[[WorkUnit], float] | None = None,
    progress: bool = True,
    description: str = "units",
    manifest_name: str = "manifest.json",
    execute_chunk: Callable[[Sequence[WorkUnit], Path], Sequence[UnitResult]] | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    chunk_key: Callable[[WorkUnit], Any] | None = None,
) -> RunReport:
    """Runs every unit not already complete in ``out_dir`` and keeps the manifest.

    Args:
        units: The units, in manifest order; keys must be unique.
        execute: ``execute(unit, out_dir) -> UnitResult``; writes the unit's files
            atomically and derives all randomness from ``unit.seed_sequence()``.
        out_dir: Output folder (created if missing), locked for the run.
        run_info: JSON-serialisable description of the run (population, configs, ...). A
            rerun into a folder whose manifest has another ``run`` is refused.
        workers: Parallel units; 1 runs in this process (local backend).
        backend: ``"local"`` or ``"ray"`` (:mod:`experiments.runner.backends`).
        ray_address: Existing Ray cluster (``ray`` backend); ``None`` starts a local Ray.
        options: The three above in one object (from the command line); overrides them.
        verify: Optional ``verify(unit, out_dir, files) -> bool`` deciding whether existing
            files load as complete (on top of the size and SHA-256 check).
        priority: Optional cost estimate per unit; pending units start in decreasing
            order of it (long units first keep workers busy). Output order is unaffected.
        progress: Report progress on stderr: a tqdm bar on a terminal, a line at the start
            and the end otherwise (:mod:`experiments.runner.progress`); ``False``: nothing.
        description: Label of the progress bar and lines.
        manifest_name: File name of the manifest in ``out_dir``.
        execute_chunk: Instead of ``execute`` (pass ``None`` there): ``execute_chunk(units,
            out_dir) -> [UnitResult per unit]`` runs several pending units together (one
            batched simulation of all of them). Each unit must still derive everything from
            its own seed, so the files do not depend on the chunking; a chunk that raises
            fails all its units.
        chunk_size: Pending units per chunk (``execute_chunk`` only; ``options.chunk_size``
            overrides it); stated in the manifest.
        chunk_key: Units of one chunk share this key (default: scenario and algorithm).

    Returns:
        A :class:`RunReport`; failed units are recorded in the manifest with their error.

    Raises:
        ConfigError: Duplicate unit keys, bad runner options, or ``out_dir`` holds another run.
        OutputLockedError: Another run holds ``out_dir``.
        BackendError: The backend is unavailable or a worker process died.
        LogFormatError: An existing manifest is unreadable.
    """
    units = list(units)
    if (execute is None) == (execute_chunk is None):
        raise ConfigError("pass exactly one of execute and execute_chunk")
    if options is not None and options.chunk_size is not None:
        chunk_size = options.chunk_size
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ConfigError(f"chunk_size = {chunk_size!r} must be a positive integer")
    keys = [u.key for u in units]
    if len(set(keys)) != len(keys):
        duplicate = next(k for k in keys if keys.count(k) > 1)
        raise ConfigError(f"duplicate work unit {duplicate!r}; every (driver, scenario, algorithm, seed) once")
    if options is None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ConfigError(f"workers = {workers!r} must be a positive integer")
        options = RunnerOptions(backend, workers, ray_address)
    runner = make_backend(options)  # a missing Ray fails here, before anything is written
    run = json.loads(json.dumps(dict(run_info or {})))  # normalise (tuples -> lists) and check
    with output_lock(out_dir) as out:
        chunking = None if execute_chunk is None else (execute_chunk, chunk_size, chunk_key or _default_chunk_key)
        return _run_locked(units, keys, execute, out, run, runner, verify, priority, progress, description,
                           manifest_name, chunking)


def _default_chunk_key(unit: WorkUnit) -> tuple[str, str]:
    return unit.scenario, unit.algorithm


def _chunks(pending: Sequence[WorkUnit], size: int, key: Callable[[WorkUnit], Any],
            workers: int = 1) -> list[tuple[WorkUnit, ...]]:
    """Pending units in chunks of at most ``size`` with one key each, in pending order.

    A group smaller than ``size * workers`` is split evenly into ``workers`` chunks (or
    fewer), so every worker gets some of it.
    """
    groups: dict[Any, list[WorkUnit]] = {}
    for unit in pending:
        groups.setdefault(key(unit), []).append(unit)
    chunks = []
    for g in groups.values():
        step = max(1, min(size, -(-len(g) // workers)))
        chunks += [tuple(g[i:i + step]) for i in range(0, len(g), step)]
    order = {u.key: i for i, u in enumerate(pending)}
    return sorted(chunks, key=lambda c: order[c[0].key])


def _execute_chunk(execute_chunk: Callable[[Sequence[WorkUnit], Path], Sequence[UnitResult]],
                   chunk: tuple[WorkUnit, ...], out_dir: Path) -> list[tuple[UnitResult | None, str | None]]:
    """Runs one chunk; an exception fails every unit of it with the one-line error."""
    try:
        results = list(execute_chunk(chunk, out_dir))
    except Exception as exc:  # recorded as failed units and reported, never swallowed
        return [(None, _one_line(exc))] * len(chunk)
    if len(results) != len(chunk):
        return [(None, f"execute_chunk returned {len(results)} results for {len(chunk)} units")] * len(chunk)
    return [(r, None) if isinstance(r, UnitResult) else
            (None, f"execute_chunk returned {type(r).__name__}, expected UnitResult") for r in results]


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(_flat(item, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix or "run": value}


def _run_difference(old: Any, new: Mapping[str, Any], shown: int = 3) -> str:
    """What differs between a recorded and a new run, as a user reads it:
    ``"seed 0 there, 3 now"`` (at most ``shown`` settings; long values cut)."""
    before, after = _flat(old), _flat(new)
    keys = [k for k in [*before, *(k for k in after if k not in before)] if before.get(k) != after.get(k)]
    def text(values: dict[str, Any], key: str) -> str:
        if key not in values:
            return "unset"
        value = values[key]
        if isinstance(value, str):
            return echo(value)
        shown_value = show_value(value) if isinstance(value, (bool, int, float)) else json.dumps(value, default=str)
        return shown_value if len(shown_value) <= 60 else f"{shown_value[:60]}..."

    parts = [f"{k} {text(before, k)} there, {text(after, k)} now" for k in keys[:shown]]
    more = f" and {plural(len(keys) - shown, 'other setting')}" if len(keys) > shown else ""
    return "; ".join(parts) + more if parts else "a different run"


def _run_locked(units: list[WorkUnit], keys: list[str], execute: Callable[[WorkUnit, Path], UnitResult],
                out: Path, run: dict[str, Any], runner: Backend,
                verify: Callable[[WorkUnit, Path, Sequence[str]], bool] | None,
                priority: Callable[[WorkUnit], float] | None, progress: bool, description: str,
                manifest_name: str, chunking: tuple[Any, int, Any] | None = None) -> RunReport:
    started = time.perf_counter()
    manifest_path = out / manifest_name
    old_entries: dict[str, Mapping[str, Any]] = {}
    if manifest_path.exists():
        old = load_manifest(manifest_path)
        if old.get("run") != run:
            raise ConfigError(f"{out} holds another run ({manifest_name}: {_run_difference(old.get('run'), run)}); "
                              "rerun with the same arguments to resume, or choose another output folder")
        old_entries = {e.get("key"): e for e in old["units"] if isinstance(e, dict)}

    report = RunReport(manifest_path=manifest_path, backend=runner.name)
    entries: dict[str, Mapping[str, Any]] = {}
    pending: list[WorkUnit] = []
    for unit in units:
        previous = old_entries.get(unit.key)
        if _is_complete(previous, unit, out, verify):
            entries[unit.key] = previous
            report.skipped.append(unit.key)
        else:
            entries[unit.key] = _entry(unit)
            pending.append(unit)
    if priority is not None:
        pending.sort(key=lambda u: -float(priority(u)))  # stable: ties keep unit order

    manifest = ManifestWriter(manifest_path, run, keys, chunk_size=None if chunking is None else chunking[1])
    manifest.start(entries)  # every unit, in unit order; then one journal line per finished unit

    def record(unit: WorkUnit, result: UnitResult | None, error: str | None) -> None:
        if error is None:
            try:
                files = _file_records(out, result.files)
            except HwpError as exc:
                error = str(exc)
        if error is None:
            manifest.record(_entry(unit, "complete", files, result.summary))
        else:
            manifest.record(_entry(unit, "failed", error=error))
            report.failed[unit.key] = error

    mode = progress_mode(progress)
    bar = tqdm(total=len(units), initial=len(units) - len(pending), desc=description, unit="unit",
               disable=mode != "bar", dynamic_ncols=True)
    if mode == "lines":
        stage_line(mode, f"{description}: {len(pending)} of {len(units)} units to run "
                         f"({len(units) - len(pending)} already complete; {runner.name}, {runner.workers} worker(s))")
    executed: set[str] = set()
    if chunking is None:
        task = functools.partial(_execute_one, execute, out_dir=out)
        work: list[Any] = pending
    else:
        execute_chunk, size, key = chunking
        task = functools.partial(_execute_chunk, execute_chunk, out_dir=out)
        work = _chunks(pending, size, key, runner.workers)
    try:
        with heartbeat(bar, mode):
            for item, outcome in runner.run(task, work):
                done = zip((item,), (outcome,)) if chunking is None else zip(item, outcome)
                for unit, (result, error) in done:
                    record(unit, result, error)
                    executed.add(unit.key)
                    bar.update()
                if report.failed:
                    bar.set_postfix(failed=len(report.failed), refresh=False)
    finally:
        bar.close()
        # Also when a worker died or the run was interrupted: the manifest then holds every
        # unit finished so far, and the journal is gone.
        manifest.close()
        report.executed = [k for k in keys if k in executed]
        report.elapsed_s = time.perf_counter() - started
        report.runs = record_run(timing_path(manifest_path), report.elapsed_s, executed=len(report.executed),
                                 skipped=len(report.skipped), failed=len(report.failed), backend=runner.name,
                                 workers=runner.workers)
    if mode == "lines":
        stage_line(mode, f"{description}: done in {report.elapsed_s:.1f} s; {report.summary_line()}")
    return report
