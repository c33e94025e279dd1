"""Atomic file writes: the one implementation every hwp writer uses.

A file is written to a hidden temporary file in its target directory, flushed and fsynced,
then renamed over the target (``os.replace``, atomic on POSIX and Windows) and the
directory is fsynced, so a reader or a crash never sees a half-written file. On any
failure (including ``KeyboardInterrupt``) the temporary file is removed and the previous
file, if any, is left untouched.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["atomic_path", "atomic_write_text", "atomic_write_json"]


@contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path`` atomically.

    Args:
        path: the final file.
        suffix: suffix of the temporary file (some writers pick the format from it,
            e.g. ``".png"`` for matplotlib, ``".gif"`` for imageio).
    """
    path = Path(path)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.tmp-", suffix=suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    _fsync_directory(path.parent)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def atomic_write_json(path: str | os.PathLike[str], document: Any, *, indent: int = 2,
                      sort_keys: bool = False) -> Path:
    """Write a JSON document (no NaN/inf allowed) to ``path`` atomically; returns the path."""
    text = json.dumps(document, indent=indent, sort_keys=sort_keys, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


def _fsync_directory(directory: Path) -> None:
    # Makes the rename itself durable on POSIX; directories cannot be opened on Windows.
    if os.name != "posix":
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
