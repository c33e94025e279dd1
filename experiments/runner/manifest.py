"""The manifest of a run and its append-only journal (formats and durability: docs/runner.md).

``<out>/manifest.json`` (schema ``hwp.manifest/1``) lists every unit of a run, in unit
order. While a run goes, each finished unit appends its entry as one JSON line to the
journal beside the manifest (:func:`journal_path`: ``manifest.jsonl``), so the cost of a
run is linear in its units; the end of the run compacts the journal into the manifest
and removes it. :func:`load_manifest` replays the journal, so it returns the latest state
during a run and after a killed one. :class:`ManifestWriter` is the runner's side
(:func:`experiments.runner.core.run_units`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hwp_env.errors import LogFormatError
from hwp_env.io import OutputError, atomic_write_json, output_error

__all__ = ["MANIFEST_SCHEMA", "STATUSES", "journal_path", "load_manifest", "ManifestWriter"]

MANIFEST_SCHEMA = "hwp.manifest/1"
#: The values of an entry's ``status``.
STATUSES = ("pending", "complete", "failed")
#: Bounds the re-reads of :func:`load_manifest` when a run replaces the manifest meanwhile.
_READ_ATTEMPTS = 10


def journal_path(manifest_path: str | os.PathLike[str]) -> Path:
    """The journal beside a manifest: ``manifest.json`` -> ``manifest.jsonl``
    (``pair-manifest.json`` -> ``pair-manifest.jsonl``; another name gets ``.jsonl`` added)."""
    path = Path(manifest_path)
    stem = path.name[:-len(".json")] if path.name.endswith(".json") else path.name
    return path.with_name(stem + ".jsonl")


def _read_document(path: Path) -> dict[str, Any]:
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise LogFormatError(f"{path}: manifest not found; run the experiment first") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LogFormatError(f"{path}: unreadable manifest ({exc}); delete it to redo every unit") from None
    if not isinstance(document, dict) or document.get("schema") != MANIFEST_SCHEMA \
            or not isinstance(document.get("units"), list):
        raise LogFormatError(f"{path}: not a {MANIFEST_SCHEMA} manifest; delete it to redo every unit")
    return document


def _replay(document: dict[str, Any], journal: Path) -> None:
    """Applies the journal's entries to ``document["units"]`` in place.

    A line counts once it ends in a newline (one ``write`` appends entry and newline, so a
    line cut by a crash has none) and is an entry of a unit of the manifest; any other line
    is ignored: its unit is then not complete and a resume redoes it.
    """
    try:
        data = journal.read_bytes()
    except FileNotFoundError:
        return
    except OSError as exc:
        raise LogFormatError(f"{journal}: unreadable journal ({exc.strerror}); "
                             "delete it to redo the units it records") from None
    units = document["units"]
    index = {e.get("key"): i for i, e in enumerate(units) if isinstance(e, dict)}
    for line in data.split(b"\n")[:-1]:  # the last piece is empty or a torn line
        try:
            entry = json.loads(line)
        except (UnicodeDecodeError, json.JSONDecodeError):
            continue
        if isinstance(entry, dict) and entry.get("key") in index and entry.get("status") in STATUSES:
            units[index[entry["key"]]] = entry


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        stat = path.stat()
    except OSError:
        return None
    return stat.st_ino, stat.st_mtime_ns


def load_manifest(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Reads a manifest written by :func:`~experiments.runner.core.run_units`, with its
    journal replayed: the latest state, also during a run and after a killed one.

    Raises:
        LogFormatError: The file is not a ``hwp.manifest/1`` JSON document.
    """
    path = Path(path)
    for _ in range(_READ_ATTEMPTS):
        before = _identity(path)
        document = _read_document(path)
        _replay(document, journal_path(path))
        # A run that compacted meanwhile replaced the manifest (a new inode) and removed the
        # journal: what was read may miss the journal's entries, so read again.
        if _identity(path) == before:
            break
    return document


class ManifestWriter:
    """Keeps the manifest of one run: the whole document at the start and at the end, one
    journal line per finished unit in between (see the module docstring).

    Args:
        path: The manifest file.
        run: The run's JSON description (the document's ``"run"``).
        keys: The unit keys in manifest order.
        chunk_size: Units per batched execution (stated in the document), or ``None``.
        fsync: Make every journal line durable before :meth:`record` returns (a crash of
            the machine then loses no finished unit; a killed process never loses one).
    """

    def __init__(self, path: Path, run: Mapping[str, Any], keys: Sequence[str], *, fsync: bool = True,
                 chunk_size: int | None = None) -> None:
        self.path = Path(path)
        self.chunk_size = chunk_size
        self.journal = journal_path(self.path)
        self.run = run
        self.keys = list(keys)
        self.fsync = fsync
        self.entries: dict[str, dict[str, Any]] = {}
        self._fd: int | None = None

    def start(self, entries: Mapping[str, Mapping[str, Any]]) -> None:
        """Writes the whole manifest (every unit: kept or pending) and drops an old journal.

        The manifest written already holds what an old journal recorded (the caller read
        it through :func:`load_manifest`), so removing the journal loses nothing; a journal
        without a manifest (deleted to redo every unit) is dropped too.
        """
        self.entries = {k: dict(entries[k]) for k in self.keys}
        self._write_document()
        try:
            self.journal.unlink(missing_ok=True)
        except OSError as exc:
            raise output_error(self.journal, exc) from None

    def record(self, entry: Mapping[str, Any]) -> None:
        """Appends the final entry of one unit to the journal (one line, one ``write``)."""
        line = (json.dumps(entry, allow_nan=False) + "\n").encode("utf-8")
        self.entries[entry["key"]] = dict(entry)
        # The one writer of hwp_env.io replaces whole files; a journal appends, so it is
        # written here: O_APPEND, one write per line, mode 0o666 less the umask as there.
        try:
            if self._fd is None:
                self._fd = os.open(self.journal, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o666)
                _fsync_folder(self.journal.parent)  # the new file's name is durable too
            written = os.write(self._fd, line)
            if self.fsync:
                os.fsync(self._fd)
        except OSError as exc:
            raise output_error(self.journal, exc) from None
        if written != len(line):  # a full disk: replay ignores the cut line, the run stops here
            raise OutputError(f"cannot write {self.journal}: {written} of {len(line)} bytes written; "
                              "free some disk space and rerun to resume")

    def close(self) -> None:
        """Compacts: writes the whole manifest again (if a unit was recorded) and removes the journal."""
        if self._fd is None:
            return
        os.close(self._fd)
        self._fd = None
        self._write_document()
        try:
            self.journal.unlink()
        except OSError as exc:
            raise output_error(self.journal, exc) from None

    def _write_document(self) -> None:
        document: dict[str, Any] = {"schema": MANIFEST_SCHEMA, "run": self.run}
        if self.chunk_size is not None:
            # How the units were grouped into batched runs; results do not depend on it.
            document["chunk_size"] = self.chunk_size
        document["units"] = [self.entries[k] for k in self.keys]
        atomic_write_json(self.path, document, indent=1)


def _fsync_folder(folder: Path) -> None:
    if os.name != "posix":  # folders cannot be opened on Windows
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
