"""The episode recorder: a Gymnasium wrapper writing one ``hwp.episode/1`` log per episode.

The formats, the writer and the loader are :mod:`hwp_env.logs`; the loader names are
re-exported here, where ``docs/log-format.md`` has always documented them. With
``checkpoint_interval_s`` the recorder also makes the episode in progress durable: at most
that often (wall clock) it rewrites the episode's file atomically as a loadable partial log
(``complete: false``), so a killed process loses at most one interval (``hwp drive``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import operator
import os
import re
import shutil
import tempfile
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
import pandas as pd

from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError, HwpError, LogFormatError
from hwp_env.io import atomic_move, ensure_folder
from hwp_env.logs import (
    EPISODE_INFO_KEYS,
    EPISODE_SCHEMA,
    GAZE_AOIS,
    GAZE_SCHEMA,
    LOG_FORMAT_DOC,
    Column,
    EpisodeLog,
    TableLog,
    encode_metadata,
    glob_escape,
    load_episode,
    load_episodes,
    load_table,
    write_table,
)

__all__ = ["EpisodeRecorder", "episode_metadata", "episode_frame", "StagedFiles", "StagedRecording", "staged_files", "record_episode_atomically",
           "EPISODE_SCHEMA", "EPISODE_INFO_KEYS", "GAZE_AOIS", "GAZE_SCHEMA",
           "EpisodeLog", "TableLog", "load_episode", "load_episodes", "load_table", "write_table"]

# --------------------------------------------------------------------------- recorder

# Metadata keys the recorder fills in itself; extra_metadata must not override them.
_RESERVED_METADATA = frozenset(EPISODE_SCHEMA.metadata_names)
_get_info_values = operator.itemgetter(*EPISODE_INFO_KEYS)
_NAN = float("nan")


class EpisodeRecorder(gymnasium.Wrapper):
    """Writes every episode of the wrapped env to ``<directory>/<name_prefix>-<NNNN>.parquet``.

    One row per ``reset()``/``step()`` info dict (see :data:`EPISODE_SCHEMA` and
    ``docs/log-format.md``). An episode is written when a step returns ``terminated`` or
    ``truncated`` (metadata ``complete: true``). An episode still in progress when
    ``close()`` or a new ``reset()`` is called is written with ``complete: false``, so
    nothing is lost; an episode with no step at all (only the reset row) is discarded.
    Files are written atomically (:func:`write_table`).

    Args:
        env: Env with a 2-dimensional ``Box`` action space whose ``info`` dicts hold every
            key of :data:`EPISODE_INFO_KEYS` (extra keys are ignored).
        directory: Output directory, created if missing. It must not already hold
            ``<name_prefix>-*.parquet`` files, so runs are never mixed or overwritten.
        name_prefix: File-name prefix.
        extra_metadata: JSON-serialisable entries added to every file's metadata (e.g. a
            driver id); they may not reuse a key of the episode metadata.
        checkpoint_interval_s: If set, during an episode the file is rewritten (atomically,
            ``complete: false``) whenever this much wall-clock time has passed since the last
            write and a step has been added [s]; ``None`` writes only at the episode's end.
        background_checkpoints: write checkpoints on a worker thread (the table is built on
            the caller's thread, the Parquet write and fsync, which release the GIL, run
            beside it), so a real-time loop is not held up; a checkpoint due while the
            previous one is still being written is skipped. The final write waits for it.

    Attributes:
        written_paths: Paths of the files written so far, in order.

    Raises:
        ConfigError: Bad ``name_prefix``, ``extra_metadata`` or action space, or
            ``directory`` already holds logs with this prefix.
    """

    def __init__(
        self,
        env: gymnasium.Env,
        directory: str | os.PathLike[str],
        name_prefix: str = "episode",
        extra_metadata: Mapping[str, Any] | None = None,
        checkpoint_interval_s: float | None = None,
        background_checkpoints: bool = False,
    ) -> None:
        super().__init__(env)
        if checkpoint_interval_s is not None:
            check_scalar(checkpoint_interval_s, "checkpoint_interval_s", min_val=0.0,
                         include_boundaries="right", unit="s")
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name_prefix):
            raise ConfigError(
                f"name_prefix {name_prefix!r} is not a plain file-name prefix; "
                "use letters, digits, '_', '.' or '-'"
            )
        extra = _checked_extra(extra_metadata or {})
        space = env.action_space
        if not isinstance(space, gymnasium.spaces.Box) or space.shape != (2,):
            raise ConfigError(
                "EpisodeRecorder logs action_0 and action_1 and needs a Box action space of shape (2,), "
                f"got {space}"
            )
        self.directory = Path(directory)
        ensure_folder(self.directory)
        existing = sorted(self.directory.glob(f"{glob_escape(name_prefix)}-*.parquet"))
        if existing:
            raise ConfigError(
                f"{self.directory} already holds {len(existing)} log(s) named {name_prefix}-*.parquet "
                f"(e.g. {existing[0].name}); choose an empty directory or another name_prefix"
            )
        self.name_prefix = name_prefix
        self.extra_metadata = extra
        self.checkpoint_interval_s = checkpoint_interval_s
        self.background_checkpoints = background_checkpoints
        self._writer: threading.Thread | None = None
        self._writer_error: BaseException | None = None
        self.written_paths: list[Path] = []
        #: Partial writes (checkpoints) of the episodes so far.
        self.checkpoint_count = 0
        self._episode_index = 0
        self._recording = False
        self._clear()

    @property
    def episode_path(self) -> Path:
        """The file the current (or next) episode is written to."""
        return self.directory / f"{self.name_prefix}-{self._episode_index:04d}.parquet"

    def update_metadata(self, entries: Mapping[str, Any]) -> None:
        """Add or replace ``extra_metadata`` entries (e.g. a frame-timing summary); they go into
        every later write, checkpoints included.

        Raises:
            ConfigError: A reserved key or a value that is not JSON serialisable.
        """
        self.extra_metadata = _checked_extra({**self.extra_metadata, **entries})

    def checkpoint(self) -> Path | None:
        """Write the episode in progress now (``complete: false``); returns its path, or
        ``None`` when there is no step to write yet. The next write replaces the file."""
        self._last_write = time.monotonic()
        if not self._recording or len(self._rows) < 2:
            return None
        self._raise_writer_error()
        if self.background_checkpoints:
            if self._writer is not None and self._writer.is_alive():
                return None
            frame, path, metadata = self._prepare(complete=False, terminated=False, truncated=False)
            self._writer = threading.Thread(target=self._write_in_background, args=(frame, path, metadata),
                                            name="hwp-checkpoint", daemon=True)
            self._writer.start()
            self.checkpoint_count += 1
            return path
        self.checkpoint_count += 1
        return self._write(complete=False, terminated=False, truncated=False)

    def _write_in_background(self, frame: pd.DataFrame, path: Path, metadata: dict[str, Any]) -> None:
        try:
            write_table(frame, path, EPISODE_SCHEMA, metadata)
        except BaseException as exc:  # re-raised on the caller's thread at the next write
            self._writer_error = exc

    def _raise_writer_error(self) -> None:
        if self._writer is not None and not self._writer.is_alive():
            self._writer = None
        error, self._writer_error = self._writer_error, None
        if error is not None:
            raise error

    def _join_writer(self) -> None:
        if self._writer is not None:
            self._writer.join()
        self._raise_writer_error()

    # -- buffers: plain lists of Python objects; appending is the cheapest per-step option,
    # -- conversion to typed arrays happens once per episode.

    def _clear(self) -> None:
        self._rows: list[tuple[Any, ...]] = []
        self._action_0: list[Any] = []
        self._action_1: list[Any] = []
        self._rewards: list[Any] = []
        self._seed: int | None = None
        self._config: dict[str, Any] = {}
        # Columns already converted to arrays (rows [0, _converted_rows)), so a checkpoint
        # converts only the rows added since the last one.
        self._chunks: dict[str, list[np.ndarray]] = {c.name: [] for c in EPISODE_SCHEMA.columns}
        self._converted_rows = 0

    def _append_info(self, info: Mapping[str, Any]) -> None:
        try:
            self._rows.append(_get_info_values(info))
        except KeyError:
            missing = [k for k in EPISODE_INFO_KEYS if k not in info]
            raise LogFormatError(
                f"the env's info dict lacks key(s) {missing} of {EPISODE_SCHEMA.id} "
                f"(row {len(self._rows)}); the env must report every key of EPISODE_INFO_KEYS"
            ) from None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if self._recording:
            self._finish(complete=False)
        obs, info = self.env.reset(seed=seed, options=options)
        self._append_info(info)
        self._action_0.append(_NAN)
        self._action_1.append(_NAN)
        self._rewards.append(_NAN)
        self._seed = seed
        config = getattr(self.env.unwrapped, "scenario_config", None)
        self._config = config.to_dict() if config is not None else {}
        self._recording = True
        self._last_write = time.monotonic()
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if not self._recording:
            raise gymnasium.error.ResetNeeded(
                "EpisodeRecorder: call reset() before step() (the episode has ended)"
            )
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._append_info(info)
        # Unpack now: callers may reuse and mutate one action array between steps.
        a0, a1 = action
        self._action_0.append(a0)
        self._action_1.append(a1)
        self._rewards.append(reward)
        if terminated or truncated:
            self._finish(complete=True, terminated=bool(terminated), truncated=bool(truncated))
        elif self.checkpoint_interval_s is not None and \
                time.monotonic() - self._last_write >= self.checkpoint_interval_s:
            self.checkpoint()
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        try:
            if self._recording:
                self._finish(complete=False)
        finally:
            super().close()

    def _finish(self, *, complete: bool, terminated: bool = False, truncated: bool = False) -> None:
        """Write the buffered episode (if it has at least one step) and clear the buffers."""
        try:
            if len(self._rows) < 2:
                return
            path = self._write(complete=complete, terminated=terminated, truncated=truncated)
            self.written_paths.append(path)
            self._episode_index += 1
        finally:
            self._recording = False
            self._clear()

    def _write(self, *, complete: bool, terminated: bool, truncated: bool) -> Path:
        self._join_writer()
        frame, path, metadata = self._prepare(complete=complete, terminated=terminated, truncated=truncated)
        write_table(frame, path, EPISODE_SCHEMA, metadata)
        self._last_write = time.monotonic()
        return path

    def _prepare(self, *, complete: bool, terminated: bool, truncated: bool) -> tuple[pd.DataFrame, Path, dict]:
        """The table, path and metadata of a write of the episode so far."""
        frame = self._frame()
        unwrapped = self.env.unwrapped
        spec = unwrapped.spec
        metadata = episode_metadata(
            self.extra_metadata, scenario_version=getattr(unwrapped, "SCENARIO_VERSION", "unknown"),
            env_id=spec.id if spec is not None else None, seed=self._seed, config=self._config,
            episode_index=self._episode_index, complete=complete, terminated=terminated, truncated=truncated,
            n_steps=len(frame) - 1, cases=getattr(unwrapped, "cases", None) or ())
        return frame, self.episode_path, metadata

    def _frame(self) -> pd.DataFrame:
        start, stop = self._converted_rows, len(self._rows)
        if stop > start:
            columns = dict(zip(EPISODE_INFO_KEYS, zip(*self._rows[start:stop])))
            columns["action_0"] = self._action_0[start:stop]
            columns["action_1"] = self._action_1[start:stop]
            columns["reward"] = self._rewards[start:stop]
            arrays = {c.name: _to_array(c, columns[c.name], row_offset=start) for c in EPISODE_SCHEMA.columns}
            for name, array in arrays.items():
                self._chunks[name].append(array)
            self._converted_rows = stop
        return pd.DataFrame({c.name: np.concatenate(self._chunks[c.name]) for c in EPISODE_SCHEMA.columns},
                            copy=False)


def _checked_extra(extra_metadata: Mapping[str, Any]) -> dict[str, Any]:
    extra = dict(extra_metadata)
    clash = sorted(_RESERVED_METADATA.intersection(extra))
    if clash:
        raise ConfigError(f"extra_metadata keys {clash} are reserved for the episode metadata; rename them")
    try:
        encode_metadata(extra)
    except (TypeError, ValueError) as exc:
        raise ConfigError(
            f"extra_metadata is not JSON serialisable ({exc}); pass plain numbers, strings, lists and dicts"
        ) from exc
    return extra


def episode_metadata(extra: Mapping[str, Any], *, scenario_version: Any, env_id: str | None, seed: int | None,
                     config: Mapping[str, Any], episode_index: int, complete: bool, terminated: bool,
                     truncated: bool, n_steps: int, cases: Sequence[Any]) -> dict[str, Any]:
    """The metadata of an ``hwp.episode/1`` log (:data:`EPISODE_SCHEMA`), in its key order.

    The one place that lays it out: :class:`EpisodeRecorder` (one env) and the batched
    rollouts (``experiments.rollout.drive_copies``) both write through it.
    """
    return {
        **extra,
        "schema": EPISODE_SCHEMA.id,
        "scenario_version": str(scenario_version),
        "env_id": env_id,
        "seed": seed,
        "config": dict(config),
        "episode_index": int(episode_index),
        "complete": bool(complete),
        "terminated": bool(terminated),
        "truncated": bool(truncated),
        "n_steps": int(n_steps),
        "cases": [dataclasses.asdict(case) for case in cases],
    }


def episode_frame(columns: Mapping[str, np.ndarray]) -> pd.DataFrame:
    """An ``hwp.episode/1`` table from one array per column (NaN where the env says None).

    The batched rollouts record the info keys as arrays (``BatchedScenario.info_arrays``);
    each column is cast to its schema dtype, refusing lossy casts, exactly as
    :class:`EpisodeRecorder` converts its buffered Python values.
    """
    missing = [c.name for c in EPISODE_SCHEMA.columns if c.name not in columns]
    if missing:
        raise LogFormatError(f"episode columns {missing} are missing (schema {EPISODE_SCHEMA.id})")
    return pd.DataFrame({c.name: _to_array(c, np.asarray(columns[c.name])) for c in EPISODE_SCHEMA.columns},
                        copy=False)


def _first_bad(values: Sequence[Any], ok: Any) -> int:
    return next((i for i, v in enumerate(values) if not ok(v)), 0)


def _to_array(column: Column, values: Sequence[Any], row_offset: int = 0) -> np.ndarray:
    """Convert one column's buffered Python values to its dtype, refusing lossy conversions
    (``row_offset``: the episode row of ``values[0]``, for the error message)."""
    dtype = np.dtype(column.dtype)
    if dtype.kind == "f":
        try:
            return np.array(values, dtype=dtype)  # None -> NaN
        except (TypeError, ValueError):
            row = _first_bad(values, lambda v: v is None or isinstance(v, (int, float, np.number)))
            raise _value_error(column, row_offset + row, values[row], "a number or None") from None
    raw = np.asarray(values)
    if dtype.kind == "b":
        if raw.dtype.kind != "b":
            row = _first_bad(values, lambda v: isinstance(v, (bool, np.bool_)))
            raise _value_error(column, row_offset + row, values[row], "a bool (None is not allowed)")
        return raw
    if raw.dtype.kind not in "iu":
        row = _first_bad(
            values, lambda v: isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))
        )
        raise _value_error(column, row_offset + row, values[row], "an int (None is not allowed; use -1)")
    limits = np.iinfo(dtype)
    if raw.size and (raw.min() < limits.min or raw.max() > limits.max):
        row = _first_bad(values, lambda v: limits.min <= v <= limits.max)
        raise _value_error(column, row_offset + row, values[row], f"an int in [{limits.min}, {limits.max}]")
    return raw.astype(dtype)


def _value_error(column: Column, row: int, value: Any, expected: str) -> LogFormatError:
    return LogFormatError(
        f"info key {column.name!r} is {value!r} in row {row} but column {column.name} ({column.dtype}) "
        f"needs {expected}; fix the env's info dict (see {LOG_FORMAT_DOC})"
    )




# --------------------------------------------------------------------------- atomic episode files


class StagedFiles:
    """What :func:`staged_files` yields: a hidden folder beside the target and the files to move.

    Attributes:
        folder: the hidden staging folder; write files here and name their targets with
            :meth:`add`. They are moved into place in the order added (the primary last).
        recorder: the :class:`EpisodeRecorder` of :func:`record_episode_atomically` (else ``None``).
    """

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.recorder: EpisodeRecorder | None = None
        self.companions: list[tuple[Path, Path]] = []

    def add(self, staged: str | os.PathLike[str], path: str | os.PathLike[str]) -> None:
        """Move ``staged`` (a file in :attr:`folder`) to ``path`` when the block ends."""
        self.companions.append((Path(staged), Path(path)))


#: What :func:`record_episode_atomically` yields (its recorder set).
StagedRecording = StagedFiles


@contextlib.contextmanager
def staged_files(path: str | os.PathLike[str]) -> Iterator[StagedFiles]:
    """Write files that belong together so that none is in place before all are written.

    They are written into a fresh hidden folder ``.tmp-<stem>-*`` beside ``path`` (the
    primary file, added last with :meth:`StagedFiles.add`); on a clean exit they are
    renamed into place in the order added, so a killed run leaves only the hidden folder
    (removed by the next attempt on the same ``path``) and never a primary that could be
    taken for complete. On an error nothing is moved.
    """
    path = Path(path)
    folder = ensure_folder(path.parent)
    prefix = f".tmp-{path.stem}-"
    for stale in folder.glob(f"{glob_escape(prefix)}*"):
        shutil.rmtree(stale, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=folder))
    try:
        stage = StagedFiles(tmp)
        yield stage
        for staged, target in stage.companions:
            atomic_move(staged, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def record_episode_atomically(env: gymnasium.Env, path: str | os.PathLike[str], *,
                              name_prefix: str | None = None,
                              extra_metadata: Mapping[str, Any] | None = None) -> Iterator[StagedFiles]:
    """Record exactly one episode of ``env`` and rename its log to ``path`` when the block ends.

    :func:`staged_files` with an :class:`EpisodeRecorder` writing into the hidden folder
    (``stage.recorder``): files added in the block are moved first, then the episode log.
    The recorder (and ``env``) is closed at the end of the block.

    Raises:
        HwpError: the block recorded no episode or more than one.
    """
    path = Path(path)
    with staged_files(path) as stage:
        stage.recorder = EpisodeRecorder(env, stage.folder, name_prefix=name_prefix or path.stem,
                                         extra_metadata=dict(extra_metadata or {}))
        try:
            yield stage
        finally:
            stage.recorder.close()
        written = stage.recorder.written_paths
        if len(written) != 1:
            raise HwpError(f"{path}: the recorder wrote {len(written)} episode logs instead of one")
        stage.add(written[0], path)

