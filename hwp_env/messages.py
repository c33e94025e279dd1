"""How user input is shown inside a one-line error: short, printable, correctly pluralised.

An error echoes what the user gave (a cell, a file name) so they can find it; it must not
echo a kilobyte of binary, nor a file name that the terminal cannot print, nor say
"1 drivers". Every message of hwp goes through these three helpers.
"""

from __future__ import annotations

import os

from hwp_env.errors import ConfigError

__all__ = ["MAX_ECHO_CHARS", "cut", "echo", "plural", "require_utf8", "show_path"]

#: Longest echoed user content; a longer one is cut with its total length stated.
MAX_ECHO_CHARS = 60


def _printable(text: object) -> str:
    """``text`` with the bytes of a non-UTF-8 file name (surrogates) as ``\\xNN``."""
    return str(text).encode(errors="surrogateescape").decode(errors="backslashreplace")


def echo(text: object, limit: int = MAX_ECHO_CHARS) -> str:
    """``repr`` of a user's value (a cell), non-printable characters escaped, cut after ``limit`` characters."""
    shown = repr(_printable(text))
    if len(shown) <= limit:
        return shown
    return f"{shown[:limit]}... ({len(str(text))} characters)"


def cut(text: object, limit: int = 2 * MAX_ECHO_CHARS) -> str:
    """User content inside a longer phrase (a list of column names, a library's message):
    non-printable characters escaped, cut after ``limit`` characters, no quotes."""
    shown = "".join(c if c.isprintable() else repr(c)[1:-1] for c in _printable(text))
    if len(shown) <= limit:
        return shown
    return f"{shown[:limit]}... ({len(str(text))} characters)"


def show_path(path: str | os.PathLike[str]) -> str:
    """A file name as a terminal can print it: bytes that are not UTF-8 as ``\\xNN``."""
    return os.fsencode(path).decode(errors="backslashreplace")


def plural(count: int, noun: str, nouns: str | None = None) -> str:
    """``"1 driver"``, ``"2 drivers"`` (``nouns`` for irregular plurals)."""
    return f"{count} {noun if count == 1 else (nouns or noun + 's')}"


def require_utf8(text: str | os.PathLike[str], what: str, fix: str) -> None:
    """Refuse a name with bytes that are not UTF-8 (a file name from another encoding),
    which cannot be written into a log's metadata nor given to pyarrow.

    Raises:
        ConfigError: ``"<what> '...\\xff...' is not valid UTF-8 ...; <fix>"``.
    """
    try:
        os.fspath(text).encode()
    except UnicodeEncodeError:
        raise ConfigError(f"{what} '{show_path(text)}' is not valid UTF-8 (a name in another encoding?); "
                          f"{fix}") from None
