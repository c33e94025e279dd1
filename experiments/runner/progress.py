"""Progress of long work on stderr: a live bar on a terminal, one line per stage otherwise.

Every command that can run for more than about ten seconds reports through here (the
runner's units, ``hwp reproduce``'s stages, ``hwp study``'s steps). The mode
(:func:`progress_mode`): ``"off"`` with ``--no-progress``; ``"bar"`` when stderr is a
terminal (tqdm: units done / total, rate, time left, redrawn every second even while one
batched chunk runs, so the elapsed time moves); ``"lines"`` when stderr is a file or a
pipe (a line when a stage starts and one when it ends, nothing in between, so logs stay
short). Nothing here goes to stdout, which keeps each command's results.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, TextIO

__all__ = ["HEARTBEAT_S", "MODES", "heartbeat", "progress_mode", "stage_line"]

MODES = ("off", "bar", "lines")
#: How often a bar is redrawn while no unit finishes [s].
HEARTBEAT_S = 1.0


def progress_mode(progress: bool, stream: TextIO | None = None) -> str:
    """``"off"``, ``"bar"`` (``stream``, default stderr, is a terminal) or ``"lines"``."""
    if not progress:
        return "off"
    stream = sys.stderr if stream is None else stream
    try:
        terminal = stream.isatty()
    except (AttributeError, ValueError):  # closed or replaced by an object without isatty
        terminal = False
    return "bar" if terminal else "lines"


def stage_line(mode: str, message: str, stream: TextIO | None = None) -> None:
    """One progress line on stderr (modes ``bar`` and ``lines``; nothing when ``off``)."""
    if mode != "off":
        print(message, file=sys.stderr if stream is None else stream, flush=True)


@contextmanager
def heartbeat(bar: Any, mode: str, interval_s: float = HEARTBEAT_S) -> Iterator[None]:
    """Redraw ``bar`` every ``interval_s`` while the block runs (mode ``bar`` only)."""
    if mode != "bar":
        yield
        return
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(interval_s):
            with bar.get_lock():
                bar.refresh()

    thread = threading.Thread(target=beat, name="hwp-progress", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
