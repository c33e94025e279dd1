"""File writes: the one implementation every hwp writer uses (atomic, umask-respecting).

A file is written to a hidden temporary file in its target folder (created if missing),
flushed and fsynced, given the mode a plain ``open()`` would give it (``0666 & ~umask``
for a new file, the old file's mode for a rewrite), then renamed over the target
(``os.replace``) and the folder is fsynced: a reader or a crash never sees a half-written
file, and on any failure the previous file is left untouched. A file system error becomes
an :class:`OutputError` with one line that says what is wrong.

Before any work, a command checks each output with :func:`check_output`: an output that is,
or is inside, one of the command's inputs, or that exists already and is not the
command's own (a folder it resumes, recognised by its manifest), is refused in one line.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import stat
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from hwp_env.errors import HwpError

__all__ = ["OutputError", "atomic_path", "atomic_write_text", "atomic_write_json", "atomic_write_bytes",
           "atomic_move", "ensure_folder", "check_output_folder", "check_output_file", "json_ready",
           "new_file_mode", "file_sha256", "check_output", "OwnManifest"]


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes (hex), read in 1 MiB blocks (the runner, the study and
    the held-out validation identify files by it)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


class OutputError(HwpError, OSError):
    """An output file or folder cannot be written (permissions, a file in the way, ...)."""


def new_file_mode() -> int:
    """The mode ``open(path, "w")`` gives a new file: ``0o666`` less the process umask."""
    try:  # Linux >= 4.7 reports the umask without changing it (thread-safe).
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def output_error(path: Path, exc: OSError, what: str = "write") -> OutputError:
    """A one-line :class:`OutputError` for a failed write of ``path``."""
    if what == "write" and (isinstance(exc, IsADirectoryError) or path.is_dir()):
        return OutputError(f"cannot {what} {path}: it is a folder; give a file name")
    candidates = (path, *path.parents) if what == "create" else path.parents
    blocker = next((p for p in candidates if p.exists() and not p.is_dir()), None)
    if isinstance(exc, (NotADirectoryError, FileExistsError)) or blocker is not None:
        where = (("it is" if blocker == path else f"{blocker} is") + " a file, not a folder") \
            if blocker is not None else "a parent is not a folder"
        return OutputError(f"cannot {what} {path}: {where}; choose another path")
    if isinstance(exc, PermissionError):
        return OutputError(f"cannot {what} {path}: permission denied; choose a folder you can write to")
    reason = exc.strerror or str(exc) or type(exc).__name__
    return OutputError(f"cannot {what} {path}: {reason}")


def ensure_folder(folder: str | os.PathLike[str]) -> Path:
    """Create ``folder`` (and its parents) if missing; returns it.

    Raises:
        OutputError: it cannot be created (a file in the way, no permission).
    """
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise output_error(folder, exc, "create") from None
    if not folder.is_dir():
        raise OutputError(f"cannot create {folder}: it is a file, not a folder; choose another path")
    return folder


def _probe(folder: Path, target: Path, what: str) -> None:
    """Create and remove a file in ``folder``: the one check that sees read-only mounts and
    immutable folders (``os.access`` does not)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".hwp-probe-", dir=folder)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise output_error(target, exc, what) from None


def _check_writable(folder: Path, target: Path, what: str) -> None:
    existing = next(p for p in (folder, *folder.parents) if p.exists() or p == Path(p.anchor))
    if not existing.is_dir():
        where = "it is" if existing == target else f"{existing} is"
        raise OutputError(f"cannot {what} {target}: {where} a file, not a folder; choose another path")
    _probe(existing, target, what)


def check_output_folder(folder: str | os.PathLike[str]) -> Path:
    """Check, before any work and without creating anything, that ``folder`` can hold outputs.

    A missing folder is fine if it can be created: its nearest existing ancestor must be a
    folder that can be written to.

    Raises:
        OutputError: ``folder`` or an ancestor is a file, or the folder cannot be written.
    """
    folder = Path(folder)
    _check_writable(folder, folder, "write into" if folder.is_dir() else "create")
    return folder


