"""The laws the simulated world runs: kinematic bicycle, IDM acceleration, offset steering.

Pure, simulator-free maths shared by the env (ego, leader, adjacent traffic), the pilot,
the human-driver model and the IDM calibration. Personal parameters and their validation
live above, in :mod:`controllers`. Derivations: ``docs/dynamics.md``.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from numpy.typing import ArrayLike

from hwp_env.checks import check_scalar

__all__ = [
    "MAX_SPEED_MPS",
    "SCALAR_OPS",
    "ARRAY_OPS",
    "KinematicBicycle",
    "bicycle_step_array",
    "IDM_EMERGENCY_DECEL_MPS2",
    "idm_acceleration_array",
    "LateralTrackingGains",
    "lateral_tracking_steering",
    "lateral_tracking_steering_array",
]

#: Speeds are clipped to [0, MAX_SPEED_MPS]: highway-env's 40 m/s cap, no reversing.
MAX_SPEED_MPS = 40.0
_any, _all = np.logical_or.reduce, np.logical_and.reduce  # ndarray.any/all without their wrappers (hot path)

# Each law below is written once, on an ``ops`` namespace: the builtins and numpy's own
# trigonometric kernels on Python floats for the single env, numpy ufuncs on arrays for the
# batched simulator. Both evaluate the same IEEE operations in the same order with the same
# kernels, so a batched copy reproduces the single env exactly on every CPU (``math``'s C
# library differs from numpy's SIMD kernels by an ulp on AVX-512 machines, docs/batched.md).


def _on_floats(ufunc):
    def call(x: float, _ufunc=ufunc) -> float:
        return float(_ufunc(x))
    return call


def _blank_float(out: list, start: int, stop: int, present: bool, values: tuple) -> None:
    if not present:
        out[start:stop] = values


def _blank_array(out: np.ndarray, start: int, stop: int, present: np.ndarray, values: tuple) -> None:
    out[start:stop, ~present] = np.reshape(values, (-1, 1))


def _select_array(mask: np.ndarray, *values: np.ndarray) -> list[tuple]:
    rows = np.flatnonzero(mask)
    return list(zip(rows.tolist(), *(np.asarray(v)[rows].tolist() for v in values)))


# Besides the kernels, the namespaces carry what the world (:mod:`hwp_env.world`) needs to
# write its assembly once: ``where`` and the reductions (a conditional expression and
# ``bool`` on floats), ``take`` (a list index or ``ndarray.take``), ``of_batch`` (a
# :class:`~hwp_env.traffic.TrafficBatch` result of one copy as a Python value, or as is),
# ``blank`` (fill an absent vehicle's observation fields) and ``select`` (the copies where
# a mask holds, with their values: for the rare per-copy work of a leader's appearance).
SCALAR_OPS = SimpleNamespace(sin=_on_floats(np.sin), cos=_on_floats(np.cos), tan=_on_floats(np.tan),
                             atan=_on_floats(np.arctan), asin=_on_floats(np.arcsin), minimum=min, maximum=max,
                             where=lambda c, a, b: a if c else b, any=bool, all=bool, not_=operator.not_,
                             take=operator.getitem, of_batch=lambda a: a.item(), copy=lambda x: x,
                             blank=_blank_float, select=lambda mask, *values: [(0, *values)] if mask else [])
ARRAY_OPS = SimpleNamespace(sin=np.sin, cos=np.cos, tan=np.tan, atan=np.arctan, asin=np.arcsin,
                             minimum=np.minimum, maximum=np.maximum,
                             where=np.where, any=np.logical_or.reduce, all=np.logical_and.reduce,
                             not_=np.logical_not, take=lambda table, i: table.take(i, axis=-1),
                             of_batch=lambda a: a, copy=np.copy, blank=_blank_array, select=_select_array)


def _bicycle_step(ops, x, y, psi, v, accel, steering, dt, length):
    """One explicit-Euler step of highway-env's bicycle; returns ``(x, y, psi, v, a, beta)``."""
    beta = ops.atan(0.5 * ops.tan(steering))
    course = psi + beta
    x = x + v * ops.cos(course) * dt
    y = y + v * ops.sin(course) * dt
    psi = psi + v * ops.sin(beta) / (0.5 * length) * dt
    v_new = ops.minimum(ops.maximum(v + accel * dt, 0.0), MAX_SPEED_MPS)
    return x, y, psi, v_new, (v_new - v) / dt, beta


def bicycle_step_array(x: np.ndarray, y: np.ndarray, psi: np.ndarray, v: np.ndarray, accel: ArrayLike,
                       steering: ArrayLike, dt: float, length: float) -> tuple[np.ndarray, ...]:
    """:meth:`KinematicBicycle.step` on arrays of vehicles (the batched simulator).

    Returns:
        New arrays ``(x, y, psi, v, a, beta)``, bit for bit what :class:`KinematicBicycle`
        computes for each element.
    """
    return _bicycle_step(ARRAY_OPS, x, y, psi, v, accel, steering, dt, length)


