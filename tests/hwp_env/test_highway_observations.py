"""highway-env's observation types through the env config: documented shapes, contents, errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hwp_env
from hwp_env.errors import ConfigError


def _env(observation, **config):
    return gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=dict(config, observation=observation))


@pytest.mark.parametrize("observation, shape", [
    # highway-env's documented shapes: Kinematics (vehicles_count, features), default 5 x 5
    ({"type": "Kinematics"}, (5, 5)),
    ({"type": "Kinematics", "vehicles_count": 7, "features": ["presence", "x", "y", "vx", "vy", "cos_h", "sin_h"]},
     (7, 7)),
    # OccupancyGrid (features, cells along x, cells along y): default 4 features, 55 m / 5 m
    ({"type": "OccupancyGrid"}, (4, 11, 11)),
    ({"type": "OccupancyGrid", "features": ["presence", "vx"], "grid_size": [[-20, 20], [-10, 10]],
      "grid_step": [5, 5]}, (2, 8, 4)),
    # TimeToCollision (3 speeds, 3 lanes, horizon * policy_frequency)
    ({"type": "TimeToCollision", "horizon": 2}, (3, 3, 100)),
])
def test_each_type_returns_highway_envs_documented_shape(observation, shape):
    env = _env(observation)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == shape and obs.shape == shape and obs.dtype == np.float32
    obs, *_ = env.step(np.zeros(2, np.float32))
    assert obs.shape == shape and env.observation_space.contains(obs)


def test_the_time_to_collision_horizon_follows_the_policy_rate():
    env = _env({"type": "TimeToCollision", "horizon": 2}, policy_frequency_hz=10)
    assert env.reset(seed=0)[0].shape == (3, 3, 20)


def test_kinematics_sees_the_leader_on_its_ramp_where_the_script_puts_it():
    # The leader appears 2 s (at its 90 km/h) ahead of the ego's front bumper, one lane to
    # the right (+y in highway-env's frame), at the ego's speed.
    env = _env({"type": "Kinematics", "normalize": False, "absolute": False, "see_behind": True,
                "vehicles_count": 25})
    obs, _ = env.reset(seed=0)
    cfg = env.unwrapped.scenario_config
    ego_speed = cfg.ego_initial_speed_kmh / 3.6
    np.testing.assert_allclose(obs[0, :5], [1.0, 0.0, (cfg.lanes_count - 1) * cfg.lane_width_m, ego_speed, 0.0])
    leader = obs[(obs[:, 0] == 1.0) & np.isclose(obs[:, 2], cfg.lane_width_m)]
    assert leader.shape[0] == 1
    np.testing.assert_allclose(leader[0, [1, 3, 4]], [cfg.vehicle_length_m + ego_speed * 2.0, 0.0, 0.0], atol=1e-5)
    # ... and so is every adjacent vehicle within highway-env's perception distance.
    traffic = env.unwrapped.traffic_snapshot()
    in_range = np.hypot(traffic["x_m"], traffic["lateral_m"]) < env.unwrapped.PERCEPTION_DISTANCE
    assert (obs[1:, 0] == 1.0).sum() == 1 + in_range.sum()


def test_the_lean_env_builds_no_road_objects_and_the_observation_does():
    lean = gym.make(hwp_env.FOLLOWING_DRIVING_ID)
    lean.reset(seed=0)
    lean.step(np.zeros(2, np.float32))
    assert lean.unwrapped.road is None
    env = _env({"type": "OccupancyGrid"})
    env.reset(seed=0)
    assert env.unwrapped.road is not None and len(env.unwrapped.road.vehicles) == 2 + env.unwrapped._traffic.count


def test_the_simulation_is_the_same_whatever_the_observation():
    infos = []
    for observation in (None, {"type": "Kinematics"}):
        env = _env(observation)
        env.reset(seed=4)
        for _ in range(100):
            *_, info = env.step(np.array([0.2, 0.1], np.float32))
        infos.append(info)
    assert infos[0] == infos[1]


@pytest.mark.parametrize("observation, message", [
    ({"type": "Kinematic"}, "must be None or a dict with 'type' one of"),
    ({"type": "Kinematics", "vehicle_count": 5}, "vehicle_count.*vehicles_count"),
    ({"type": "OccupancyGrid", "grid_size": {1, 2}}, "must hold only JSON values"),
])
def test_bad_observation_configs_fail_with_one_line(observation, message):
    with pytest.raises(ConfigError, match=message):
        _env(observation)


def test_the_observation_cannot_change_at_reset_nor_go_batched():
    env = _env({"type": "Kinematics"})
    with pytest.raises(ConfigError, match="cannot change at reset"):
        env.reset(options={"config": {"observation": None}})
    with pytest.raises(ConfigError, match="hwp observation vector only"):
        hwp_env.make_batched(2, config={"observation": {"type": "Kinematics"}})
