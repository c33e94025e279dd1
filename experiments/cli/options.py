"""Options every ``hwp`` command shares: numbers, seeds, JSON objects, the runner's execution.

Argument types (:func:`integer`, :func:`number`) turn a bad value into a one-line usage
error naming the option; :func:`add_runner_options` / :func:`runner_options` give every
long-running command the same ``--backend``, ``--workers`` and ``--ray-address``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from experiments.runner import BACKENDS, RunnerOptions
from hwp_env.errors import ConfigError

__all__ = ["integer", "number", "add_seed_option", "json_object_option", "add_runner_options", "runner_options",
           "default_workers", "add_force_option", "FORCE_FLAG"]

#: The one overwrite option (``hwp_env.io.check_output`` names it in its refusals).
FORCE_FLAG = "--force"


def integer(min_value: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer, at least ``min_value``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if min_value is not None and value < min_value:
            raise argparse.ArgumentTypeError(f"{value} must be >= {min_value}")
        return value

    return parse


def number(min_value: float | None = None, *, positive: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number, at least ``min_value`` (``positive``: above 0)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if positive and value <= 0.0:
            raise argparse.ArgumentTypeError(f"{value:g} must be > 0")
        if min_value is not None and value < min_value:
            raise argparse.ArgumentTypeError(f"{value:g} must be >= {min_value:g}")
        return value

    return parse


def add_force_option(parser: argparse.ArgumentParser, what: str = "an existing output file") -> None:
    """``--force``: replace ``what`` (never an input; :func:`hwp_env.io.check_output`)."""
    parser.add_argument(FORCE_FLAG, action="store_true", help=f"replace {what} (never an input of the command)")


def add_seed_option(parser: argparse.ArgumentParser, what: str = "base seed") -> None:
    """``--seed S`` (an integer >= 0, default 0)."""
    parser.add_argument("--seed", type=integer(0), default=0, help=f"{what} (default 0)")


def json_object_option(text: str | None, option: str) -> dict[str, Any]:
    """The value of an option that takes a JSON object or the path of a JSON file.

    Raises:
        ConfigError: Neither a readable JSON file nor JSON text, or not an object.
    """
    if not text:
        return {}
    path = Path(text)
    try:
        raw = path.read_text(encoding="utf-8") if path.is_file() else text
        value = json.loads(raw)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{option} must be a JSON object or a JSON file ({exc})") from None
    if not isinstance(value, dict):
        raise ConfigError(f"{option} must be a JSON object, got {type(value).__name__}")
    return value


def default_workers() -> int:
    """The number of CPUs, at most 4 (the default of ``hwp reproduce``)."""
    return max(1, min(os.cpu_count() or 1, 4))


def add_runner_options(parser: argparse.ArgumentParser, *, workers: int | None = 1) -> None:
    """Add ``--backend``, ``--workers``, ``--ray-address`` and ``--chunk-size`` to a command's parser.

    Args:
        parser: The subcommand's parser.
        workers: Default of ``--workers``; ``None`` means :func:`default_workers`.
    """
    group = parser.add_argument_group("execution (see docs/runner.md)")
    group.add_argument("--backend", choices=BACKENDS, default="local",
                       help="where the units run: local processes (default) or a Ray cluster "
                            "(pip install 'hwp[cluster]')")
    default = "the number of CPUs, at most 4" if workers is None else str(workers)
    group.add_argument("--workers", type=integer(), default=workers, metavar="N",
                       help=f"units run in parallel: local worker processes, or Ray tasks in flight "
                            f"(default {default})")
    group.add_argument("--ray-address", default=None, metavar="ADDR",
                       help="join the Ray cluster at ADDR (HOST:PORT or 'auto'); default: start a local Ray")
    group.add_argument("--chunk-size", type=integer(), default=None, metavar="N",
                       help="episodes simulated together as copies of one batch, a unit of work "
                            "(default: the command's; the results do not depend on it)")


def runner_options(args: argparse.Namespace) -> RunnerOptions:
    """The validated options of a command parsed with :func:`add_runner_options`.

    Raises:
        ConfigError: ``--workers`` < 1 or ``--ray-address`` without ``--backend ray``.
    """
    workers = default_workers() if args.workers is None else args.workers
    return RunnerOptions(args.backend, workers, args.ray_address, getattr(args, "chunk_size", None))