class KinematicBicycle:
    """highway-env's ``Vehicle.step`` in the road frame of a straight road.

    State: ``x`` along the road, ``y`` lateral (+ left), heading ``psi`` (+ counter-
    clockwise), speed ``v`` in [0, MAX_SPEED_MPS]; centre of gravity at half length,
    explicit Euler. ``a``, ``steering`` and ``beta`` hold the last step's inputs.
    """

    __slots__ = ("x", "y", "psi", "v", "a", "steering", "beta")

    def __init__(self, x: float = 0.0, y: float = 0.0, v: float = 0.0) -> None:
        self.x, self.y, self.psi, self.v = x, y, 0.0, v
        self.a = self.steering = self.beta = 0.0

    def step(self, accel: float, steering: float, dt: float, length: float) -> None:
        """Advance ``dt`` seconds with a longitudinal acceleration and a front-wheel angle."""
        self.x, self.y, self.psi, self.v, self.a, self.beta = _bicycle_step(
            SCALAR_OPS, self.x, self.y, self.psi, self.v, accel, steering, dt, length)
        self.steering = steering

    @property
    def lateral_speed(self) -> float:
        """Lateral speed [m/s], + left."""
        return self.v * SCALAR_OPS.sin(self.psi + self.beta)


#: Largest deceleration the IDM returns [m/s^2] (about 0.92 g, a dry-road full brake); a
#: gap <= 0 returns exactly this. The clip keeps the output finite and monotone in the gap.
IDM_EMERGENCY_DECEL_MPS2 = 9.0
_MIN_DIVISOR_GAP_M = 1e-9


def _speed_ratio_power(rel: np.ndarray, delta: ArrayLike) -> np.ndarray:
    """``rel ** delta``, with IDM's usual delta = 4 as two squarings wherever it occurs.

    Two exact IEEE products give the same on every CPU (numpy's SIMD ``power`` does not,
    docs/batched.md) in a third of the time; chosen per element, so a delta given as a
    scalar or inside an array gives the same value.
    """
    if isinstance(delta, float):
        return np.square(np.square(rel)) if delta == 4.0 else np.power(rel, delta)
    four = np.equal(delta, 4.0)
    if not _any(four, axis=None):  # a calibration's fitted exponents: one test, then power
        return np.power(rel, delta)
    if _all(four, axis=None):
        return np.square(np.square(rel))
    return np.where(four, np.square(np.square(rel)), np.power(rel, delta))


def idm_acceleration_array(
    speed_mps: ArrayLike,
    gap_m: ArrayLike,
    approach_rate_mps: ArrayLike,
    desired_speed_mps: ArrayLike,
    time_headway_s: ArrayLike,
    max_accel_mps2: ArrayLike,
    comfort_decel_mps2: ArrayLike,
    accel_exponent: ArrayLike,
    jam_distance_m: ArrayLike,
    jam_distance_nonlinear_m: ArrayLike,
) -> np.ndarray:
    """IDM acceleration (paper Eq. 3 and 4), broadcast over every argument.

    ``a [1 - (v/v0)^delta - (s*/s)^2]`` with ``s* = s0 + s1 sqrt(v/v0) + max(0, v T + v dv /
    (2 sqrt(a b)))``. The hot path: no validation (see :class:`controllers.idm.IDMParams`).

    Args:
        speed_mps: ego speed v [m/s]; negative values count as 0.
        gap_m: net gap s [m]; ``np.inf`` is a free road; ``<= 0`` gives the emergency brake.
        approach_rate_mps: ``v - v_leader`` [m/s], positive when closing in.
        desired_speed_mps, time_headway_s, max_accel_mps2, comfort_decel_mps2,
            accel_exponent, jam_distance_m, jam_distance_nonlinear_m: v0, T, a, b, delta,
            s0, s1.

    Returns:
        Acceleration [m/s^2] in ``[-IDM_EMERGENCY_DECEL_MPS2, a]``, float64, broadcast shape.
    """
    gap = np.asarray(gap_m, dtype=float)
    v = np.maximum(speed_mps, 0.0)
    rel = v / desired_speed_mps
    dynamic = v * time_headway_s + v * approach_rate_mps / (
        2.0 * np.sqrt(np.multiply(max_accel_mps2, comfort_decel_mps2))
    )
    s_star = np.maximum(dynamic, 0.0)
    if np.ndim(jam_distance_nonlinear_m) or jam_distance_nonlinear_m != 0.0:
        s_star = jam_distance_m + jam_distance_nonlinear_m * np.sqrt(rel) + s_star
    else:  # the traffic's s1 = 0: s0 + 0 * sqrt(rel) is s0 exactly, without the square root
        s_star = jam_distance_m + s_star
    # A floor on the divisor avoids overflow for vanishing gaps (such entries end at the
    # emergency clip anyway); gap <= 0 entries are overwritten below. Ufuncs, not ``**``: on
    # a numpy scalar ``**`` is the C library's pow, on an array numpy's SIMD kernel, which
    # differ by an ulp on AVX-512 machines (docs/batched.md).
    interaction = np.square(s_star / np.maximum(gap, _MIN_DIVISOR_GAP_M))
    accel = max_accel_mps2 * (1.0 - _speed_ratio_power(rel, accel_exponent) - interaction)
    positive = gap > 0.0  # False for NaN too: an unknown gap brakes
    if not _all(positive, axis=None):
        accel = np.where(positive, accel, -IDM_EMERGENCY_DECEL_MPS2)
    return np.maximum(accel, -IDM_EMERGENCY_DECEL_MPS2)