def check_output_file(path: str | os.PathLike[str]) -> Path:
    """Check, before any work and without creating anything, that ``path`` can be written.

    Raises:
        OutputError: ``path`` is a folder, or its folder cannot be created or written to.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"cannot write {path}: it is a folder; give a file name")
    _check_writable(path.parent, path, "write")
    return path


@dataclass(frozen=True)
class OwnManifest:
    """How a command recognises an output folder as its own (one it may resume into): the
    JSON file ``name`` in it has this ``schema`` and names this ``experiment`` (under
    ``run``, as ``hwp.manifest/1`` does, or at the top level); ``experiment=None`` for a
    schema only this command writes (``hwp.study/1``, ``hwp.power/1``). Never by file names alone."""

    name: str
    schema: str
    experiment: str | None = None

    @property
    def run_name(self) -> str:
        """What :meth:`experiment_of` returns for the command's own folder."""
        return self.schema if self.experiment is None else self.experiment

    def describe(self) -> str:
        what = "" if self.experiment is None else f" of a {self.experiment!r} run"
        return f"{self.schema} {self.name}{what}"

    def experiment_of(self, folder: Path) -> str | None:
        """The experiment the folder's manifest names (the schema, for a schema of its own);
        ``None`` without a manifest of the schema."""
        try:
            document = json.loads((folder / self.name).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError):
            return None
        if not isinstance(document, dict) or document.get("schema") != self.schema:
            return None
        if self.experiment is None:
            return self.schema
        run = document.get("run")
        experiment = (run if isinstance(run, dict) else document).get("experiment")
        return None if experiment is None else str(experiment)


def _real(path: str | os.PathLike[str]) -> Path:
    """``path`` absolute, with symlinks and ``..`` resolved (also when it does not exist)."""
    return Path(os.path.realpath(os.path.abspath(os.fspath(path))))


def _holds_data(entry: os.DirEntry[str]) -> bool:
    """Whether an entry is data: not hidden (hwp's locks and temporary files start with '.'),
    and for a folder, one holding such an entry (an unreadable folder counts as data)."""
    if entry.name.startswith("."):
        return False
    if not entry.is_dir(follow_symlinks=False):
        return True
    try:
        with os.scandir(entry.path) as entries:
            return any(_holds_data(e) for e in entries)
    except OSError:
        return True


def _visible_entries(folder: Path) -> list[str]:
    """The folder's entries that are data (:func:`_holds_data`): what an interrupted run left
    before its manifest (a lock, empty folders) is not."""
    with os.scandir(folder) as entries:
        return sorted(e.name for e in entries if _holds_data(e))


