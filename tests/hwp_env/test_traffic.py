"""The adjacent traffic's lane order, its neighbour search and its re-sorting."""

from __future__ import annotations

import numpy as np

from hwp_env.config import make_config
from hwp_env.traffic import TrafficBatch

FIELDS = ("x", "v", "v0", "accel", "vehicle_id")


def _batch(n: int = 3, seed: int = 0, seconds: float = 20.0) -> TrafficBatch:
    """A batch driven ``seconds`` behind egos at different speeds (so vehicles wrap)."""
    config = make_config({"traffic_density_veh_per_km": 40.0, "lanes_count": 4})
    traffic = TrafficBatch(config, [np.random.default_rng(seed + k) for k in range(n)])
    ego_x, ego_v = np.zeros(n), np.linspace(20.0, 35.0, n)
    traffic.reset(ego_x)
    for _ in range(int(seconds / config.simulation_dt_s)):
        traffic.step(config.simulation_dt_s, ego_x, 0.0, ego_v, 1.8)
        ego_x = ego_x + ego_v * config.simulation_dt_s
    return traffic


def _lane_blocks(traffic: TrafficBatch, name: str) -> np.ndarray:
    return getattr(traffic, name).reshape(-1, traffic.n_lanes, traffic.per_lane)


def test_every_lane_stays_in_x_order_while_vehicles_wrap() -> None:
    traffic = _batch()
    assert traffic._next_id.min() > traffic.count  # vehicles wrapped in every copy
    x = _lane_blocks(traffic, "x")
    assert np.all(np.diff(x, axis=-1) >= 0.0)


def test_a_copy_out_of_order_is_sorted_with_all_its_vehicle_fields() -> None:
    traffic = _batch()
    before = {name: getattr(traffic, name).copy() for name in FIELDS}
    # Two vehicles of lane 2 in copy 1 swap places (as a pass would), and copy 2's lane 1 is reversed.
    p = traffic.per_lane
    traffic.x[1, [p + 3, p + 4]] = traffic.x[1, [p + 4, p + 3]]
    traffic.x[2, :p] = traffic.x[2, :p][::-1].copy()
    traffic._restore_order()
    np.testing.assert_array_equal(np.diff(_lane_blocks(traffic, "x"), axis=-1) >= 0.0, True)
    for name in FIELDS:  # copy 0 is untouched; a vehicle keeps its fields when it moves column
        np.testing.assert_array_equal(getattr(traffic, name)[0], before[name][0])
    for k, lane in ((1, 1), (2, 0)):
        cols = slice(lane * p, (lane + 1) * p)
        ids = traffic.vehicle_id[k, cols]
        old_ids = list(before["vehicle_id"][k, cols])
        for name in ("v", "v0", "accel"):
            old = dict(zip(old_ids, before[name][k, cols]))
            assert [old[i] for i in ids] == list(getattr(traffic, name)[k, cols])
    assert sorted(traffic.vehicle_id[1]) == sorted(before["vehicle_id"][1])


def test_neighbours_are_the_nearest_vehicles_found_by_a_search_over_all() -> None:
    traffic = _batch(n=4, seconds=5.0)
    lo, hi = traffic.x.min(), traffic.x.max()
    rng = np.random.default_rng(1)
    egos = [rng.uniform(lo - 50.0, hi + 50.0, 4) for _ in range(50)]
    egos.append(traffic.x[:, 0].copy())  # exactly at a vehicle: it counts as ahead
    egos.append(np.full(4, lo - 1.0))    # behind every vehicle
    egos.append(np.full(4, hi + 1.0))    # ahead of every vehicle
    for lane in range(1, traffic.n_lanes + 1):
        cols = slice((lane - 1) * traffic.per_lane, lane * traffic.per_lane)
        for ego_x in egos:
            found_ahead, ahead, found_behind, behind = traffic.neighbour_columns(lane, ego_x)
            dx = traffic.x[:, cols] - ego_x[:, None]
            np.testing.assert_array_equal(found_ahead, (dx >= 0.0).any(axis=1))
            np.testing.assert_array_equal(found_behind, (dx < 0.0).any(axis=1))
            nearest_ahead = np.where(dx >= 0.0, dx, np.inf).min(axis=1)
            nearest_behind = np.where(dx < 0.0, dx, -np.inf).max(axis=1)
            flat_x = traffic.x.reshape(-1)
            np.testing.assert_array_equal((flat_x[ahead] - ego_x)[found_ahead], nearest_ahead[found_ahead])
            np.testing.assert_array_equal((flat_x[behind] - ego_x)[found_behind], nearest_behind[found_behind])
            assert np.all(traffic.lane[ahead % traffic.count][found_ahead] == lane)