#: Below this speed the course-angle inversion divides by a floor value [m/s].
_MIN_STEERING_SPEED_MPS = 1.0
#: The outer loop never asks for a course angle steeper than this [rad] (about 17 deg).
_MAX_COURSE_RAD = 0.3


@dataclass(frozen=True)
class LateralTrackingGains:
    """Gains of the offset-tracking steering law.

    Args:
        lateral_gain_per_s: ``k_y``, lateral error to lateral speed [1/s].
        heading_gain_per_s: ``k_psi``, course error to yaw rate [1/s]; ``k_y = k_psi / 4``
            makes the linearised loop critically damped.
        max_lateral_accel_mps2: the commanded yaw rate is limited to ``this / v`` [m/s^2].
    """

    lateral_gain_per_s: float = 2.0
    heading_gain_per_s: float = 8.0
    max_lateral_accel_mps2: float = 2.0

    def __post_init__(self) -> None:
        for name in ("lateral_gain_per_s", "heading_gain_per_s"):
            check_scalar(getattr(self, name), name, min_val=0.0, max_val=50.0, include_boundaries="right",
                         unit="1/s")
        check_scalar(self.max_lateral_accel_mps2, "max_lateral_accel_mps2", min_val=0.0, max_val=10.0,
                     include_boundaries="right", unit="m/s^2")


_DEFAULT_GAINS = LateralTrackingGains()


def lateral_tracking_steering(
    lateral_offset_m: float,
    heading_rad: float,
    speed_mps: float,
    reference_m: float,
    reference_rate_mps: float = 0.0,
    reference_accel_mps2: float = 0.0,
    *,
    length_m: float = 5.0,
    gains: LateralTrackingGains = _DEFAULT_GAINS,
) -> float:
    """Front-wheel angle [rad] that makes a :class:`KinematicBicycle` track a lateral offset.

    A cascade with feed-forward (the one offset tracker of hwp: the leader's offsets, the
    env's reference mode, the pilot and the human model): desired course
    ``asin((dy_ref + k_y e) / v)``, desired yaw rate ``ddy_ref / v + k_psi (course - psi)``
    limited to ``max_lateral_accel / v``, inverted through the bicycle's
    ``r = v sin(beta) / (L/2)``, ``beta = atan(tan(delta) / 2)``. Unclipped: the caller
    applies its actuator range.

    Args:
        lateral_offset_m, heading_rad, speed_mps: the vehicle's state (+ left, + CCW).
        reference_m, reference_rate_mps, reference_accel_mps2: the offset to track and its
            first two time derivatives (feed-forward).
        length_m: vehicle length [m]; the axles sit ``length_m / 2`` from the centre.
        gains: the loop gains.
    """
    return _lateral_tracking(SCALAR_OPS, lateral_offset_m, heading_rad, speed_mps, reference_m,
                             reference_rate_mps, reference_accel_mps2, length_m, gains)


def lateral_tracking_steering_array(
    lateral_offset_m: np.ndarray,
    heading_rad: np.ndarray,
    speed_mps: np.ndarray,
    reference_m: ArrayLike,
    reference_rate_mps: ArrayLike = 0.0,
    reference_accel_mps2: ArrayLike = 0.0,
    *,
    length_m: float = 5.0,
    gains: LateralTrackingGains = _DEFAULT_GAINS,
) -> np.ndarray:
    """:func:`lateral_tracking_steering` on arrays of vehicles, bit for bit the same law."""
    return _lateral_tracking(ARRAY_OPS, lateral_offset_m, heading_rad, speed_mps, reference_m,
                             reference_rate_mps, reference_accel_mps2, length_m, gains)


def _lateral_tracking(ops, lateral_offset_m, heading_rad, speed_mps, reference_m, reference_rate_mps,
                      reference_accel_mps2, length_m, gains):
    v = ops.maximum(speed_mps, _MIN_STEERING_SPEED_MPS)
    lateral_speed = reference_rate_mps + gains.lateral_gain_per_s * (reference_m - lateral_offset_m)
    course = ops.asin(ops.maximum(-_MAX_COURSE_RAD, ops.minimum(_MAX_COURSE_RAD, lateral_speed / v)))
    yaw_rate = reference_accel_mps2 / v + gains.heading_gain_per_s * (course - heading_rad)
    max_yaw_rate = gains.max_lateral_accel_mps2 / v
    yaw_rate = ops.minimum(ops.maximum(yaw_rate, -max_yaw_rate), max_yaw_rate)
    sin_beta = ops.maximum(-1.0, ops.minimum(1.0, yaw_rate * (length_m / 2.0) / v))
    return ops.atan(2.0 * ops.tan(ops.asin(sin_beta)))
