"""Where the experiment runner's units execute: the ``local`` and ``ray`` backends.

:func:`experiments.runner.core.run_units` hands a backend one picklable function ``task`` and
the pending items; :meth:`Backend.run` yields ``(item, task(item))`` pairs as they complete,
in any order (the runner puts the results back in unit order). ``task`` is shipped to each
worker once, not once per unit. ``local`` (the default): ``workers`` ``spawn`` processes on
this machine, which die with the run on Linux; one worker runs in this process. ``ray``:
tasks on a Ray cluster or a local Ray (``pip install 'hwp[cluster]'``), at most ``workers``
in flight; Ray is imported only when this backend runs. :class:`RunnerOptions` is what the
``--backend``, ``--workers`` and ``--ray-address`` options parse into
(:mod:`experiments.cli.options`). Details, cluster requirements and figures: docs/runner.md.
"""

from __future__ import annotations

import concurrent.futures
import ctypes
import logging
import multiprocessing
import os
import signal
import sys
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, TypeVar

from hwp_env.errors import ConfigError, HwpError

__all__ = ["BACKENDS", "RunnerOptions", "Backend", "LocalBackend", "RayBackend", "make_backend",
           "BackendError", "import_ray"]

#: Backend names, the choices of ``--backend``.
BACKENDS = ("local", "ray")

I = TypeVar("I")
R = TypeVar("R")


class BackendError(HwpError, RuntimeError):
    """The execution backend failed (a worker process died, Ray is missing or unreachable)."""


