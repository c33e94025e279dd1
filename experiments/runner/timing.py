"""The wall time of every run into one output folder, kept beside its manifest.

A manifest holds no timings, so reruns with any backend or worker count write the same
bytes. A report still states how long its results took, and a resumed run must not
report only its own seconds (``Run: 6 s`` for a 257 s run). So every run appends one
record to a small JSON file of its own (:func:`timing_path`: ``manifest.timing.json``
beside ``manifest.json``; schema ``hwp.timing/1``), and reports describe the whole
history (:func:`describe_runs`: ``"257 s in 2 runs (first 251 s, resumed 6 s)"``).
Format: docs/runner.md.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hwp_env.io import atomic_write_json

__all__ = ["TIMING_SCHEMA", "describe_runs", "load_runs", "record_run", "timing_path"]

TIMING_SCHEMA = "hwp.timing/1"


def timing_path(manifest_path: str | os.PathLike[str]) -> Path:
    """The timing file of a manifest: ``manifest.json`` -> ``manifest.timing.json``."""
    path = Path(manifest_path)
    stem = path.name[:-len(".json")] if path.name.endswith(".json") else path.name
    return path.with_name(stem + ".timing.json")


def load_runs(path: str | os.PathLike[str]) -> tuple[list[dict[str, Any]], bool]:
    """The runs recorded in ``path`` and whether an unreadable file lost earlier ones."""
    path = Path(path)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return [], False
    except (OSError, UnicodeDecodeError, ValueError):
        return [], True
    runs = document.get("runs") if isinstance(document, dict) and document.get("schema") == TIMING_SCHEMA else None
    if not isinstance(runs, list) or not all(isinstance(r, dict) and _seconds(r) is not None for r in runs):
        return [], True
    return runs, bool(document.get("earlier_runs_lost"))


def _seconds(run: Mapping[str, Any]) -> float | None:
    value = run.get("elapsed_s")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
        return None
    return float(value)


def record_run(path: str | os.PathLike[str], elapsed_s: float, **facts: Any) -> list[dict[str, Any]]:
    """Append one run (its wall time [s], when it ended, ``facts``) to ``path``; returns every run.

    An unreadable file is replaced, marked ``earlier_runs_lost`` (a timing never stops a run).
    """
    runs, lost = load_runs(path)
    runs.append({"ended_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                 "elapsed_s": round(float(elapsed_s), 3), **facts})
    document: dict[str, Any] = {"schema": TIMING_SCHEMA, "runs": runs}
    if lost:
        document["earlier_runs_lost"] = True
    atomic_write_json(Path(path), document, indent=1)
    return runs


def describe_runs(runs: Sequence[Mapping[str, Any]], lost: bool = False) -> str:
    """``"251 s"`` for one run, ``"257 s in 2 runs (first 251 s, resumed 6 s)"`` for a resumed one."""
    seconds = [_seconds(r) or 0.0 for r in runs]
    if not seconds:
        return "unknown time"
    note = "; earlier runs' times lost" if lost else ""
    if len(seconds) == 1:
        return f"{seconds[0]:.0f} s" + (f" ({note[2:]})" if lost else "")
    resumed = ", ".join(f"{s:.0f} s" for s in seconds[1:])
    return f"{sum(seconds):.0f} s in {len(seconds)} runs (first {seconds[0]:.0f} s, resumed {resumed}{note})"
