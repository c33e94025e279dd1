"""The ``--backend``, ``--workers`` and ``--ray-address`` options shared by every long-running command.

``hwp manual``, ``hwp validate``, ``hwp reproduce``, ``hwp calibrate-idm`` and ``hwp sweep``
add them with :func:`add_runner_options` and read them back with :func:`runner_options`,
which validates them (a :class:`~hwp_env.errors.ConfigError` with a one-line message).
"""

from __future__ import annotations

import argparse
import os

from experiments.backends import BACKENDS, RunnerOptions

__all__ = ["add_runner_options", "runner_options", "default_workers"]


def default_workers() -> int:
    """The number of CPUs, at most 4 (the default of ``hwp reproduce``)."""
    return max(1, min(os.cpu_count() or 1, 4))


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def add_runner_options(parser: argparse.ArgumentParser, *, workers: int | None = 1) -> None:
    """Add ``--backend``, ``--workers`` and ``--ray-address`` to a command's parser.

    Args:
        parser: The subcommand's parser.
        workers: Default of ``--workers``; ``None`` means :func:`default_workers`.
    """
    group = parser.add_argument_group("execution (see docs/runner.md)")
    group.add_argument("--backend", choices=BACKENDS, default="local",
                       help="where the units run: local processes (default) or a Ray cluster "
                            "(pip install 'hwp[cluster]')")
    default = "the number of CPUs, at most 4" if workers is None else str(workers)
    group.add_argument("--workers", type=_integer, default=workers, metavar="N",
                       help=f"units run in parallel: local worker processes, or Ray tasks in flight "
                            f"(default {default})")
    group.add_argument("--ray-address", default=None, metavar="ADDR",
                       help="join the Ray cluster at ADDR (HOST:PORT or 'auto'); default: start a local Ray")


def runner_options(args: argparse.Namespace) -> RunnerOptions:
    """The validated options of a command parsed with :func:`add_runner_options`.

    Raises:
        ConfigError: ``--workers`` < 1 or ``--ray-address`` without ``--backend ray``.
    """
    workers = default_workers() if args.workers is None else args.workers
    return RunnerOptions(args.backend, workers, args.ray_address)
