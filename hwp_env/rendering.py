"""highway-env's top-down view of an hwp episode (its objects are built only to draw a frame).

:class:`RenderScene` mirrors a :class:`~hwp_env.scene.SceneState` into highway-env
``Road``/``StraightLane``/``Vehicle`` objects so highway-env's ``EnvViewer`` can draw it. Frames are in highway-env's screen frame: x along the road, y to the
right (lane 0 is the leftmost), so an ISO lateral offset ``y`` (+ left, from the ego-lane
centre) maps to ``(lanes_count - 1) * lane_width - y``. The leader is drawn in orange,
the ego in green and the adjacent traffic in blue; the on-ramp and off-ramp of a stage are
added when its leader appears. The same mirror feeds highway-env's observation types
(``config={"observation": {...}}``): every vehicle gets its lane, and the ego is an
``MDPVehicle`` (its speed index is what ``TimeToCollision`` reads).
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.controller import MDPVehicle
from highway_env.vehicle.kinematics import Vehicle

from hwp_env.config import ScenarioConfig
from hwp_env.scene import RampLayout, SceneState

__all__ = ["RenderScene", "EGO_COLOR", "LEADER_COLOR", "TRAFFIC_COLOR"]

EGO_COLOR = (50, 200, 0)
LEADER_COLOR = (255, 120, 0)
TRAFFIC_COLOR = (100, 200, 255)
_RAMP_ANGLE_OFFSET_M = 20.0
_RAMP_TAPER_M = 120.0


class RenderScene:
    """highway-env objects mirroring the scenes of one episode."""

    def __init__(self, config: ScenarioConfig, episode_duration_s: float, np_random: np.random.Generator) -> None:
        self.width = config.lane_width_m
        self.n = config.lanes_count
        network = RoadNetwork()
        length = episode_duration_s * 45.0 + 2000.0
        c, s, n_ = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE
        for i in range(self.n):
            left = c if i == 0 else s
            right = c if i == self.n - 1 else n_
            network.add_lane("a", "b", StraightLane([-1000.0, i * self.width], [length, i * self.width],
                                                    width=self.width, line_types=(left, right),
                                                    speed_limit=100.0))
        self.road = Road(network=network, np_random=np_random, record_history=False)
        self._ramps_drawn = 0
        self._pool: list[Vehicle] = []

    def _hw_y(self, y_iso: float) -> float:
        return (self.n - 1) * self.width - y_iso

    def _add_ramps(self, ramp: RampLayout) -> None:
        """Add the on-ramp and off-ramp lanes of one stage."""
        y_ramp = self.n * self.width
        c, s = LineType.CONTINUOUS_LINE, LineType.STRIPED
        tag = f"r{ramp.stage_index}-{self._ramps_drawn}"
        net = self.road.network
        start = ramp.spawn_x_m - 40.0
        net.add_lane(f"{tag}on0", f"{tag}on1", StraightLane(
            [start - _RAMP_TAPER_M, y_ramp + _RAMP_ANGLE_OFFSET_M], [start, y_ramp],
            width=self.width, line_types=(c, c), speed_limit=100.0))
        net.add_lane(f"{tag}on1", f"{tag}on2", StraightLane(
            [start, y_ramp], [ramp.merge_end_x_m + 30.0, y_ramp], width=self.width, line_types=(s, c),
            speed_limit=100.0))
        net.add_lane(f"{tag}off0", f"{tag}off1", StraightLane(
            [ramp.exit_start_x_m - 30.0, y_ramp], [ramp.removal_x_m, y_ramp], width=self.width,
            line_types=(s, c), speed_limit=100.0))
        net.add_lane(f"{tag}off1", f"{tag}off2", StraightLane(
            [ramp.removal_x_m, y_ramp], [ramp.removal_x_m + _RAMP_TAPER_M, y_ramp + _RAMP_ANGLE_OFFSET_M],
            width=self.width, line_types=(c, c), speed_limit=100.0))
        self._ramps_drawn += 1

    def _vehicle(self, i: int, x: float, y_iso: float, heading: float, speed: float,
                 length: float, width: float, color: tuple[int, int, int], lane: int | None) -> Vehicle:
        """Pooled vehicle ``i`` at a pose; ``lane`` its highway-env main-lane index (None: search)."""
        while len(self._pool) <= i:
            cls = MDPVehicle if not self._pool else Vehicle
            self._pool.append(cls(self.road, np.zeros(2), 0.0, 0.0))
        v = self._pool[i]
        v.position = np.array([x, self._hw_y(y_iso)])
        if lane is None:  # off the main lanes (the leader on a ramp): highway-env's search
            v.lane_index = self.road.network.get_closest_lane_index(v.position, -heading)
        else:
            v.lane_index = ("a", "b", lane)
        v.lane = self.road.network.get_lane(v.lane_index)
        v.heading = -heading
        v.speed = speed
        v.LENGTH, v.WIDTH = length, width
        v.color = color
        v.crashed = False
        return v

    def sync(self, scene: SceneState) -> tuple[Road, Vehicle]:
        """Mirror ``scene``; returns the road to draw and the ego's vehicle object."""
        for ramp in scene.ramps[self._ramps_drawn:]:
            self._add_ramps(ramp)
        ego = scene.ego
        n, w = self.n, self.width
        ego_lane = min(max(round(self._hw_y(ego.lateral_m) / w), 0), n - 1)
        vehicles = [self._vehicle(0, ego.x_m, ego.lateral_m, ego.heading_rad, ego.speed_mps, ego.length_m,
                                  ego.width_m, EGO_COLOR, ego_lane)]
        vehicles[0].crashed = bool(scene.collision)
        vehicles[0].speed_index = vehicles[0].speed_to_index(ego.speed_mps)
        k = 1
        leader = scene.leader
        if leader is not None:
            on_main = leader.lateral_m > -0.5 * w
            vehicles.append(self._vehicle(k, leader.x_m, leader.lateral_m, leader.heading_rad, leader.speed_mps,
                                          leader.length_m, leader.width_m, LEADER_COLOR,
                                          n - 1 if on_main else None))
            k += 1
        traffic = scene.traffic
        for j in range(len(traffic["x_m"])):
            vehicles.append(self._vehicle(k + j, float(traffic["x_m"][j]), float(traffic["lateral_m"][j]), 0.0,
                                          float(traffic["speed_mps"][j]), traffic["length_m"], traffic["width_m"],
                                          TRAFFIC_COLOR, n - 1 - int(traffic["lane"][j])))
        self.road.vehicles = vehicles
        return self.road, vehicles[0]
