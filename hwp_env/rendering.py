"""highway-env scene for rendering an hwp episode (built only when a frame is drawn).

The simulation state lives in the env's own arrays; this module mirrors it into
highway-env ``Road``/``StraightLane``/``Vehicle`` objects so highway-env's ``EnvViewer``
can draw it. Frames are in highway-env's screen frame: x along the road, y to the
right (lane 0 is the leftmost), so an ISO lateral offset ``y`` (+ left, from the ego-lane
centre) maps to ``(lanes_count - 1) * lane_width - y``. The leader is drawn in orange,
the ego in green and the adjacent traffic in blue; the on-ramp and off-ramp of a stage are
added when its leader appears.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from hwp_env.config import KMH

if TYPE_CHECKING:
    from hwp_env.envs import HighwayScenarioEnv

__all__ = ["RenderScene", "EGO_COLOR", "LEADER_COLOR", "TRAFFIC_COLOR"]

EGO_COLOR = (50, 200, 0)
LEADER_COLOR = (255, 120, 0)
TRAFFIC_COLOR = (100, 200, 255)
_RAMP_ANGLE_OFFSET_M = 20.0
_RAMP_TAPER_M = 120.0


class RenderScene:
    """Mirror of an env's state as highway-env objects."""

    def __init__(self, env: HighwayScenarioEnv) -> None:
        self.env = env
        cfg = env.scenario_config
        self.width = cfg.lane_width_m
        self.n = cfg.lanes_count
        network = RoadNetwork()
        length = env.episode_duration_s * 45.0 + 2000.0
        c, s, n_ = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE
        for i in range(self.n):
            left = c if i == 0 else s
            right = c if i == self.n - 1 else n_
            network.add_lane("a", "b", StraightLane([-1000.0, i * self.width], [length, i * self.width],
                                                    width=self.width, line_types=(left, right),
                                                    speed_limit=100.0))
        self.road = Road(network=network, np_random=env.np_random, record_history=False)
        self._ramp_count = 0
        self._pool: list[Vehicle] = []
        if env.script is not None and env._leader is not None:
            self.add_ramps(env._leader_stage, env._leader.x)

    def _hw_y(self, y_iso: float) -> float:
        return (self.n - 1) * self.width - y_iso

    def add_ramps(self, stage_index: int, leader_x_m: float) -> None:
        """Add the on-ramp and off-ramp of a stage whose leader appears at ``leader_x_m``."""
        script = self.env.script
        stage = script.stages[stage_index]
        speed = stage.speed_kmh * KMH
        y_ramp = self.n * self.width
        merge_end = leader_x_m + speed * (stage.merge_end_s - stage.start_s)
        exit_start = leader_x_m + speed * (stage.exit_start_s - stage.start_s)
        removal = leader_x_m + speed * (stage.removal_s - stage.start_s)
        c, s = LineType.CONTINUOUS_LINE, LineType.STRIPED
        tag = f"r{self._ramp_count}"
        self._ramp_count += 1
        net = self.road.network
        start = leader_x_m - 40.0
        net.add_lane(f"{tag}on0", f"{tag}on1", StraightLane(
            [start - _RAMP_TAPER_M, y_ramp + _RAMP_ANGLE_OFFSET_M], [start, y_ramp],
            width=self.width, line_types=(c, c), speed_limit=100.0))
        net.add_lane(f"{tag}on1", f"{tag}on2", StraightLane(
            [start, y_ramp], [merge_end + 30.0, y_ramp], width=self.width, line_types=(s, c),
            speed_limit=100.0))
        net.add_lane(f"{tag}off0", f"{tag}off1", StraightLane(
            [exit_start - 30.0, y_ramp], [removal, y_ramp], width=self.width, line_types=(s, c),
            speed_limit=100.0))
        net.add_lane(f"{tag}off1", f"{tag}off2", StraightLane(
            [removal, y_ramp], [removal + _RAMP_TAPER_M, y_ramp + _RAMP_ANGLE_OFFSET_M],
            width=self.width, line_types=(c, c), speed_limit=100.0))

    def _vehicle(self, i: int, x: float, y_iso: float, heading: float, speed: float,
                 length: float, width: float, color: tuple[int, int, int]) -> Vehicle:
        while len(self._pool) <= i:
            self._pool.append(Vehicle(self.road, np.zeros(2), 0.0, 0.0))
        v = self._pool[i]
        v.position = np.array([x, self._hw_y(y_iso)])
        v.heading = -heading
        v.speed = speed
        v.LENGTH, v.WIDTH = length, width
        v.color = color
        v.crashed = False
        return v

    def sync(self) -> None:
        """Copy the env's current state into the highway-env objects it renders."""
        env = self.env
        cfg = env.scenario_config
        ego = env._ego
        vehicles = [self._vehicle(0, ego.x, ego.y, ego.psi, ego.v, cfg.vehicle_length_m,
                                  cfg.ego_width_m, EGO_COLOR)]
        vehicles[0].crashed = bool(env._collision)
        k = 1
        leader = env._leader
        if leader is not None:
            vehicles.append(self._vehicle(k, leader.x, leader.y, leader.psi, leader.v,
                                          cfg.vehicle_length_m, cfg.leader_width_m, LEADER_COLOR))
            k += 1
        traffic = env._traffic
        for j in range(traffic.count):
            vehicles.append(self._vehicle(k + j, float(traffic.x[j]), float(traffic.y[j]), 0.0,
                                          float(traffic.v[j]), traffic.length_m, traffic.width_m,
                                          TRAFFIC_COLOR))
        self.road.vehicles = vehicles
        env.road = self.road
        env.controlled_vehicles = [vehicles[0]]
