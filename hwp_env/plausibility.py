"""Physical plausibility of imported recordings: ranges, units, sampling, consistency.

Every importer (drives, gaze, car-following pairs, R-R intervals, ECG) checks its columns
here, so a number in the wrong unit is refused the same way everywhere, in one line that
names the file, the column, the row, the value and the likely unit:
``"drive.csv: column 'ego_speed_mps', row 2: 90 m/s is outside the plausible 0-70 m/s
(...); the column looks like km/h: divide it by 3.6"``. A value inside its range can still
be in the wrong unit (mph speeds, positions in feet); :func:`check_derivative` catches
those by comparing a rate with the derivative of its position. The thresholds and their
physical reasons: ``docs/recordings.md`` ("Plausibility checks").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hwp_env.errors import DataFormatError
from hwp_env.messages import plural

__all__ = [
    "ACCELERATION",
    "DRIVE_SAMPLING",
    "ECG_SAMPLING",
    "GAP",
    "GAZE_SAMPLING",
    "HRV_MIN_CYCLES",
    "LATERAL_OFFSET",
    "MIN_RR_SD_MS",
    "PAIR_SAMPLING",
    "RR_INTERVAL",
    "SPEED",
    "Quantity",
    "Sampling",
    "band_min_segment_s",
    "check_derivative",
    "check_range",
    "check_sampling",
    "check_screen_coordinates",
    "check_series",
    "check_unit",
    "check_varies",
]


@dataclass(frozen=True)
class Quantity:
    """A measured quantity, its plausible range and the unit mistakes that leave the range.

    Attributes:
        unit: the unit the column must be in.
        low, high: the plausible range, in ``unit``.
        reason: why the upper limit (the physical limit), quoted in the message.
        low_reason: why the lower limit.
        mistakes: ``(unit, factor)`` pairs: a value in that unit is ``factor`` times the
            value in ``unit`` (km/h: 3.6 for m/s).
    """

    unit: str
    low: float
    high: float
    reason: str
    low_reason: str
    mistakes: tuple[tuple[str, float], ...] = ()

    def likely_unit(self, values: np.ndarray) -> tuple[str, float] | None:
        """The mistake that brings every finite value into range, if one does."""
        finite = values[np.isfinite(values)]
        for unit, factor in self.mistakes:
            scaled = finite / factor
            if finite.size and ((scaled >= self.low) & (scaled <= self.high)).all():
                return unit, factor
        return None


#: Speeds along the lane [m/s]: 0 to 252 km/h, faster than any car in road traffic.
SPEED = Quantity("m/s", 0.0, 70.0, "252 km/h, faster than road traffic", "speeds along the lane are never negative",
                 (("km/h", 3.6), ("cm/s", 100.0)))
#: Bumper-to-bumper gaps [m]: no radar and no driver follows a leader 1 km ahead.
GAP = Quantity("m", 0.0, 1000.0, "no driver follows a leader 1 km ahead",
               "a negative gap means the cars overlap: a collision, or leader and follower swapped",
               (("cm", 100.0), ("mm", 1000.0)))
#: Lateral offsets from the lane centre [m]: beyond two lane widths the car is off the road.
LATERAL_OFFSET = Quantity("m", -8.0, 8.0, "two lane widths from the lane centre",
                          "two lane widths from the lane centre", (("cm", 100.0), ("mm", 1000.0)))
#: Longitudinal accelerations [m/s^2]: 1.5 g is beyond a car's tyre grip.
ACCELERATION = Quantity("m/s^2", -15.0, 15.0, "1.5 g, beyond a car's tyre grip", "1.5 g, beyond a car's tyre grip",
                        (("cm/s^2", 100.0),))
#: R-R intervals [ms]: 240 bpm down to 24 bpm.
RR_INTERVAL = Quantity("ms", 250.0, 2500.0, "24 beats per minute", "240 beats per minute",
                       (("s", 0.001), ("us", 1000.0)))
#: Lowest standard deviation of a real R-R series [ms]: a beating heart varies by tens of
#: ms (SDNN is rarely under 10 ms); below 1 ms the series is constant (a filled-in column,
#: a pacemaker) and its LF/HF a ratio of rounding errors.
MIN_RR_SD_MS = 1.0
#: Cycles of a band's lowest frequency that one Welch segment must hold (see
#: :func:`band_min_segment_s`).
HRV_MIN_CYCLES = 2.0


@dataclass(frozen=True)
class Sampling:
    """Plausible sampling of a kind of recording.

    Attributes:
        kind: what the recording is (``"drive"``), for messages.
        min_hz, max_hz: the plausible sampling rate [Hz].
        min_duration_s: the shortest useful recording [s].
        reason: why, quoted in the messages.
    """

    kind: str
    min_hz: float
    max_hz: float
    min_duration_s: float
    reason: str


#: Driving simulators log at 10-1000 Hz (GPS loggers at 1 Hz); one following case of the
#: paper (drift, hold, return, pause) lasts over 10 s.
DRIVE_SAMPLING = Sampling("drive", 1.0, 1000.0, 10.0, "simulators log at 1-1000 Hz and one following case lasts "
                          "over 10 s")
#: Eye trackers sample at 25-2000 Hz (webcam trackers at 10 Hz and up).
GAZE_SAMPLING = Sampling("gaze recording", 10.0, 2000.0, 0.0, "eye trackers sample at 10-2000 Hz")
#: Car-following pairs (NGSIM 10 Hz, highD 25 Hz, FHWA 10 Hz, instrumented cars up to 1 kHz).
PAIR_SAMPLING = Sampling("car-following pair", 1.0, 1000.0, 0.0, "trajectory data is sampled at 1-1000 Hz")
#: ECG devices sample at 100 Hz (the least for R-peak timing) to 10 kHz.
ECG_SAMPLING = Sampling("ECG", 100.0, 10000.0, 2.0, "R-peak detection needs 100 Hz to 10 kHz and 2 s")


def _fix(unit: str, factor: float, target: str) -> str:
    how = f"divide it by {factor:g}" if factor > 1 else f"multiply it by {1 / factor:g}"
    return f"the column looks like {unit}: {how} to get {target}"


def check_series(values: object, *, where: str, what: str) -> np.ndarray:
    """A 1-D series of real numbers as floats (one column of a table too); strings and
    tables of several columns refused.

    Raises:
        DataFormatError: ``values`` is not numeric, or not one-dimensional (a table of
            several columns is never flattened into one series).
    """
    array = np.asarray(values)
    if array.dtype.kind not in ("b", "i", "u", "f"):
        raise DataFormatError(f"{where}: the {what} are not numbers (found {array.dtype.name} values); "
                              "give one number per value")
    if array.ndim == 2 and array.shape[1] == 1:  # one column: a series
        array = array[:, 0]
    if array.ndim != 1:
        raise DataFormatError(f"{where}: the {what} must be one series (1-D), got shape "
                              f"{'x'.join(str(n) for n in array.shape)}; pass one column")
    return array.astype(np.float64)


def check_range(values: np.ndarray, quantity: Quantity, *, where: str, column: str, first_row: int = 2) -> np.ndarray:
    """Refuse the first finite value outside ``quantity``'s range (NaN means "no value").

    Args:
        where: the file (or what the values are), opening the message.
        column: the column's name.
        first_row: the row number of ``values[0]`` (2 in a CSV with a header).

    Raises:
        DataFormatError: naming file, column, row, value and, when one fits, the likely
            unit of the whole column.
    """
    values = np.asarray(values, dtype=float)
    finite = np.isfinite(values)
    bad = np.flatnonzero(finite & ((values < quantity.low) | (values > quantity.high)))
    if bad.size:
        i = int(bad[0])
        guess = quantity.likely_unit(values)
        hint = _fix(guess[0], guess[1], quantity.unit) if guess else f"check the column's unit ({quantity.unit})"
        low = values[i] < quantity.low
        raise DataFormatError(f"{where}: column {column!r}, row {i + first_row}: {values[i]:g} {quantity.unit} is "
                              f"{'below' if low else 'above'} the plausible {quantity.low:g} to {quantity.high:g} "
                              f"{quantity.unit} ({quantity.low_reason if low else quantity.reason}); {hint}")
    return values


def check_unit(values: np.ndarray, quantity: Quantity, *, where: str, column: str) -> None:
    """Refuse a column whose median lies outside ``quantity``'s range: a wrong unit, not an
    artefact (single implausible values are the caller's to refuse or drop).

    Raises:
        DataFormatError: naming file, column, the median and the likely unit.
    """
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    if not finite.size:
        return
    median = float(np.median(finite))
    if quantity.low <= median <= quantity.high:
        return
    guess = quantity.likely_unit(np.array([median]))
    hint = _fix(guess[0], guess[1], quantity.unit) if guess else f"give the values in {quantity.unit}"
    raise DataFormatError(f"{where}: column {column!r}: the median {median:g} {quantity.unit} is outside the "
                          f"plausible {quantity.low:g} to {quantity.high:g} {quantity.unit}; {hint}")


def check_sampling(time_s: np.ndarray, sampling: Sampling, *, where: str, column: str = "time_s") -> float:
    """The median sampling rate [Hz] of increasing times, refused when implausible.

    Raises:
        DataFormatError: a rate outside ``[min_hz, max_hz]`` (naming milliseconds when
            the times look like them) or a recording shorter than ``min_duration_s``.
    """
    time_s = np.asarray(time_s, dtype=float)
    if time_s.size < 2:
        raise DataFormatError(f"{where}: column {column!r}: the {sampling.kind} has {plural(time_s.size, 'row')}; "
                              f"it needs samples at {sampling.min_hz:g}-{sampling.max_hz:g} Hz ({sampling.reason})")
    step = float(np.median(np.diff(time_s)))
    if not step > 0:
        raise DataFormatError(f"{where}: column {column!r}: most time steps are {step:g} s (repeated times); "
                              "give each sample its own time in seconds")
    rate = 1.0 / step
    if not sampling.min_hz <= rate <= sampling.max_hz:
        hint = ("the times look like milliseconds: divide them by 1000 to get seconds"
                if sampling.min_hz <= 1000.0 * rate <= sampling.max_hz else "check that the times are in seconds")
        raise DataFormatError(f"{where}: column {column!r}: the median step {step:g} s is {rate:g} Hz, outside the "
                              f"plausible {sampling.min_hz:g}-{sampling.max_hz:g} Hz of a {sampling.kind} "
                              f"({sampling.reason}); {hint}")
    duration = float(time_s[-1] - time_s[0])
    if duration < sampling.min_duration_s:
        raise DataFormatError(f"{where}: column {column!r}: the {sampling.kind} lasts {duration:g} s "
                              f"({plural(time_s.size, 'row')}); a {sampling.kind} needs at least {sampling.min_duration_s:g} s "
                              f"({sampling.reason}); pass the whole recording")
    return rate


def check_derivative(time_s: np.ndarray, position: np.ndarray, rate: np.ndarray, *, where: str,
                     position_column: str, rate_column: str, unit: str = "m/s", min_rate: float = 0.5,
                     tolerance: float = 1.4, min_steps: int = 10, first_row: int = 2,
                     explain: Callable[[], None] | None = None) -> None:
    """Refuse a rate (a speed) that disagrees with the derivative of its position.

    Over the steps where both samples are finite and ``|rate| > min_rate``, the median of
    ``d(position)/dt / rate`` must lie within ``[1 / tolerance, tolerance]``: km/h speeds
    give 1/3.6, mph speeds 1/2.24, time in ms 1/1000. A position jump (a new leader) is one
    outlier step and does not move the median. Fewer than ``min_steps`` such steps: no check.
    A ratio that names no unit (the wrong sign, an odd factor) calls ``explain`` first,
    whose own error (a value out of range) says better what is wrong.

    Raises:
        DataFormatError: naming both columns, the median ratio, a row where the ratio is
            typical and the likely mistake.
    """
    t, x, v = (np.asarray(a, dtype=float) for a in (time_s, position, rate))
    dt = np.diff(t)
    mean_rate = 0.5 * (v[1:] + v[:-1])
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        derivative = np.diff(x) / dt
        use = np.isfinite(derivative) & np.isfinite(mean_rate) & (np.abs(mean_rate) > min_rate)
        ratios = derivative[use] / mean_rate[use]
    if ratios.size < min_steps:
        return
    ratio = float(np.median(ratios))
    if 1.0 / tolerance <= ratio <= tolerance:
        return
    i = int(np.flatnonzero(use)[np.argmin(np.abs(ratios - ratio))])
    times = 1.0 / ratio if ratio != 0 else float("inf")
    named = any(abs(times / factor - 1.0) < 0.1 for factor in (3.6, 2.237, 0.01, 1000.0))
    if explain is not None and (ratio <= 0 or not named):
        explain()
    if ratio <= 0:
        hint = ("they run in opposite directions: check the columns' signs and that leader and follower are not "
                "swapped")
    elif abs(times / 3.6 - 1.0) < 0.1:
        hint = f"{rate_column!r} looks like km/h: divide it by 3.6 to get {unit}"
    elif abs(times / 2.237 - 1.0) < 0.1:
        hint = f"{rate_column!r} looks like mph: divide it by 2.237 to get {unit}"
    elif abs(times * 100.0 - 1.0) < 0.1:
        hint = f"{position_column!r} looks like cm: divide it by 100 to get m"
    elif abs(times / 1000.0 - 1.0) < 0.1:
        hint = "the times look like milliseconds (or the positions like km): give seconds and metres"
    else:
        hint = f"give {rate_column!r} in {unit} and the positions in m over time in s"
    raise DataFormatError(f"{where}: column {rate_column!r} is {times:.3g} times the derivative of "
                          f"{position_column!r} (median over {plural(ratios.size, 'step')}; row {i + first_row}: "
                          f"{mean_rate[i]:g} {unit} against {derivative[i]:g} {unit}); {hint}")


def check_varies(values: np.ndarray, min_sd: float, *, where: str, what: str, unit: str, reason: str) -> None:
    """Refuse a (nearly) constant series: its standard deviation below ``min_sd``.

    Raises:
        DataFormatError: naming the series, its standard deviation and why it must vary.
    """
    sd = float(np.std(values))
    if not sd >= min_sd:
        raise DataFormatError(f"{where}: the {what} are constant (standard deviation {sd:.3g} {unit}, below "
                              f"{min_sd:g} {unit}: {reason}); pass the recorded series")


def band_min_segment_s(band_hz: tuple[float, float]) -> float:
    """The shortest Welch segment [s] that resolves a band: :data:`HRV_MIN_CYCLES` cycles
    of its lowest frequency (its lower edge, or half its upper edge for a band from 0 Hz:
    0.04 Hz for the paper's LF 0-0.08 Hz, so 50 s; 13.3 s for HF 0.15 Hz)."""
    low, high = band_hz
    return HRV_MIN_CYCLES / (low if low > 0 else high / 2.0)


def check_screen_coordinates(x: np.ndarray, y: np.ndarray, width_px: float, height_px: float, *, where: str,
                             first_row: int = 2) -> None:
    """Refuse gaze coordinates that are not pixels of a ``width_px`` x ``height_px`` screen.

    Pixels may lie up to half a screen beyond its edges (trackers report gaze beside the
    screen); every coordinate within 0-1 on a screen wider than 10 px is normalised.

    Raises:
        DataFormatError: naming the column, the row, the value and the likely unit.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    given = np.isfinite(x) & np.isfinite(y)
    if not given.any():
        return
    if min(width_px, height_px) > 10 and (np.abs(x[given] - 0.5) <= 0.5).all() and \
            (np.abs(y[given] - 0.5) <= 0.5).all():
        raise DataFormatError(f"{where}: columns 'x_px', 'y_px': every coordinate lies within 0-1; they look "
                              f"normalised: multiply x by {width_px:g} and y by {height_px:g} to get pixels of the "
                              f"layout's {width_px:g} x {height_px:g} screen")
    for name, values, size in (("x_px", x, width_px), ("y_px", y, height_px)):
        bad = np.flatnonzero(np.isfinite(values) & ((values < -0.5 * size) | (values > 1.5 * size)))
        if bad.size:
            i = int(bad[0])
            raise DataFormatError(f"{where}: column {name!r}, row {i + first_row}: {values[i]:g} px is more than half "
                                  f"a screen beyond the layout's {width_px:g} x {height_px:g} px screen; give "
                                  "screen pixels (or pass the tracker's screen with --layout)")
