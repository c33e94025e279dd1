"""What a profiles file was fitted on, and the check that held-out logs were held out.

``hwp personalize`` stores :func:`fitted_provenance` under ``provenance`` in the
``hwp.profiles/1`` file: the population fingerprint (the sorted driver ids and, when the
log folder has a ``truth.json``, a hash of its drivers), the driver ids, and per log its
path, SHA-256 and session (the log's ``session`` metadata, else the ``session-*`` folder it
is in) with that session's folder. :func:`check_heldout` refuses, before any run, held-out
logs the profiles were fitted on (same SHA-256, or the same session folder) and held-out
logs of another population. The format is in ``docs/log-format.md``.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hwp_env.errors import DataFormatError
from hwp_env.io import file_sha256
from hwp_env.logs import read_metadata
from personalization.discovery import DriverLogFiles, find_driver_logs

__all__ = ["HeldoutError", "PROVENANCE_KEYS", "TRUTH_FILE", "SESSION_PREFIX", "population_fingerprint",
           "truth_digest", "fitted_provenance", "read_provenance", "check_heldout"]

TRUTH_FILE = "truth.json"
#: ``hwp manual --sessions N`` writes session ``x`` into ``session-x``.
SESSION_PREFIX = "session-"
#: The keys of a provenance block.
PROVENANCE_KEYS = ("population", "driver_ids", "truth_sha256", "log_dir", "logs")
_LOG_KEYS = ("driver_id", "role", "path", "sha256", "session", "session_dir")
_ROLES = ("following", "following_gaze", "free", "free_gaze")


class HeldoutError(DataFormatError):
    """Held-out logs that are not held out: the fitted ones, or another population's."""


def _real(path: str | os.PathLike[str]) -> Path:
    return Path(os.path.realpath(os.path.abspath(os.fspath(path))))


def truth_digest(folder: str | os.PathLike[str]) -> str | None:
    """SHA-256 of the drivers of ``folder/truth.json`` (sorted by id, keys sorted; the same for
    every session of one population); ``None`` without a readable one."""
    try:
        document = json.loads((Path(folder) / TRUTH_FILE).read_text(encoding="utf-8"))
        drivers = sorted(document["drivers"], key=lambda d: str(d["driver_id"]))
    except (OSError, UnicodeDecodeError, ValueError, TypeError, KeyError):
        return None
    return hashlib.sha256(json.dumps(drivers, sort_keys=True).encode("utf-8")).hexdigest()


