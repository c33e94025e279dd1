"""Personal IDM parameters (paper Table 1) and the mapping of a driver's headway T_p to the IDM T.

The IDM law itself is :func:`hwp_env.dynamics.idm_acceleration_array` (re-exported here);
this module holds what is personal: :class:`IDMParams` (validated), the steady-state gap,
:func:`idm_time_headway_for` (the T that *realises* T_p, since the free-road term
lengthens the IDM's gap) and :class:`PersonalHeadway` (T_p per speed band). Derivation and
the realised-headway table: ``docs/dynamics.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from hwp_env.units import KMH
from hwp_env.dynamics import idm_acceleration_array
from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError

__all__ = ["IDMParams", "idm_acceleration", "idm_acceleration_array", "equilibrium_gap_m",
           "realised_time_headway_s", "idm_time_headway_for", "idm_time_headway_array", "interpolate_headway", "PersonalHeadway",
           "HEADWAY_MODES", "IDM_MIN_TIME_HEADWAY_S", "PILOT_DESIRED_SPEED_MPS"]

PILOT_DESIRED_SPEED_MPS = 150.0 * KMH
"""IDM desired speed v0 used by the pilot [m/s] (150 km/h).

It sits 30 km/h above the fastest experiment stage (120 km/h) so that an equilibrium gap
exists behind a 120 km/h leader. A larger margin makes the mapped ``T`` less sensitive to
speed errors near the top stage (the ``sqrt(1 - (v/v0)^4)`` factor is flatter), at the price
of a stronger free-road acceleration; the cruise set speed of the pilot, not ``v0``, limits
the speed on a free road.
"""

IDM_MIN_TIME_HEADWAY_S = 0.1
"""Smallest IDM time headway returned by :func:`idm_time_headway_for` [s].

At low speed the jam terms alone can exceed the desired gap ``v * T_des``; no non-negative
``T`` then realises the desired headway and the mapping returns this floor instead.
"""

HEADWAY_MODES = ("realised", "literal")
"""Ways of turning a driver's headway ``T_p`` into the IDM ``T``.