@dataclass(frozen=True)
class RunnerOptions:
    """How to run the units of a command.

    Attributes:
        backend: ``"local"`` or ``"ray"``.
        workers: Parallel units (local worker processes; Ray tasks in flight and the CPUs
            of a local Ray), >= 1.
        ray_address: Address of an existing Ray cluster (``ray`` backend only; ``None``
            starts a local Ray).
        chunk_size: Units simulated together as copies of one batch (commands that batch
            their episodes); ``None``: the command's default. Results do not depend on it.

    Raises:
        ConfigError: Unknown backend, ``workers < 1``, or an address without ``ray``.
    """

    backend: str = "local"
    workers: int = 1
    ray_address: str | None = None
    chunk_size: int | None = None

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(f"--backend {self.backend!r} is unknown; use one of {', '.join(BACKENDS)}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ConfigError(f"--workers {self.workers!r} is invalid; give a number of processes >= 1")
        if self.ray_address is not None and self.backend != "ray":
            raise ConfigError(f"--ray-address {self.ray_address} needs --backend ray")
        if self.chunk_size is not None and (isinstance(self.chunk_size, bool) or not isinstance(self.chunk_size, int)
                                            or self.chunk_size < 1):
            raise ConfigError(f"--chunk-size {self.chunk_size!r} is invalid; give a number of copies >= 1")
        if self.ray_address is not None and not self.ray_address.strip():
            raise ConfigError("--ray-address is empty; give HOST:PORT or 'auto', or leave it out for a local Ray")


class Backend(ABC):
    """Runs one function over items in parallel; see the module docstring."""

    name: str = ""

    def __init__(self, workers: int = 1) -> None:
        self.workers = workers

    @abstractmethod
    def run(self, task: Callable[[I], R], items: Sequence[I]) -> Iterator[tuple[I, R]]:
        """Yield ``(item, task(item))`` for every item, as they complete.

        ``task`` must not raise (the runner's task turns exceptions into results); a
        failure of the machinery itself (a dead worker process) raises
        :class:`BackendError`. Closing the iterator early cancels what has not started.
        """


# -- local -------------------------------------------------------------------------------
_INSTALLED: Callable[[Any], Any] | None = None


def _die_with_parent(parent_pid: int) -> None:
    """Ask Linux to SIGKILL this worker when the run that started it dies."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - no prctl: best effort only
            pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def _install(task: Callable[[Any], Any], parent_pid: int) -> None:
    global _INSTALLED
    _die_with_parent(parent_pid)
    _INSTALLED = task


def _call_installed(item: Any) -> Any:
    assert _INSTALLED is not None, "worker initializer did not run"
    return _INSTALLED(item)


class LocalBackend(Backend):
    """Worker processes on this machine (one worker: this process)."""

    name = "local"

    def run(self, task: Callable[[I], R], items: Sequence[I]) -> Iterator[tuple[I, R]]:
        items = list(items)
        if self.workers == 1 or len(items) <= 1:
            for item in items:
                yield item, task(item)
            return
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(
                max_workers=min(self.workers, len(items)), mp_context=context,
                initializer=_install, initargs=(task, os.getpid())) as pool:
            futures = {pool.submit(_call_installed, item): item for item in items}
            try:
                for future in concurrent.futures.as_completed(futures):
                    try:
                        result = future.result()
                    except BrokenProcessPool:
                        raise BackendError("a worker process died unexpectedly (killed or out of memory?); "
                                           "rerun the command to resume, finished units are kept") from None
                    yield futures[future], result
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise


# -- ray ---------------------------------------------------------------------------------
def import_ray() -> Any:
    """The ``ray`` module, or a one-line :class:`BackendError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise BackendError("--backend ray needs Ray, which is not installed; "
                           "pip install 'hwp[cluster]' (or choose --backend local)") from None
    return ray


_RAY_TASKS: dict[str, Callable[[Any], Any]] = {}


def _ray_call(boxed_task: list[Any], item: Any) -> Any:
    # The reference arrives boxed in a list, so Ray does not resolve it per call; the task
    # is fetched once per worker process and cached by its object id.
    import ray

    ref = boxed_task[0]
    key = ref.hex()
    if key not in _RAY_TASKS:
        _RAY_TASKS.clear()  # one run at a time per worker; do not hold old runs' data
        _RAY_TASKS[key] = ray.get(ref)
    return _RAY_TASKS[key](item)


class RayBackend(Backend):
    """Ray tasks, at most ``workers`` in flight (see the module docstring)."""

    name = "ray"

    def __init__(self, workers: int = 1, address: str | None = None) -> None:
        super().__init__(workers)
        self.address = address

    def _init(self, ray: Any) -> bool:
        if ray.is_initialized():  # the caller manages Ray (e.g. a notebook or a test)
            return False
        kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.WARNING,
                                  "log_to_driver": True}
        try:
            if self.address is not None:
                ray.init(address=self.address, **kwargs)
            else:
                ray.init(num_cpus=self.workers, **kwargs)
        except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
            where = f"the Ray cluster at {self.address}" if self.address else "a local Ray"
            message = " ".join(str(exc).split())[:300]
            raise BackendError(f"could not start or reach {where}: {message}") from None
        return True

    def run(self, task: Callable[[I], R], items: Sequence[I]) -> Iterator[tuple[I, R]]:
        items = list(items)
        if not items:
            return
        ray = import_ray()
        started = self._init(ray)
        pending: dict[Any, I] = {}
        try:
            task_ref = ray.put(task)
            remote = ray.remote(num_cpus=1)(_ray_call)
            queue = list(reversed(items))
            while queue or pending:
                while queue and len(pending) < self.workers:
                    item = queue.pop()
                    pending[remote.remote([task_ref], item)] = item
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    item = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        message = " ".join(str(exc).split())[:300]
                        raise BackendError(f"a Ray task failed outside the unit ({message}); rerun the "
                                           "command to resume, finished units are kept") from None
                    yield item, result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            if started:
                ray.shutdown()


def make_backend(options: RunnerOptions) -> Backend:
    """The backend named by ``options.backend``."""
    if options.backend == "ray":
        import_ray()  # fail before any output is written
        return RayBackend(options.workers, options.ray_address)
    return LocalBackend(options.workers)
