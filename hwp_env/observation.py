"""Observation layout of the hwp scenarios (a numpy ``float32`` vector, not highway-env's pandas ``Kinematics``).

:data:`OBSERVATION_FIELDS` is the single source of the layout: the env builds its
``Box`` from it, its docstring table is generated from it, and policies index the vector
with :data:`OBS` (``obs[OBS.gap_m]``). Values are clipped to the bounds, so the
observation is always finite. Lateral quantities use ISO 8855 signs (+ left) and are
measured from the ego-lane centre unless said otherwise. When a vehicle is absent its
flag is 0, its gap reads the sensor range and its other fields read 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

__all__ = ["ObsField", "OBSERVATION_FIELDS", "OBS", "SENSOR_RANGE_M", "observation_table",
           "observation_bounds", "pack_observation"]

#: Gaps are reported up to this distance; an absent vehicle reads this value [m].
SENSOR_RANGE_M = 300.0


@dataclass(frozen=True)
class ObsField:
    name: str
    unit: str
    low: float
    high: float
    meaning: str


OBSERVATION_FIELDS: tuple[ObsField, ...] = (
    ObsField("ego_speed_mps", "m/s", 0.0, 45.0, "ego speed"),
    ObsField("ego_accel_mps2", "m/s^2", -10.0, 10.0, "ego longitudinal acceleration"),
    ObsField("ego_lateral_offset_m", "m", -10.0, 20.0, "ego offset from the ego-lane centre, + left"),
    ObsField("ego_heading_rad", "rad", -np.pi, np.pi, "ego heading relative to the lane"),
    ObsField("ego_lateral_speed_mps", "m/s", -10.0, 10.0, "ego lateral speed, + left"),
    ObsField("leader_present", "-", 0.0, 1.0, "1 if a leader is on the road (on-ramp, ego lane or off-ramp)"),
    ObsField("leader_gap_m", "m", -10.0, SENSOR_RANGE_M, "net gap to the leader, bumper to bumper"),
    ObsField("leader_relative_speed_mps", "m/s", -45.0, 45.0, "leader speed minus ego speed"),
    ObsField("leader_lateral_offset_m", "m", -3.0, 3.0, "leader offset from the centre of its own lane, + left"),
    ObsField("leader_lateral_speed_mps", "m/s", -5.0, 5.0, "leader lateral speed, + left"),
    ObsField("leader_settled", "-", 0.0, 1.0, "1 once the leader has merged into the ego lane, 0 while it merges or leaves"),
    ObsField("leader_lane_position_m", "m", -10.0, 20.0, "leader offset from the ego-lane centre, + left"),
    ObsField("adjacent_front_present", "-", 0.0, 1.0, "1 if a vehicle is ahead in the lane left of the ego lane"),
    ObsField("adjacent_front_gap_m", "m", -10.0, SENSOR_RANGE_M, "net gap to it (negative: alongside)"),
    ObsField("adjacent_front_relative_speed_mps", "m/s", -45.0, 45.0, "its speed minus ego speed"),
    ObsField("adjacent_rear_present", "-", 0.0, 1.0, "1 if a vehicle is behind in the lane left of the ego lane"),
    ObsField("adjacent_rear_gap_m", "m", -10.0, SENSOR_RANGE_M, "net gap from it to the ego (negative: alongside)"),
    ObsField("adjacent_rear_relative_speed_mps", "m/s", -45.0, 45.0, "its speed minus ego speed"),
)

#: Index of every field by name: ``obs[OBS.leader_gap_m]``.
OBS = SimpleNamespace(**{f.name: i for i, f in enumerate(OBSERVATION_FIELDS)})


def observation_bounds() -> tuple[np.ndarray, np.ndarray]:
    low = np.array([f.low for f in OBSERVATION_FIELDS], dtype=np.float32)
    high = np.array([f.high for f in OBSERVATION_FIELDS], dtype=np.float32)
    return low, high


_LOW, _HIGH = observation_bounds()


def pack_observation(values) -> np.ndarray:
    """The observation from its field values in :data:`OBSERVATION_FIELDS` order.

    Python floats give the single env's ``(18,)`` vector; ``(n,)`` arrays (the batched
    simulator) give ``(n, 18)``. Converted to float32, then clipped to the bounds.
    """
    out = np.asarray(values, dtype=np.float32)
    if out.ndim == 2:
        out = np.ascontiguousarray(out.T)
    np.minimum(np.maximum(out, _LOW, out=out), _HIGH, out=out)  # np.clip, without its overhead
    return out


def observation_table() -> str:
    """The observation layout as a reStructuredText-style table for docstrings and docs."""
    rows = ["| Index | Name | Unit | Min | Max | Meaning |", "|---|---|---|---|---|---|"]
    for i, f in enumerate(OBSERVATION_FIELDS):
        rows.append(f"| {i} | {f.name} | {f.unit} | {f.low:g} | {f.high:g} | {f.meaning} |")
    return "\n".join(rows)
