"""Adjacent-lane traffic: random IDM vehicles that never leave their lane.

The traffic of every lane left of the ego lane is simulated as numpy arrays (one row per
vehicle), not as highway-env ``IDMVehicle`` objects: highway-env searches the closest
lane and the neighbours of every vehicle in Python every frame, which dominates a 50 Hz
step. Each lane keeps a fixed number of vehicles, ``round(density * window length)``,
inside a window around the ego; a vehicle that falls behind the window is moved ahead of
the frontmost vehicle of its lane and one that escapes ahead is moved behind the
rearmost, with a fresh random desired speed, so the density holds over the whole episode.

Longitudinal behaviour is the IDM (:func:`controllers.idm.idm_acceleration_array`, the
same model the pilot uses) with per-vehicle desired speeds; the leader of a vehicle is
the next vehicle of its lane, or the ego when the ego's body overlaps that lane. Vehicles
do not change lanes, so they never enter the ego lane.
"""

from __future__ import annotations

import numpy as np

from controllers.idm import idm_acceleration_array
from hwp_env.config import KMH, ScenarioConfig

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
        self.y = self.lane * config.lane_width_m
        n = self.lane.size
        self.x = np.zeros(n)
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
        self.v0 = self._draw_desired_speeds(self.lane)
        self.v = self.v0.copy()
        self.accel = np.zeros(self.count)

    def step(self, dt: float, ego_x_m: float, ego_y_m: float, ego_speed_mps: float,
             ego_width_m: float) -> None:
        """Advance one simulation frame and replenish the window."""
        if not self.count:
            return
        x, v, lane, length = self.x, self.v, self.lane, self.length_m
        order = np.lexsort((x, lane))
        xs, vs = x[order], v[order]
        same_lane_ahead = lane[order][1:] == lane[order][:-1]
        gap = np.full(self.count, np.inf)
        rel = np.zeros(self.count)
        gap[:-1] = np.where(same_lane_ahead, xs[1:] - xs[:-1] - length, np.inf)
        rel[:-1] = np.where(same_lane_ahead, vs[:-1] - vs[1:], 0.0)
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
        cfg = self.config
        behind = self.x < ego_x_m - cfg.traffic_window_behind_m
        ahead = self.x > ego_x_m + cfg.traffic_window_ahead_m
        if not (behind.any() or ahead.any()):
            return
        for i in np.flatnonzero(behind | ahead):
            in_lane = self.lane == self.lane[i]
            in_lane[i] = False
            others = self.x[in_lane]
            spacing = self.spacing_m * self.rng.uniform(0.7, 1.3)
            if behind[i]:
                self.x[i] = (others.max() if others.size else ego_x_m) + spacing
            else:
                self.x[i] = (others.min() if others.size else ego_x_m) - spacing
            self.v0[i] = self._draw_desired_speeds(self.lane[i:i + 1])[0]
            self.v[i] = self.v0[i]

    def neighbours(self, lane_index: int, ego_x_m: float) -> tuple[int, int]:
        """Indices of the nearest vehicle ahead of and behind ``ego_x_m`` in a lane (-1: none)."""
        in_lane = self.lane == lane_index
        if not in_lane.any():
            return -1, -1
        dx = np.where(in_lane, self.x - ego_x_m, np.nan)
        ahead = np.where(dx >= 0.0, dx, np.inf)
        behind = np.where(dx < 0.0, -dx, np.inf)
        i_ahead = int(np.argmin(ahead)) if np.isfinite(ahead).any() else -1
        i_behind = int(np.argmin(behind)) if np.isfinite(behind).any() else -1
        return i_ahead, i_behind
