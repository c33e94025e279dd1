"""The resumable experiment runner (:mod:`experiments.runner.core`), its manifest and journal
(:mod:`experiments.runner.manifest`) and its backends (:mod:`experiments.runner.backends`)."""

from experiments.runner.backends import BACKENDS, BackendError, RunnerOptions, make_backend
from experiments.runner.core import (
    DEFAULT_CHUNK_SIZE,
    MANIFEST_SCHEMA,
    OutputLockedError,
    RunReport,
    UnitResult,
    WorkUnit,
    load_manifest,
    output_lock,
    run_units,
)
from experiments.runner.manifest import journal_path

__all__ = ["BACKENDS", "BackendError", "RunnerOptions", "make_backend", "DEFAULT_CHUNK_SIZE", "MANIFEST_SCHEMA",
           "OutputLockedError", "RunReport", "UnitResult", "WorkUnit", "journal_path", "load_manifest",
           "output_lock", "run_units"]