def check_output(path: str | os.PathLike[str], *, inputs: Iterable[str | os.PathLike[str] | None] = (),
                 kind: Literal["file", "folder"] = "file", resumable: Iterable[OwnManifest] = (),
                 force: bool = False, force_flag: str | None = None, option: str = "--out") -> Path:
    """Check, before any work and without creating anything, that a command may write ``path``.

    Refused: ``path`` is, or is inside, an input (symlinks and ``..`` resolved) or, for a
    folder, holds an input; a file where a folder is expected or the reverse; an existing
    file, or an existing non-empty folder that is not the command's own (one of the
    ``resumable`` manifests), unless ``force`` (never onto an input); an unwritable place.

    Args:
        path: the output file or folder.
        inputs: every file and folder the command reads (``None`` entries are skipped).
        kind: ``"file"`` or ``"folder"``.
        resumable: manifests by which the command recognises a folder it may resume into.
        force: overwrite an existing file / write into an existing folder (the user asked).
        force_flag: the command's overwrite option, named in the refusal (``None``: none).
        option: the command-line option of ``path``, named in messages.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        OutputError: the one-line refusal.
    """
    if kind not in ("file", "folder"):
        raise ValueError(f"kind = {kind!r} must be 'file' or 'folder'")
    path = Path(path)
    target = _real(path)
    for source in inputs:
        if source is None:
            continue
        real = _real(source)
        if real == target:
            raise OutputError(f"{option} {path} is the input {source}; writing it would destroy the input: "
                              "choose another path")
        if real in target.parents:
            raise OutputError(f"{option} {path} is inside the input folder {source}; "
                              "choose a path outside the inputs")
        if target in real.parents:
            raise OutputError(f"{option} {path} holds the input {source}; choose a folder that holds no input")
    hint = f", or pass {force_flag} to replace it" if force_flag else ""
    exists = path.exists() or path.is_symlink()
    if kind == "file":
        if path.is_dir():
            raise OutputError(f"cannot write {path}: it is a folder; give a file name")
        if exists and not force:
            raise OutputError(f"{option} {path} exists already; choose another name{hint}")
        _check_writable(path.parent, path, "write")
        return path
    if exists and not path.is_dir():
        raise OutputError(f"cannot create {path}: it is a file, not a folder; choose another path")
    if exists and _visible_entries(path):
        own = list(resumable)
        found = {m.experiment_of(path) for m in own} - {None}
        if any(m.run_name in found for m in own):
            pass  # the command's own folder: it resumes
        elif found:
            raise OutputError(f"{option} {path} holds a {' / '.join(sorted(map(repr, found)))} run, not "
                              f"a {' or '.join(m.describe() for m in own)}; choose another folder")
        elif not force:
            what = f" and no {' or '.join(m.describe() for m in own)}" if own else ""
            raise OutputError(f"{option} {path} exists and holds files{what} (e.g. "
                              f"{_visible_entries(path)[0]}); choose a new or empty folder"
                              f"{hint.replace('replace it', 'write into it')}")
    _check_writable(path, path, "write into" if exists else "create")
    return path


@contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path`` atomically.

    Args:
        path: the final file (its folder is created if missing).
        suffix: suffix of the temporary file (some writers pick the format from it,
            e.g. ``".png"`` for matplotlib, ``".gif"`` for imageio).

    Raises:
        OutputError: the folder or the file cannot be written.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"cannot write {path}: it is a folder; give a file name")
    ensure_folder(path.parent)
    try:
        mode = stat.S_IMODE(path.stat().st_mode) if path.is_file() else new_file_mode()
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.tmp-", suffix=suffix, dir=path.parent)
        os.close(fd)
    except OSError as exc:
        raise output_error(path, exc) from None
    tmp = Path(name)
    try:
        try:
            yield tmp
            with open(tmp, "rb+") as handle:
                os.fsync(handle.fileno())
            os.chmod(tmp, mode)
            os.replace(tmp, path)
        except OutputError:
            raise
        except OSError as exc:  # the disk is full, the folder vanished, ...
            raise output_error(path, exc) from None
    finally:
        tmp.unlink(missing_ok=True)
    _fsync_directory(path.parent)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def json_ready(value: Any) -> Any:
    """``value`` as plain JSON: numpy scalars and arrays to numbers and lists, tuples to lists,
    paths to strings, NaN and infinities to ``null``."""
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):  # numpy scalars and arrays
        return json_ready(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


def atomic_write_json(path: str | os.PathLike[str], document: Any, *, indent: int | None = 2,
                      sort_keys: bool = False) -> Path:
    """Write a JSON document to ``path`` atomically (NaN/inf are refused); returns the path.

    Pass :func:`json_ready` output for documents holding numpy values or missing numbers.
    """
    text = json.dumps(document, indent=indent, sort_keys=sort_keys, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


def atomic_move(source: str | os.PathLike[str], path: str | os.PathLike[str]) -> Path:
    """Move a complete file (written atomically elsewhere in the same file system) to ``path``.

    Raises:
        OutputError: ``path``'s folder cannot be written.
    """
    path = Path(path)
    ensure_folder(path.parent)
    try:
        os.replace(source, path)
    except OSError as exc:
        raise output_error(path, exc) from None
    _fsync_directory(path.parent)
    return path


def _fsync_directory(directory: Path) -> None:
    # Makes the rename itself durable on POSIX; directories cannot be opened on Windows.
    if os.name != "posix":
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
