"""A read-only picture of the simulated world at one instant, for views and loggers.

:meth:`hwp_env.envs.HighwayScenarioEnv.scene` returns a :class:`SceneState`; every view
(highway-env's top-down rendering, the driver's-eye view of ``hwp drive``) draws from it,
never from the env's private state. Positions are in the road frame: ``x_m`` along the
road, ``lateral_m`` from the ego-lane centre (ISO 8855, + left).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["VehiclePose", "RampLayout", "SceneState"]


@dataclass(frozen=True)
class VehiclePose:
    """One vehicle's body: centre position, heading (+ CCW), speed and size."""

    x_m: float
    lateral_m: float
    heading_rad: float
    speed_mps: float
    length_m: float
    width_m: float


@dataclass(frozen=True)
class RampLayout:
    """Where one stage's on-ramp and off-ramp lie along the road [m].

    The ramp lane is the lane right of the ego lane (centre at ``-lane_width_m``). The
    leader appears at ``spawn_x_m`` on the acceleration lane, has merged by
    ``merge_end_x_m``, starts its exit at ``exit_start_x_m`` and leaves the road at
    ``removal_x_m`` (positions the leader reaches at its stage speed).
    """

    stage_index: int
    spawn_x_m: float
    merge_end_x_m: float
    exit_start_x_m: float
    removal_x_m: float


@dataclass(frozen=True)
class SceneState:
    """Everything a view needs to draw one frame.

    Attributes:
        time_s: simulated time since reset [s].
        ego, leader: the ego and (``None`` when absent) the leader.
        leader_stage: the leader's stage (-1 without a leader).
        leader_settled: whether the leader is settled in the ego lane.
        traffic: the adjacent traffic (:meth:`~hwp_env.envs.HighwayScenarioEnv.traffic_snapshot`).
        ramps: the ramps of every stage whose leader has appeared so far.
        collision: whether the ego has collided.
        lanes_count, lane_width_m: the road (the ego drives in the rightmost lane).
    """

    time_s: float
    ego: VehiclePose
    leader: VehiclePose | None
    leader_stage: int
    leader_settled: bool
    traffic: Mapping[str, Any]
    ramps: tuple[RampLayout, ...]
    collision: bool
    lanes_count: int
    lane_width_m: float
