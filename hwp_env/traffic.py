"""Adjacent-lane traffic: IDM vehicles as numpy arrays, in a periodic window around the ego.

Arrays instead of highway-env ``IDMVehicle`` objects, whose per-vehicle lane and
neighbour searches in Python dominate a 50 Hz step. Each lane keeps
``round(density * window)`` vehicles; one that leaves the window reappears at its other
end as a new vehicle, and the frontmost follows the rearmost shifted by the window, so
gaps and density hold exactly. Vehicles never change lanes; the ego is an obstacle to
those behind it in any lane its body overlaps. :class:`TrafficBatch` holds the traffic of
many scenario copies (rows), each drawing from its own generator; the single env's traffic
is a batch of one (:class:`AdjacentTraffic` is its read-only view). Details: ``docs/scenario.md``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hwp_env.config import ScenarioConfig
from hwp_env.dynamics import idm_acceleration_array
from hwp_env.units import KMH

__all__ = ["AdjacentTraffic", "TrafficBatch", "TRAFFIC_IDM"]

#: ``a.any()`` without the Python wrapper of the method (this is the hot path).
_any, _all = np.logical_or.reduce, np.logical_and.reduce


def _column(value):
    """Per-copy ego values as a column against ``(n_copies, count)``; a float (one env) as is."""
    return value[:, None] if isinstance(value, np.ndarray) else value

#: :meth:`TrafficBatch.lanes_overlapping` runs the exact test from this far right of a lane's
#: reach [m] (a pre-check that can only err towards running it).
_OVERLAP_MARGIN_M = 1e-6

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


class TrafficBatch:
    """State and dynamics of the adjacent traffic of ``len(rngs)`` scenario copies.

    Per-vehicle arrays have shape ``(n_copies, count)``; ``lane`` and ``y`` (``count``,)
    are shared. Columns are grouped by lane (lane 1 first), ``per_lane`` each, and kept in
    x order within a lane: a column is a place in the lane's order, ``vehicle_id`` names the
    vehicle in it (a wrap moves a vehicle to the other end of its lane). Lateral
    positions are relative to the ego-lane centre, + left: lane ``i`` to the left of the
    ego lane has its centre at ``i * lane_width_m``. Copy ``k`` draws from ``rngs[k]``
    exactly what a single env seeded like it draws.
    """

    def __init__(self, config: ScenarioConfig, rngs: Sequence[np.random.Generator]) -> None:
        self.config = config
        # The caller's list itself (not a copy): the batched simulator reseeds copies in it.
        self.rngs = rngs if isinstance(rngs, list) else list(rngs)
        n_copies = len(self.rngs)
        self.length_m = config.vehicle_length_m
        self.width_m = TRAFFIC_WIDTH_M
        window_km = (config.traffic_window_behind_m + config.traffic_window_ahead_m) / 1000.0
        per_lane = int(round(config.traffic_density_veh_per_km * window_km))
        n_lanes = config.lanes_count - 1
        self.per_lane, self.n_lanes = per_lane, n_lanes
        self.spacing_m = 1000.0 / config.traffic_density_veh_per_km if per_lane else np.inf
        self.lane = np.repeat(np.arange(1, n_lanes + 1), per_lane)
        self.window_m = config.traffic_window_behind_m + config.traffic_window_ahead_m
        #: Vehicles per copy.
        self.count = count = int(self.lane.size)
        # Columns are grouped by lane and kept in x order within each lane: each lane's
        # frontmost column, and each column's leader (the next one, wrapping at the lane end).
        starts = np.arange(n_lanes) * per_lane
        self._lane_first = np.repeat(starts, per_lane)
        self._lane_last_sorted = starts + per_lane - 1
        self._next_sorted = np.arange(count) + 1
        if per_lane:
            self._next_sorted[self._lane_last_sorted] = starts
        # The frontmost vehicle's leader sits one window ahead (adding 0.0 elsewhere is exact).
        self._wrap_shift = np.zeros(count)
        if per_lane:
            self._wrap_shift[self._lane_last_sorted] = self.window_m
        self._row_base = (np.arange(n_copies) * count)[:, None]
        # Flat index of each lane's first column in each copy.
        self._flat_lane_start = [self._row_base[:, 0] + lane * per_lane for lane in range(n_lanes)]
        self._flat_lane_last = [start + (per_lane - 1) for start in self._flat_lane_start]
        self.y = self.lane * config.lane_width_m
        self.lane_y = np.arange(1, n_lanes + 1) * config.lane_width_m
        shape = (n_copies, count)
        self.x = np.zeros(shape)
        self.v = np.zeros(shape)
        self.v0 = np.zeros(shape)
        self.accel = np.zeros(shape)
        self.vehicle_id = np.tile(np.arange(count), (n_copies, 1))
        self._next_id = np.full(n_copies, count)


    def _draw_desired_speeds(self, row: int, lanes: np.ndarray) -> np.ndarray:
        lo, hi = self.config.traffic_speed_range_kmh
        step = self.config.traffic_lane_speed_step_kmh * (lanes - 1)
        return (self.rngs[row].uniform(lo, hi, size=lanes.size) + step) * KMH

    def reset(self, ego_x_m: np.ndarray, rows: Sequence[int] | None = None) -> None:
        """Place the vehicles of ``rows`` (default all) on a jittered grid at their desired speed."""
        if not self.count:
            return
        cfg = self.config
        slots = np.tile(np.arange(self.per_lane, dtype=float), self.n_lanes)
        for k in range(len(self.rngs)) if rows is None else rows:
            rear = ego_x_m[k] - cfg.traffic_window_behind_m
            jitter = self.rngs[k].uniform(-0.3, 0.3, size=self.count)
            self.x[k] = rear + (slots + 0.5 + jitter) * self.spacing_m
            self.vehicle_id[k] = np.arange(self.count)
            self._next_id[k] = self.count
            self.v0[k] = self._draw_desired_speeds(k, self.lane)
            self.v[k] = self.v0[k]
            self.accel[k] = 0.0

    def step(self, dt: float, ego_x_m: np.ndarray | float, ego_y_m: np.ndarray | float,
             ego_speed_mps: np.ndarray | float, ego_width_m: float, active: np.ndarray | None = None) -> None:
        """Advance one frame and replenish the window (only ``active`` rows, if given).

        The ego values are ``(n_copies,)`` arrays, or floats for a batch of one.
        """
        if not self.count:
            return
        x, v, length = self.x, self.v, self.length_m
        # Each lane's columns are kept in x order (:meth:`_restore_order`), so a vehicle's
        # leader is the next column; the frontmost follows the rearmost one shifted by a window
        # length (each lane is periodic), so gaps are kept across the wrap.
        gap = self._leader_x(x) - x - length
        rel = v - v.take(self._next_sorted, axis=1)
        # The ego is an obstacle to vehicles behind it in any lane its body overlaps (most
        # frames no lane overlaps the ego at all).
        lane_overlap = self.lanes_overlapping(ego_y_m, ego_width_m)
        if lane_overlap is not None:
            ego_x = _column(ego_x_m)
            ego_gap = ego_x - x - length
            closer = np.repeat(lane_overlap, self.per_lane, axis=-1) & (x < ego_x) & (ego_gap < gap)
            gap = np.where(closer, ego_gap, gap)
            rel = np.where(closer, v - _column(ego_speed_mps), rel)
        params = TRAFFIC_IDM
        acc = idm_acceleration_array(
            v, gap, rel, self.v0, params["time_headway_s"], params["max_accel_mps2"],
            params["comfort_decel_mps2"], params["accel_exponent"], params["jam_distance_m"],
            params["jam_distance_nonlinear_m"])
        new_x, new_v = x + v * dt, np.maximum(v + acc * dt, 0.0)
        if active is not None:
            keep = ~active[:, None]
            new_x, new_v, acc = np.where(keep, x, new_x), np.where(keep, v, new_v), np.where(keep, self.accel, acc)
        self.x, self.v, self.accel = new_x, new_v, acc
        self._replenish(ego_x_m, active)
        self._restore_order()

    def _leader_x(self, x: np.ndarray) -> np.ndarray:
        """Each column's leader's x: the next column, the frontmost's one window ahead of the rearmost."""
        x_ahead = x.take(self._next_sorted, axis=1)
        x_ahead += self._wrap_shift
        return x_ahead

    def _restore_order(self) -> None:
        """Stable-sort by x the lanes of the copies whose vehicles left x order.

        A wrap moves a vehicle to the other end of its lane; a pass, which the IDM never
        lets happen short of an overlap of more than a vehicle length, would too. Most frames
        no copy needs it, so the step uses the order without sorting (the former per-frame
        ``argsort`` and its gathers cost more in a batch than this test).
        """
        x = self.x
        out_of_order = self._leader_x(x) < x
        if not _any(out_of_order, axis=None):
            return
        rows = np.flatnonzero(_any(out_of_order, axis=1))
        order = np.argsort(x[rows].reshape(rows.size, self.n_lanes, self.per_lane), axis=-1, kind="stable")
        order = order.reshape(rows.size, self.count) + self._lane_first
        for name in ("x", "v", "v0", "accel", "vehicle_id"):
            values = getattr(self, name)
            values[rows] = np.take_along_axis(values[rows], order, axis=1)

    def _replenish(self, ego_x_m: np.ndarray, active: np.ndarray | None) -> None:
        """Wrap vehicles that left the window to its other end, as new vehicles."""
        rear = ego_x_m - self.config.traffic_window_behind_m
        behind = self.x < _column(rear)
        ahead = self.x >= _column(rear + self.window_m)
        if active is not None:
            behind &= active[:, None]
            ahead &= active[:, None]
        wrapped = behind | ahead
        if _any(wrapped, axis=None):
            self.x = self.x + self.window_m * (behind.astype(float) - ahead.astype(float))
            for k in np.flatnonzero(wrapped.any(axis=1)):
                cols = np.flatnonzero(wrapped[k])
                self.v0[k, cols] = self._draw_desired_speeds(k, self.lane[cols])
                n_new = cols.size
                self.vehicle_id[k, cols] = np.arange(self._next_id[k], self._next_id[k] + n_new)
                self._next_id[k] += n_new

    def lanes_overlapping(self, ego_y_m: np.ndarray | float, ego_width_m: float) -> np.ndarray | None:
        """Mask of the traffic lanes the egos overlap, ``(n_copies, n_lanes)`` (``(n_lanes,)`` for a
        float ``ego_y_m``); None if no ego overlaps any.

        The lanes lie left of the ego lane, so no ego reaching left of the first lane's
        right edge (with a margin for rounding) overlaps any: most frames skip the test.
        """
        half = 0.5 * (ego_width_m + self.width_m)
        top = ego_y_m if not isinstance(ego_y_m, np.ndarray) else np.maximum.reduce(ego_y_m)
        if not top > self.lane_y[0] - half - _OVERLAP_MARGIN_M:
            return None
        overlap = np.abs(self.lane_y - _column(ego_y_m)) < half
        return overlap if _any(overlap, axis=None) else None

    def hits_ego(self, ego_x_m: np.ndarray | float, ego_y_m: np.ndarray | float,
                 ego_width_m: float) -> np.ndarray | None:
        """Per copy, whether a vehicle's body overlaps the ego's, ``(n_copies,)``; None if no ego
        reaches a traffic lane. The lateral overlap depends on the lane only: lanes first."""
        lanes = self.lanes_overlapping(ego_y_m, ego_width_m)
        if lanes is None or not self.count:
            return None
        near = (np.abs(self.x - _column(ego_x_m)) < 0.5 * (self.config.vehicle_length_m + self.length_m)) & \
            np.repeat(lanes, self.per_lane, axis=-1)
        return np.logical_or.reduce(near, axis=1)

    def neighbour_columns(self, lane_index: int, ego_x_m: np.ndarray):
        """Per copy, the nearest vehicle ahead of and behind ``ego_x_m`` in a lane.

        Returns:
            ``(found_ahead, flat_ahead, found_behind, flat_behind)``: masks and indices
            into the flattened ``(n_copies, count)`` arrays (meaningless where not found).
        """
        n_copies = self.x.shape[0]
        if not (1 <= lane_index <= self.n_lanes) or not self.per_lane:
            none, zero = np.zeros(n_copies, dtype=bool), np.zeros(n_copies, dtype=np.int64)
            return none, zero, none, zero
        per_lane = self.per_lane
        start = (lane_index - 1) * per_lane
        # A lane's columns are in x order: the vehicles behind come first, and their number is
        # the place of the nearest one ahead (x < ego exactly where x - ego < 0).
        n_behind = np.add.reduce(self.x[:, start:start + per_lane] < _column(ego_x_m), axis=1)
        base = self._flat_lane_start[lane_index - 1]
        ahead = base + n_behind
        return n_behind < per_lane, np.minimum(ahead, self._flat_lane_last[lane_index - 1]), n_behind > 0, ahead - 1

    def neighbours(self, lane_index: int, ego_x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per copy, the column of the nearest vehicle ahead of and behind ``ego_x_m`` in a lane (-1: none)."""
        found_ahead, ahead, found_behind, behind = self.neighbour_columns(lane_index, ego_x_m)
        columns = self._row_base[:, 0]
        return np.where(found_ahead, ahead - columns, -1), np.where(found_behind, behind - columns, -1)


class AdjacentTraffic:
    """The adjacent traffic of one env, read-only: row 0 of a :class:`TrafficBatch` of one, as 1-D arrays.

    The world (:mod:`hwp_env.world`) steps the batch; loggers and exporters read this view
    (``env.unwrapped._traffic``), which follows the batch as it steps.
    """

    def __init__(self, batch: TrafficBatch) -> None:
        self.batch = batch
        self.config, self.length_m, self.width_m = batch.config, batch.length_m, batch.width_m
        self.lane, self.y, self.per_lane, self.count = batch.lane, batch.y, batch.per_lane, batch.count
        self.window_m, self.spacing_m = batch.window_m, batch.spacing_m

    x = property(lambda self: self.batch.x[0])
    v = property(lambda self: self.batch.v[0])
    v0 = property(lambda self: self.batch.v0[0])
    accel = property(lambda self: self.batch.accel[0])
    vehicle_id = property(lambda self: self.batch.vehicle_id[0])

    def neighbours(self, lane_index: int, ego_x_m: float) -> tuple[int, int]:
        """Indices of the nearest vehicle ahead of and behind ``ego_x_m`` in a lane (-1: none)."""
        found_ahead, ahead, found_behind, behind = self.batch.neighbour_columns(lane_index, ego_x_m)
        return int(ahead[0]) if found_ahead[0] else -1, int(behind[0]) if found_behind[0] else -1
