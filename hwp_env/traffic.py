"""Adjacent-lane traffic: IDM vehicles as numpy arrays, in a periodic window around the ego.

Arrays instead of highway-env ``IDMVehicle`` objects, whose per-vehicle lane and
neighbour searches in Python dominate a 50 Hz step. Each lane keeps
``round(density * window)`` vehicles; one that leaves the window reappears at its other
end as a new vehicle, and the frontmost follows the rearmost shifted by the window, so
gaps and density hold exactly. Vehicles never change lanes; the ego is an obstacle to
those behind it in any lane its body overlaps. Details: ``docs/scenario.md``.
"""

from __future__ import annotations

import numpy as np

from hwp_env.dynamics import idm_acceleration_array
from hwp_env.units import KMH
from hwp_env.config import ScenarioConfig

__all__ = ["AdjacentTraffic", "TRAFFIC_IDM"]

#: IDM parameters of the adjacent traffic (desired speed is drawn per vehicle).
TRAFFIC_IDM = {
    "time_headway_s": 1.2,
    "max_accel_mps2": 1.0,
    "comfort_decel_mps2": 2.0,
    "accel_exponent": 4.0,
    "jam_distance_m": 2.0,
    "jam_distance_nonlinear_m": 0.0,
}
TRAFFIC_WIDTH_M = 1.9


class AdjacentTraffic:
    """State and dynamics of the adjacent-lane traffic.

    Lateral positions are relative to the ego-lane centre, + left: lane ``i`` to the left
    of the ego lane has its centre at ``i * lane_width_m``.
    """

    def __init__(self, config: ScenarioConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.length_m = config.vehicle_length_m
        self.width_m = TRAFFIC_WIDTH_M
        window_km = (config.traffic_window_behind_m + config.traffic_window_ahead_m) / 1000.0
        per_lane = int(round(config.traffic_density_veh_per_km * window_km))
        n_lanes = config.lanes_count - 1
        self.per_lane = per_lane
        self.spacing_m = 1000.0 / config.traffic_density_veh_per_km if per_lane else np.inf
        self.lane = np.repeat(np.arange(1, n_lanes + 1), per_lane)
        self.window_m = config.traffic_window_behind_m + config.traffic_window_ahead_m
        # Positions, in lane-then-x sorted order, of each lane's rearmost and frontmost vehicle.
        starts = np.arange(n_lanes) * per_lane
        self._lane_last_sorted = starts + per_lane - 1
        # Sorted position of each vehicle's leader: the next one, wrapping at the lane end.
        self._next_sorted = np.arange(per_lane * n_lanes) + 1
        if per_lane:
            self._next_sorted[self._lane_last_sorted] = starts
        self._lane_members = {lane: np.flatnonzero(self.lane == lane) for lane in range(1, n_lanes + 1)}
        self.y = self.lane * config.lane_width_m
        n = self.lane.size
        self.x = np.zeros(n)
        self.vehicle_id = np.arange(n)
        self._next_id = n
        self.v = np.zeros(n)
        self.v0 = np.zeros(n)
        self.accel = np.zeros(n)

    @property
    def count(self) -> int:
        return int(self.lane.size)

    def _draw_desired_speeds(self, lanes: np.ndarray) -> np.ndarray:
        lo, hi = self.config.traffic_speed_range_kmh
        step = self.config.traffic_lane_speed_step_kmh * (lanes - 1)
        return (self.rng.uniform(lo, hi, size=lanes.size) + step) * KMH

    def reset(self, ego_x_m: float) -> None:
        """Place every lane's vehicles over the window on a jittered grid at their desired speed."""
        if not self.count:
            return
        cfg = self.config
        rear = ego_x_m - cfg.traffic_window_behind_m
        slots = np.tile(np.arange(self.per_lane, dtype=float), cfg.lanes_count - 1)
        jitter = self.rng.uniform(-0.3, 0.3, size=self.count)
        self.x = rear + (slots + 0.5 + jitter) * self.spacing_m
        self.vehicle_id = np.arange(self.count)
        self._next_id = self.count
        self.v0 = self._draw_desired_speeds(self.lane)
        self.v = self.v0.copy()
        self.accel = np.zeros(self.count)

    def step(self, dt: float, ego_x_m: float, ego_y_m: float, ego_speed_mps: float,
             ego_width_m: float) -> None:
        """Advance one simulation frame and replenish the window."""
        if not self.count:
            return
        x, v, length = self.x, self.v, self.length_m
        order = np.lexsort((x, self.lane))
        xs, vs = x[order], v[order]
        # Each lane is periodic with the window length: the frontmost vehicle follows the
        # rearmost one shifted by a window length, so gaps are kept across the wrap.
        ahead = order[self._next_sorted]
        x_ahead = x[ahead]
        x_ahead[self._lane_last_sorted] += self.window_m
        gap = x_ahead - xs - length
        rel = vs - v[ahead]
        # The ego is an obstacle to vehicles behind it in any lane its body overlaps.
        overlap = np.abs(self.y[order] - ego_y_m) < 0.5 * (ego_width_m + self.width_m)
        behind_ego = overlap & (xs < ego_x_m)
        if behind_ego.any():
            ego_gap = ego_x_m - xs - length
            closer = behind_ego & (ego_gap < gap)
            gap = np.where(closer, ego_gap, gap)
            rel = np.where(closer, vs - ego_speed_mps, rel)
        params = TRAFFIC_IDM
        acc_sorted = idm_acceleration_array(
            vs, gap, rel, self.v0[order], params["time_headway_s"], params["max_accel_mps2"],
            params["comfort_decel_mps2"], params["accel_exponent"], params["jam_distance_m"],
            params["jam_distance_nonlinear_m"])
        acc = np.empty(self.count)
        acc[order] = acc_sorted
        self.accel = acc
        self.x = x + v * dt
        self.v = np.maximum(v + acc * dt, 0.0)
        self._replenish(ego_x_m)

    def _replenish(self, ego_x_m: float) -> None:
        """Wrap vehicles that left the window to its other end, as new vehicles."""
        rear = ego_x_m - self.config.traffic_window_behind_m
        behind = self.x < rear
        ahead = self.x >= rear + self.window_m
        wrapped = behind | ahead
        if wrapped.any():
            self.x = self.x + self.window_m * (behind.astype(float) - ahead.astype(float))
            self.v0[wrapped] = self._draw_desired_speeds(self.lane[wrapped])
            n_new = int(wrapped.sum())
            self.vehicle_id[wrapped] = np.arange(self._next_id, self._next_id + n_new)
            self._next_id += n_new

    def neighbours(self, lane_index: int, ego_x_m: float) -> tuple[int, int]:
        """Indices of the nearest vehicle ahead of and behind ``ego_x_m`` in a lane (-1: none)."""
        members = self._lane_members.get(lane_index)
        if members is None or not members.size:
            return -1, -1
        dx = self.x[members] - ego_x_m
        in_front = dx >= 0.0
        i_ahead = int(members[np.argmin(np.where(in_front, dx, np.inf))]) if in_front.any() else -1
        i_behind = int(members[np.argmax(np.where(in_front, -np.inf, dx))]) if not in_front.all() else -1
        return i_ahead, i_behind