``"realised"`` (default): the IDM ``T`` whose equilibrium time headway equals ``T_p`` at
the current speed. ``"literal"``: ``T = T_p`` as in the paper's Table 1.
"""


def _positive(name: str, value: float, unit: str) -> float:
    return check_scalar(value, name, min_val=0.0, include_boundaries="neither", unit=unit)


@dataclass(frozen=True)
class IDMParams:
    """IDM parameters (paper Table 1).

    Attributes:
        desired_speed_mps: Desired speed v0 [m/s] (default 120 km/h).
        time_headway_s: Time headway T [s].
        max_accel_mps2: Maximum acceleration a [m/s2].
        comfort_decel_mps2: Desired (comfortable) deceleration b [m/s2].
        accel_exponent: Acceleration exponent delta [-].
        jam_distance_m: Jam distance s0 [m].
        jam_distance_nonlinear_m: Jam distance s1 of the ``sqrt(v/v0)`` term [m].

    Raises:
        ConfigError: A value is non-finite, a speed, acceleration, headway or the exponent
            is not positive, or a jam distance is negative.
    """

    desired_speed_mps: float = 120.0 * KMH
    time_headway_s: float = 1.5
    max_accel_mps2: float = 0.73
    comfort_decel_mps2: float = 1.67
    accel_exponent: float = 4.0
    jam_distance_m: float = 2.0
    jam_distance_nonlinear_m: float = 0.0

    def __post_init__(self) -> None:
        units = {
            "desired_speed_mps": "m/s",
            "time_headway_s": "s",
            "max_accel_mps2": "m/s2",
            "comfort_decel_mps2": "m/s2",
            "accel_exponent": "(dimensionless)",
        }
        for name, unit in units.items():
            object.__setattr__(self, name, _positive(name, getattr(self, name), unit))
        for name in ("jam_distance_m", "jam_distance_nonlinear_m"):
            object.__setattr__(self, name, check_scalar(getattr(self, name), name, min_val=0.0, unit="m"))

    def with_time_headway(self, time_headway_s: float) -> IDMParams:
        """Returns a copy with another time headway T [s] (validated)."""
        return replace(self, time_headway_s=time_headway_s)


def idm_acceleration(
    speed_mps: ArrayLike,
    gap_m: ArrayLike | None,
    approach_rate_mps: ArrayLike,
    params: IDMParams,
) -> float | np.ndarray:
    """IDM acceleration for one parameter set.

    Args:
        speed_mps: Ego speed v [m/s].
        gap_m: Net gap to the leader [m], or ``None`` when there is no leader (free road).
        approach_rate_mps: ``v - v_leader`` [m/s]; ignored on a free road.
        params: IDM parameters.

    Returns:
        Acceleration [m/s2]: a ``float`` for scalar inputs, else an array.
    """
    accel = idm_acceleration_array(
        speed_mps,
        np.inf if gap_m is None else gap_m,
        approach_rate_mps,
        params.desired_speed_mps,
        params.time_headway_s,
        params.max_accel_mps2,
        params.comfort_decel_mps2,
        params.accel_exponent,
        params.jam_distance_m,
        params.jam_distance_nonlinear_m,
    )
    return float(accel) if accel.ndim == 0 else accel


def _as_output(value: np.ndarray) -> float | np.ndarray:
    return float(value) if value.ndim == 0 else value


def equilibrium_gap_m(speed_mps: ArrayLike, params: IDMParams) -> float | np.ndarray:
    """Steady-state net gap behind a leader driving at the same constant speed.

    ``(s0 + s1 sqrt(v/v0) + v T) / sqrt(1 - (v/v0)^delta)``.

    Args:
        speed_mps: Common speed v [m/s]; negative values count as 0.
        params: IDM parameters.

    Returns:
        Gap [m]; ``np.inf`` where ``v >= v0`` (no equilibrium exists), NaN where ``v`` is NaN.
    """
    v = np.maximum(np.asarray(speed_mps, dtype=float), 0.0)
    rel = v / params.desired_speed_mps
    free = 1.0 - rel**params.accel_exponent
    numerator = (
        params.jam_distance_m
        + params.jam_distance_nonlinear_m * np.sqrt(rel)
        + v * params.time_headway_s
    )
    # Where free <= 0 the quotient is discarded; dividing by sqrt(1) there keeps it warning-free.
    # A NaN speed stays NaN (it is not "at or above v0").
    gap = np.where(free <= 0.0, np.inf, numerator / np.sqrt(np.where(free > 0.0, free, 1.0)))
    return _as_output(gap)


def _check_speed_below_v0(speed: float, params: IDMParams) -> float:
    """``speed`` (already finite and > 0) if it is below ``v0``, else a ConfigError."""
    if speed >= params.desired_speed_mps:
        raise ConfigError(
            f"speed_mps = {speed} is out of range (0, {params.desired_speed_mps}) m/s: no IDM "
            "equilibrium exists at or above the desired speed; raise desired_speed_mps "
            f"(the pilot uses PILOT_DESIRED_SPEED_MPS = {PILOT_DESIRED_SPEED_MPS:.3f} m/s)"
        )
    return speed


def realised_time_headway_s(time_headway_s: float, speed_mps: float, params: IDMParams) -> float:
    """Time headway an IDM with ``T = time_headway_s`` actually keeps at a steady speed.

    Args:
        time_headway_s: IDM time headway T [s].
        speed_mps: Common speed of leader and follower [m/s], > 0.
        params: The other IDM parameters (their ``time_headway_s`` is ignored).

    Returns:
        ``equilibrium_gap_m(v) / v`` [s]; ``math.inf`` when ``v >= v0``.

    Raises:
        ConfigError: ``speed_mps`` is not positive and finite.
    """
    speed = _positive("speed_mps", speed_mps, "m/s")
    return float(equilibrium_gap_m(speed, params.with_time_headway(time_headway_s))) / speed


def idm_time_headway_for(
    desired_headway_s: float,
    speed_mps: float,
    params: IDMParams,
    mode: str = "realised",
) -> float:
    """IDM time headway T that realises a desired steady-state time headway.

    Mode ``"realised"`` solves ``gap_eq(v) = v T_des`` for T in closed form:
    ``T = (v T_des sqrt(1 - (v/v0)^delta) - s0 - s1 sqrt(v/v0)) / v``, floored at
    ``IDM_MIN_TIME_HEADWAY_S`` where the jam terms alone exceed the desired gap (low speed).
    Evaluate it at the stage speed (the leader's speed when following, see
    :class:`PersonalHeadway`). Mode ``"literal"`` returns ``desired_headway_s`` (paper).

    Args:
        desired_headway_s: Headway the driver keeps, T_p [s], > 0.
        speed_mps: Speed at which the headway is to be realised [m/s]. In mode
            ``"realised"`` it must be in ``(0, v0)``; values ``<= 0`` return the floor.
        params: IDM parameters (their ``time_headway_s`` is ignored).
        mode: One of :data:`HEADWAY_MODES`.

    Returns:
        IDM time headway T [s].

    Raises:
        ConfigError: Unknown mode, a non-positive desired headway, or ``speed_mps >= v0``
            in mode ``"realised"``.
    """
    if mode not in HEADWAY_MODES:
        raise ConfigError(f"mode = {mode!r} is not one of {HEADWAY_MODES}")
    desired = _positive("desired_headway_s", desired_headway_s, "s")
    if mode == "literal":
        return desired
    speed = check_scalar(speed_mps, "speed_mps")
    if speed <= 0.0:
        # Limit v -> 0+: the jam distance alone exceeds any gap v * T_des.
        return IDM_MIN_TIME_HEADWAY_S
    return float(idm_time_headway_array(desired, speed, params))


def idm_time_headway_array(desired_headway_s: ArrayLike, speed_mps: ArrayLike, params: IDMParams) -> np.ndarray:
    """:func:`idm_time_headway_for` in mode ``"realised"`` over arrays (the pilot on a batch).

    Element for element bit for bit :func:`idm_time_headway_for`, which calls it. Entries
    ``<= 0`` give the floor; the only check is the same ConfigError for a speed at or above
    ``v0`` (the hot path does not validate the headways).
    """
    speed = np.asarray(speed_mps, dtype=float)
    top = float(np.max(speed))
    if top >= params.desired_speed_mps:
        _check_speed_below_v0(top, params)
    moving = speed > 0.0
    speed = np.where(moving, speed, 1.0)
    rel = speed / params.desired_speed_mps
    free = np.sqrt(1.0 - np.power(rel, params.accel_exponent))
    jam = params.jam_distance_m + params.jam_distance_nonlinear_m * np.sqrt(rel)
    headway = (speed * desired_headway_s * free - jam) / speed
    return np.where(moving, np.maximum(headway, IDM_MIN_TIME_HEADWAY_S), IDM_MIN_TIME_HEADWAY_S)


def _interpolate(band_speeds: np.ndarray, headways: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """``np.interp``'s arithmetic (slope, then ``slope * (x - x_j) + y_j``), row by row.

    ``band_speeds`` and ``headways`` are (k,) (one driver, any speed shape) or (n, k) (row i
    interpolated at ``speed[i]``; a row with fewer bands is padded with ``inf`` speeds and
    its last headway), so one driver and a population of drivers are one code path: the
    tables are read through flat indices ``row * k + j``.
    """
    k = band_speeds.shape[-1]
    if band_speeds.ndim == 1 and headways.ndim == 1:
        x = speed  # any shape
        n_rows, x_rows, f_rows, last = 1, 0, 0, k - 1
    else:
        n_rows = max(a.shape[0] for a in (band_speeds, headways) if a.ndim == 2)
        x = np.broadcast_to(speed, (n_rows,))
        x_rows = np.arange(n_rows) * k if band_speeds.ndim == 2 else 0
        f_rows = np.arange(n_rows) * k if headways.ndim == 2 else 0
        last = np.sum(band_speeds < np.inf, axis=-1) - 1
    xp, fp = band_speeds.reshape(-1), headways.reshape(-1)
    if band_speeds.ndim == 1:
        j = np.searchsorted(band_speeds, x, side="right") - 1
    else:
        j = np.sum(band_speeds <= x[:, None], axis=1) - 1
    j = np.maximum(np.minimum(j, np.maximum(last - 1, 0)), 0)
    j1 = np.minimum(j + 1, last)
    x_low, x_high, low, high = xp[x_rows + j], xp[x_rows + j1], fp[f_rows + j], fp[f_rows + j1]
    with np.errstate(invalid="ignore", divide="ignore"):  # one-band rows: 0 / 0, not selected below
        value = (high - low) / (x_high - x_low) * (x - x_low) + low
    value = np.where(x == x_low, low, value)
    return np.where(x >= xp[x_rows + last], fp[f_rows + last], np.where(x <= xp[x_rows], fp[f_rows], value))


def interpolate_headway(
    band_speeds_mps: ArrayLike, headways_s: ArrayLike, speed_mps: ArrayLike
) -> float | np.ndarray:
    """Headway at a speed, interpolated linearly between per-band headways.

    Outside the band range the nearest band's headway is held constant. The same numbers
    as ``np.interp``; ``headways_s`` may also hold one row of band headways per copy.

    Args:
        band_speeds_mps: Strictly increasing band speeds [m/s], shape (k,).
        headways_s: Headway of each band [s], shape (k,), or (n, k) for n copies; finite, > 0.
        speed_mps: Speed(s) at which to evaluate [m/s]; with (n, k) headways a scalar or (n,).

    Returns:
        Headway [s]: a ``float`` for a scalar speed and (k,) headways, else an array.

    Raises:
        ConfigError: Mismatched or empty bands, non-increasing speeds or invalid headways.
    """
    speeds = np.asarray(band_speeds_mps, dtype=float)
    headways = np.asarray(headways_s, dtype=float)
    if speeds.ndim != 1 or speeds.size == 0 or headways.ndim not in (1, 2) or \
            headways.shape[-1] != speeds.shape[0] or headways.size == 0:
        raise ConfigError(
            f"band_speeds_mps (shape {speeds.shape}) and headways_s (shape {headways.shape}) "
            "must be non-empty 1-D arrays of the same length"
        )
    if not np.all(np.isfinite(speeds)) or np.any(np.diff(speeds) <= 0.0):
        raise ConfigError(
            f"band_speeds_mps = {speeds.tolist()} must be finite and strictly increasing"
        )
    if not np.all(np.isfinite(headways)) or np.any(headways <= 0.0):
        raise ConfigError(f"headways_s = {headways.tolist()} must be finite and in (0, inf) s")
    return _as_output(_interpolate(speeds, headways, np.asarray(speed_mps, dtype=float)))


@dataclass(frozen=True)
class PersonalHeadway:
    """A driver's time headway T_p per speed band (paper Table 2), or one row per copy.

    Which speed selects the headway is the caller's choice. The pilot uses the LEADER's
    speed when a leader is present (the stage speed, so the headway does not chase the
    ego's own speed transients while it closes in or falls back) and the ego speed
    otherwise. A population (copy i = driver i) stores one tuple of headways per copy, and
    one tuple of band speeds per copy where the copies' bands differ; :meth:`at` then takes
    one speed per copy.

    Attributes:
        band_speeds_mps: Strictly increasing band speeds [m/s] (e.g. 90..120 km/h): a tuple
            of floats, or one such tuple per copy.
        headways_s: T_p of each band [s]: a tuple of floats, or one such tuple per copy.

    Raises:
        ConfigError: See :func:`interpolate_headway`.
    """

    band_speeds_mps: tuple[float, ...] | tuple[tuple[float, ...], ...]
    headways_s: tuple[float, ...] | tuple[tuple[float, ...], ...]

    def __post_init__(self) -> None:
        def nested(values: object) -> bool:
            return len(values) > 0 and isinstance(values[0], (tuple, list, np.ndarray))

        per_copy_bands = nested(self.band_speeds_mps)
        rows = per_copy_bands or nested(self.headways_s)
        headways = tuple(tuple(float(h) for h in row) for row in self.headways_s) if rows else \
            tuple(float(h) for h in self.headways_s)
        if per_copy_bands:
            speeds = tuple(tuple(float(v) for v in row) for row in self.band_speeds_mps)
            if len(speeds) != len(headways):
                raise ConfigError(f"{len(speeds)} rows of band speeds for {len(headways)} rows of headways")
            for row_speeds, row_headways in zip(speeds, headways):
                interpolate_headway(row_speeds, row_headways, row_speeds[0] if row_speeds else 0.0)
            width = max(len(row) for row in speeds)
            table = np.full((len(speeds), width), np.inf)
            values = np.empty((len(speeds), width))
            for i, (row_speeds, row_headways) in enumerate(zip(speeds, headways)):
                k = len(row_speeds)
                table[i, :k], values[i, :k], values[i, k:] = row_speeds, row_headways, row_headways[-1]
        else:
            speeds = tuple(float(v) for v in self.band_speeds_mps)
            interpolate_headway(speeds, headways, speeds[0] if speeds else 0.0)
            table, values = np.array(speeds), np.array(headways)
        object.__setattr__(self, "band_speeds_mps", speeds)
        object.__setattr__(self, "headways_s", headways)
        object.__setattr__(self, "_speeds", table)
        object.__setattr__(self, "_headways", values)

    @property
    def copies(self) -> int | None:
        """Number of copies with their own headways; ``None`` for one shared row."""
        return self._headways.shape[0] if self._headways.ndim == 2 else None

    @classmethod
    def from_kph(cls, headway_by_band_kph: Mapping[int, float] | Sequence[Mapping[int, float]]) -> PersonalHeadway:
        """Builds it from ``{band speed [km/h]: T_p [s]}`` (the profile format), or a sequence
        of such mappings (one per copy; their bands may differ).

        Raises:
            ConfigError: An empty sequence, or a headway is invalid.
        """
        if isinstance(headway_by_band_kph, Mapping):
            bands = sorted(headway_by_band_kph)
            return cls(tuple(b * KMH for b in bands), tuple(headway_by_band_kph[b] for b in bands))
        mappings = list(headway_by_band_kph)
        if not mappings:
            raise ConfigError("headway_by_band_kph: give one mapping or a non-empty sequence of them")
        bands = [sorted(m) for m in mappings]
        headways = tuple(tuple(m[b] for b in row) for m, row in zip(mappings, bands))
        if all(row == bands[0] for row in bands):
            return cls(tuple(b * KMH for b in bands[0]), headways)
        return cls(tuple(tuple(b * KMH for b in row) for row in bands), headways)

    def rows(self, index: ArrayLike) -> PersonalHeadway:
        """The copies ``index`` (indices into the copies; any index 0 for one shared row)."""
        index = np.asarray(index, dtype=np.int64)
        speeds = self._speeds if self._speeds.ndim == 2 else self._speeds[None, :]
        headways = self._headways if self._headways.ndim == 2 else self._headways[None, :]

        def pick(table: np.ndarray) -> np.ndarray:
            return table[index] if table.shape[0] > 1 else table[np.zeros_like(index)]

        if speeds.shape[0] == 1:
            return PersonalHeadway(tuple(speeds[0].tolist()), tuple(map(tuple, pick(headways).tolist())))
        bands = [row[row < np.inf] for row in pick(speeds)]
        return PersonalHeadway(tuple(tuple(b.tolist()) for b in bands),
                               tuple(tuple(h[:len(b)].tolist()) for b, h in zip(bands, pick(headways))))

    def at(self, speed_mps: ArrayLike) -> float | np.ndarray:
        """T_p [s] at ``speed_mps`` [m/s], linear between bands, constant outside.

        With one row per copy, ``speed_mps`` is a scalar or one speed per copy (n,).
        """
        return _as_output(_interpolate(self._speeds, self._headways, np.asarray(speed_mps, dtype=float)))
