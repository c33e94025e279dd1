"""The one validator of numbers in hwp (scikit-learn's ``check_scalar`` style).

Every parameter a user can set (a config field, a model parameter, a command option) is
checked by :func:`check_scalar`, so every range error reads the same:
``"time_headway_s = -1.0 is out of range (0, 10] s"``.
"""

from __future__ import annotations

import difflib
import math
import numbers
from collections.abc import Iterable, Sequence
from typing import Any

from hwp_env.errors import ConfigError, HwpError

__all__ = ["check_scalar", "check_scalars", "check_choice", "check_known_keys", "unknown_key_error", "show_value"]

_BOUNDARIES = {"both": (True, True), "left": (True, False), "right": (False, True), "neither": (False, False)}


def show_value(value: Any) -> str:
    """``value`` as a user reads it: plain numbers (``27.4``, not ``np.float64(27.4)``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Number):
        return repr(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    return repr(value)


def _bound(value: float | None, default: str) -> str:
    return default if value is None else f"{value:g}"


def check_scalar(value: Any, name: str, *, min_val: float | None = None, max_val: float | None = None,
                 include_boundaries: str = "both", integer: bool = False, unit: str = "",
                 error: type[HwpError] = ConfigError) -> Any:
    """Check a real number (or an integer) and its range; return it as ``float`` (or ``int``).

    Args:
        value: what the user gave.
        name: how the user calls it (a field, ``section.field`` or an option).
        min_val, max_val: the range; ``None`` means unbounded on that side.
        include_boundaries: ``"both"``, ``"left"``, ``"right"`` or ``"neither"``.
        integer: require an integer (bools are never numbers here).
        unit: appended to the message after the range (``"m/s"``, ``"for an affected driver"``).
        error: the :class:`~hwp_env.errors.HwpError` subclass raised.

    Raises:
        error: not a number, not finite, or out of range; the message names ``name``,
            the value and the range.
    """
    shown = show_value(value)
    kind = numbers.Integral if integer else numbers.Real
    if isinstance(value, bool) or not isinstance(value, kind):
        raise error(f"{name} = {shown} must be {'an integer' if integer else 'a real number'}")
    number = int(value) if integer else float(value)
    if not math.isfinite(number):
        raise error(f"{name} = {shown} must be finite")
    closed_low, closed_high = _BOUNDARIES[include_boundaries]
    too_low = min_val is not None and (number < min_val if closed_low else number <= min_val)
    too_high = max_val is not None and (number > max_val if closed_high else number >= max_val)
    if too_low or too_high:
        left = "[" if closed_low and min_val is not None else "("
        right = "]" if closed_high and max_val is not None else ")"
        suffix = f" {unit}" if unit else ""
        raise error(f"{name} = {shown} is out of range {left}{_bound(min_val, '-inf')}, "
                    f"{_bound(max_val, 'inf')}{right}{suffix}")
    return number


def check_scalars(values: Any, name: str, *, min_val: float | None = None, max_val: float | None = None,
                  include_boundaries: str = "both", unit: str = "",
                  error: type[HwpError] = ConfigError) -> Any:
    """:func:`check_scalar` for every element of an array (the first bad one is reported).

    Returns:
        The values as a float array of the same shape.
    """
    import numpy as np

    array = np.asarray(values, dtype=float)
    closed_low, closed_high = _BOUNDARIES[include_boundaries]
    bad = ~np.isfinite(array)
    if min_val is not None:
        bad |= (array < min_val) if closed_low else (array <= min_val)
    if max_val is not None:
        bad |= (array > max_val) if closed_high else (array >= max_val)
    if bad.any():
        check_scalar(float(array[bad].flat[0]), name, min_val=min_val, max_val=max_val,
                     include_boundaries=include_boundaries, unit=unit, error=error)
    return array


def unknown_key_error(what: str, key: Any, known: Sequence[str], *, suffix: str = "",
                      error: type[HwpError] = ConfigError) -> HwpError:
    """``unknown <what> 'key'; did you mean 'closest'?`` (or the list of valid names)."""
    close = difflib.get_close_matches(str(key), [str(k) for k in known], n=1)
    hint = f"; did you mean {close[0]!r}?" if close else f"; valid: {', '.join(str(k) for k in known)}"
    return error(f"unknown {what} {key!r}{hint}{suffix}")


def check_known_keys(keys: Iterable[Any], known: Sequence[str], what: str, *, suffix: str = "",
                     error: type[HwpError] = ConfigError) -> None:
    """Refuse the first key not in ``known``, naming the closest valid one.

    Args:
        keys: the keys the user gave (a mapping's keys, in the user's order).
        known: the valid keys.
        what: how the message calls a key (``"scenario config key"``).
        suffix: appended to the message (how to fix it, e.g. where extra data may go).
        error: the :class:`~hwp_env.errors.HwpError` subclass raised.
    """
    for key in keys:
        if key not in known:
            raise unknown_key_error(what, key, known, suffix=suffix, error=error)


def check_choice(value: Any, name: str, choices: tuple[Any, ...], *,
                 error: type[HwpError] = ConfigError) -> Any:
    """Check that ``value`` is one of ``choices``; return it."""
    if value not in choices:
        raise error(f"{name} = {value!r} must be one of {', '.join(repr(c) for c in choices)}")
    return value
