"""Steering law that makes a kinematic-bicycle vehicle track a lateral-offset reference.

highway-env's own ``ControlledVehicle.steering_control`` only steers towards the lane
centre; nothing in it tracks an offset inside the lane. This module is the one
implementation of offset tracking in hwp: the scripted leader's in-lane offsets, the
env's ``action_mode="reference"`` and the pilot's steering in ``action_mode="control"``
all call :func:`lateral_tracking_steering`.

The law is a two-loop cascade with feed-forward, written in the road frame of a straight
road (ISO 8855 signs: lateral offset ``y`` positive to the left, heading ``psi`` positive
counter-clockwise, both relative to the lane direction):

* outer loop: desired course ``theta_d = asin((dy_ref + k_y * (y_ref - y)) / v)``;
* inner loop: desired yaw rate ``r_d = ddy_ref / v + k_psi * (theta_d - psi)``;
* the yaw rate is limited so that the lateral acceleration ``v * r`` stays below
  ``max_lateral_accel_mps2`` (2 m/s^2);
* the kinematic bicycle (highway-env's ``Vehicle``, centre of gravity at half length):
  ``r = v * sin(beta) / (L / 2)`` and ``beta = atan(tan(delta) / 2)``, inverted for the
  front-wheel angle ``delta``.

Linearised, the lateral error obeys ``e'' + k_psi e' + k_psi k_y e = 0``; the default gains
(``k_psi = 8 1/s``, ``k_y = k_psi / 4 = 2 1/s``) make it critically damped, so a smooth
reference is followed without overshoot, and the feed-forward terms remove the lag that a
pure feedback loop shows (about 0.24 m on a 0.6 m offset at 33 m/s without them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hwp_env.errors import ConfigError

__all__ = ["LateralTrackingGains", "lateral_tracking_steering"]

#: Below this speed the course-angle inversion divides by a floor value [m/s].
_MIN_SPEED_MPS = 1.0
#: The outer loop never asks for a course angle steeper than this [rad] (about 17 deg).
_MAX_COURSE_RAD = 0.3


@dataclass(frozen=True)
class LateralTrackingGains:
    """Gains of the offset-tracking steering law.

    Args:
        lateral_gain_per_s: ``k_y``, lateral error to lateral speed [1/s].
        heading_gain_per_s: ``k_psi``, course error to yaw rate [1/s].
        max_lateral_accel_mps2: the commanded yaw rate is limited to ``this / v``, so the
            lateral acceleration ``v * r`` stays below it (lane-keeping systems limit it to
            a few m/s^2 for comfort) [m/s^2].
    """

    lateral_gain_per_s: float = 2.0
    heading_gain_per_s: float = 8.0
    max_lateral_accel_mps2: float = 2.0

    def __post_init__(self) -> None:
        for name in ("lateral_gain_per_s", "heading_gain_per_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= 50.0):
                raise ConfigError(f"{name} = {value!r} is out of range (0, 50] 1/s")
        value = self.max_lateral_accel_mps2
        if not (math.isfinite(value) and 0.0 < value <= 10.0):
            raise ConfigError(f"max_lateral_accel_mps2 = {value!r} is out of range (0, 10] m/s^2")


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
    """Front-wheel steering angle that tracks a lateral-offset reference.

    Args:
        lateral_offset_m: the vehicle's lateral offset from the lane centre [m], + left.
        heading_rad: heading relative to the lane direction [rad], + counter-clockwise.
        speed_mps: longitudinal speed [m/s].
        reference_m: desired lateral offset [m].
        reference_rate_mps: time derivative of the reference (feed-forward) [m/s].
        reference_accel_mps2: second time derivative of the reference [m/s^2].
        length_m: vehicle length [m]; the bicycle's axle distance from the centre is
            ``length_m / 2`` as in highway-env.
        gains: the loop gains.

    Returns:
        The steering angle [rad] (unclipped: the caller applies its actuator range).
    """
    v = max(speed_mps, _MIN_SPEED_MPS)
    lateral_speed = reference_rate_mps + gains.lateral_gain_per_s * (reference_m - lateral_offset_m)
    course = math.asin(max(-_MAX_COURSE_RAD, min(_MAX_COURSE_RAD, lateral_speed / v)))
    yaw_rate = reference_accel_mps2 / v + gains.heading_gain_per_s * (course - heading_rad)
    max_yaw_rate = gains.max_lateral_accel_mps2 / v
    yaw_rate = min(max(yaw_rate, -max_yaw_rate), max_yaw_rate)
    sin_beta = max(-1.0, min(1.0, yaw_rate * (length_m / 2.0) / v))
    return math.atan(2.0 * math.tan(math.asin(sin_beta)))