def population_fingerprint(driver_ids: Sequence[str], truth_sha256: str | None) -> str:
    """SHA-256 of the sorted driver ids and the truth digest: equal for every session of one
    population, different for another population (other ids, or other true preferences)."""
    text = json.dumps({"driver_ids": sorted(map(str, driver_ids)), "truth_sha256": truth_sha256}, sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _session(log: Path, root: Path) -> tuple[str | None, Path]:
    """A log's session name (its ``session`` metadata, else its ``session-*`` folder's suffix)
    and that session's folder (the ``session-*`` folder, else ``root``)."""
    real, root = _real(log), _real(root)
    folder = next((p for p in real.parents if p.name.startswith(SESSION_PREFIX)), None)
    named = read_metadata(log).get("session")
    if named is None and folder is not None:
        named = folder.name[len(SESSION_PREFIX):]
    return (None if named is None else str(named)), (folder if folder is not None else root)


def _log_entries(files: Sequence[DriverLogFiles], root: Path) -> list[dict[str, Any]]:
    entries = []
    for driver in files:
        for role in _ROLES:
            path = getattr(driver, role)
            if path is None:
                continue
            session, folder = _session(path, root)
            entries.append({"driver_id": driver.driver_id, "role": role,
                            "path": _real(path).relative_to(_real(root)).as_posix(), "sha256": file_sha256(path),
                            "session": session, "session_dir": str(folder)})
    return entries


def fitted_provenance(files: Sequence[DriverLogFiles], log_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The provenance block of profiles fitted on ``files`` (found under ``log_dir``)."""
    ids = [f.driver_id for f in files]
    truth = truth_digest(log_dir)
    return {"population": population_fingerprint(ids, truth), "driver_ids": ids, "truth_sha256": truth,
            "log_dir": str(_real(log_dir)), "logs": _log_entries(files, Path(log_dir))}


def read_provenance(profiles_path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The provenance block of a profiles file; ``None`` when it has none (older or hand-written).

    Raises:
        DataFormatError: the file cannot be read as JSON, or the block is malformed.
    """
    path = Path(profiles_path)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataFormatError(f"{path}: profile file not found") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise DataFormatError(f"{path}: cannot read profile file ({exc})") from None
    block = document.get("provenance") if isinstance(document, dict) else None
    if block is None:
        return None
    bad = "is not a JSON object" if not isinstance(block, dict) else None
    if bad is None:
        missing = [k for k in PROVENANCE_KEYS if k not in block]
        logs = block.get("logs")
        if missing:
            bad = f"lacks {missing[0]!r}"
        elif not isinstance(block["driver_ids"], list) or not isinstance(logs, list) or not all(
                isinstance(e, dict) and all(k in e for k in _LOG_KEYS) for e in logs):
            bad = "has a malformed 'driver_ids' or 'logs'"
    if bad is not None:
        raise DataFormatError(f"{path}: its provenance block {bad}; refit with hwp personalize or delete the "
                              "block (the held-out check is then skipped)")
    return block


def _ids(ids: Sequence[str]) -> str:
    shown = ", ".join(map(repr, ids[:5]))
    return shown + (f" and {len(ids) - 5} more" if len(ids) > 5 else "")


def check_heldout(profiles_path: str | os.PathLike[str], heldout_dir: str | os.PathLike[str]) -> str | None:
    """Refuse held-out logs the profiles were fitted on, or of another population, before any run.

    Returns:
        ``None`` when checked; a one-line warning when the profiles record no provenance
        (the check could not be made).

    Raises:
        HeldoutError: a held-out log has the SHA-256 of a fitted log or lies in a fitted
            session's folder, or its drivers (or ``truth.json``) are another population's.
        DataFormatError / LogFormatError: the profiles or the held-out logs cannot be read.
    """
    block = read_provenance(profiles_path)
    heldout = find_driver_logs(heldout_dir)
    if block is None:
        return (f"{profiles_path} records no provenance (written by an older hwp or by hand): cannot check that "
                f"{heldout_dir} was held out from the fit; refit with hwp personalize to have it checked")
    fitted_ids = sorted(map(str, block["driver_ids"]))
    held_ids = sorted(d.driver_id for d in heldout)
    if fitted_ids != held_ids:
        only_fitted = [i for i in fitted_ids if i not in held_ids]
        only_held = [i for i in held_ids if i not in fitted_ids]
        which = (f"drivers {_ids(only_fitted)} are not in {heldout_dir}" if only_fitted else
                 f"{heldout_dir} holds drivers {_ids(only_held)} the profiles were not fitted on")
        raise HeldoutError(f"{profiles_path} was fitted on another population ({len(fitted_ids)} drivers; {which}); "
                           "pass the profiles fitted on these drivers' other session")
    truth = truth_digest(heldout_dir)
    if block["truth_sha256"] is not None and truth is not None and truth != block["truth_sha256"]:
        raise HeldoutError(f"{profiles_path} was fitted on another population (the true preferences in "
                           f"{block['log_dir']}/{TRUTH_FILE} differ from {Path(heldout_dir) / TRUTH_FILE}); "
                           "pass the profiles fitted on these drivers' other session")
    by_sha = {e["sha256"]: e for e in block["logs"]}
    sessions = {e["session_dir"]: e for e in block["logs"]}
    for driver in heldout:
        for log in (driver.following, driver.free):
            if log is None:
                continue
            fitted = by_sha.get(file_sha256(log))
            if fitted is not None:
                raise HeldoutError(f"held-out log {log} is one {profiles_path} was fitted on (same SHA-256 as "
                                   f"{fitted['path']} in {block['log_dir']}); pass another session's folder "
                                   "(e.g. session-b)")
            _, folder = _session(log, Path(heldout_dir))
            fitted = sessions.get(str(folder))
            if fitted is not None:
                raise HeldoutError(f"held-out log {log} is in {folder}, the session {profiles_path} was fitted on; "
                                   "pass another session's folder (e.g. session-b)")
    return None

