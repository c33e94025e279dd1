"""Error types shared by every hwp package.

Every error a user can cause (a bad config, a malformed file, an out-of-range parameter)
is an :class:`HwpError` with a one-line message that says what is wrong and how to fix
it. The ``hwp`` command prints that line and exits with status 2, without a traceback.
"""

from __future__ import annotations


class HwpError(Exception):
    """Base class of all user-facing hwp errors."""


class ConfigError(HwpError, ValueError):
    """An invalid configuration value or an unknown configuration key."""


class LogFormatError(HwpError, ValueError):
    """A log file that is missing, truncated or does not match the documented schema."""


class DataFormatError(HwpError, ValueError):
    """An input data file (CSV, JSON, recording) that does not match its documented format."""
