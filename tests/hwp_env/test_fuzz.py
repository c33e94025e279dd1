"""Environment fuzzing: random actions over random valid configurations stay finite and never raise.

100,000 steps in total over seeded random configurations of both scenarios (short
FreeDriving and one- or two-stage FollowingDriving episodes, both action modes, all lane
counts, lane widths and traffic densities of the valid ranges); every observation, reward
and numeric ``info`` value must be finite, the observation inside its space, and the
flags Python bools.
"""

from __future__ import annotations

import math
import re
import numbers

import gymnasium as gym
import numpy as np
import pytest

import hwp_env
from hwp_env.config import make_config

TOTAL_STEPS = 100_000
STEPS_PER_CONFIG = 2_000


def _random_config(rng: np.random.Generator, following: bool) -> dict:
    lane_width_m = float(rng.uniform(3.0, 4.5))
    leader_width_m = float(rng.uniform(1.5, 2.2))
    max_offset_m = lane_width_m / 2.0 - leader_width_m / 2.0
    policy_hz = int(rng.choice([50, 25, 10, 5]))
    low = float(rng.uniform(30.0, 130.0))
    config = {
        "lanes_count": int(rng.integers(2, 5)),
        "lane_width_m": lane_width_m,
        "traffic_density_veh_per_km": float(rng.choice([0.0, rng.uniform(0.0, 60.0), 60.0])),
        "traffic_speed_range_kmh": [low, float(rng.uniform(low, 140.0))],
        "ego_width_m": float(rng.uniform(1.6, 2.4)),
        "leader_width_m": leader_width_m,
        "ego_initial_speed_kmh": float(rng.uniform(0.0, 140.0)),
        "policy_frequency_hz": policy_hz,
        "action_mode": str(rng.choice(["control", "reference"])),
        "accel_range_mps2": float(rng.uniform(0.5, 10.0)),
        "steering_range_rad": float(rng.uniform(0.005, 0.5)),
        "reference_range_m": float(rng.uniform(0.1, lane_width_m)),
    }
    if following:
        config.update(
            stage_speeds_kmh=[float(v) for v in rng.uniform(30.0, 140.0, size=int(rng.integers(1, 3)))],
            offset_magnitudes_m=[float(v) for v in rng.uniform(0.01, max_offset_m, size=int(rng.integers(1, 3)))],
            first_offset_direction=str(rng.choice(["left", "right"])),
            settle_s=float(rng.uniform(0.0, 5.0)), offset_hold_s=float(rng.uniform(0.0, 2.0)),
            offset_pause_s=float(rng.uniform(2.0, 4.0)), leaderless_s=float(rng.uniform(0.0, 3.0)),
            ramp_run_s=float(rng.uniform(0.0, 3.0)), lane_change_s=float(rng.uniform(1.0, 4.0)))
    else:  # FreeDriving has no leader, but its config is validated the same way
        config["duration_s"] = float(rng.uniform(1.0, 20.0))
        config["offset_magnitudes_m"] = [float(rng.uniform(0.01, max_offset_m))]
    make_config(config)  # the generator must only produce valid configurations
    return config


def _non_finite(info: dict, prefix: str = "") -> list[str]:
    bad = []
    for key, value in info.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            bad += _non_finite(value, f"{name}.")
        elif isinstance(value, (np.ndarray, list, tuple)):
            array = np.asarray(value)
            if array.dtype.kind in "fiu" and not np.isfinite(array).all():
                bad.append(name)
        elif isinstance(value, numbers.Number) and not isinstance(value, bool) and not math.isfinite(value):
            bad.append(name)
    return bad


def test_random_actions_over_random_configs_stay_finite():
    rng = np.random.default_rng(20240610)
    steps = episodes = configs = 0
    while steps < TOTAL_STEPS:
        following = bool(rng.integers(2))
        config = _random_config(rng, following)
        env_id = hwp_env.FOLLOWING_DRIVING_ID if following else "hwp/FreeDriving-v0"
        env = gym.make(env_id, config=config)
        env.action_space.seed(int(rng.integers(2**31)))
        obs, info = env.reset(seed=int(rng.integers(2**31)))
        configs += 1
        episodes += 1
        for _ in range(min(STEPS_PER_CONFIG, TOTAL_STEPS - steps)):
            assert np.isfinite(obs).all() and env.observation_space.contains(obs), (config, obs)
            assert not _non_finite(info), (config, _non_finite(info))
            # Mostly uniform actions, sometimes saturated ones (the corners of the box).
            action = env.action_space.sample() if rng.random() < 0.8 else \
                rng.choice([-1.0, 1.0], size=env.action_space.shape).astype(np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            steps += 1
            assert isinstance(reward, float) and math.isfinite(reward), (config, reward)
            assert type(terminated) is bool and type(truncated) is bool
            if terminated or truncated:
                obs, info = env.reset()
                episodes += 1
        assert np.isfinite(obs).all() and not _non_finite(info)
        env.close()
    assert steps == TOTAL_STEPS and configs >= 40 and episodes > configs


def _twin_steps(env_id: str, config: dict, seed: int, raw: np.ndarray, clipped: np.ndarray, n: int):
    """Step two identical envs, one with ``raw`` actions and one with ``clipped`` ones."""
    out = []
    for action in (raw, clipped):
        env = gym.make(env_id, config=config).unwrapped
        env.reset(seed=seed)
        out.append([env.step(action) for _ in range(n)])
        env.close()
    return out


def test_hostile_actions_get_the_documented_response():
    """Out of the box: clipped to [-1, 1] (the same episode as the clipped action); NaN or
    inf: ValueError naming the action; a wrong shape: ValueError naming the shape."""
    rng = np.random.default_rng(7)
    for trial in range(30):
        following = bool(trial % 2)
        config = _random_config(rng, following)
        env_id = hwp_env.FOLLOWING_DRIVING_ID if following else "hwp/FreeDriving-v0"
        raw = rng.uniform(-50.0, 50.0, size=2).astype(np.float32)
        raw[rng.integers(2)] = rng.choice([-1e30, 1e30])  # one component far out of the box
        clipped = np.clip(raw, -1.0, 1.0)
        (a, b) = _twin_steps(env_id, config, int(rng.integers(2**31)), raw, clipped, 10)
        for (obs_a, r_a, term_a, trunc_a, info_a), (obs_b, r_b, term_b, trunc_b, info_b) in zip(a, b):
            assert obs_a.tobytes() == obs_b.tobytes() and r_a == r_b and term_a == term_b
            assert info_a["ego_accel_mps2"] == info_b["ego_accel_mps2"]
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID).unwrapped
    env.reset(seed=0)
    for bad in ([np.nan, 0.0], [0.0, np.inf], [-np.inf, np.nan]):
        with pytest.raises(ValueError, match=r"action must be finite, got \["):
            env.step(np.asarray(bad, dtype=np.float32))
    for shape in ((3,), (1,), (2, 1, 2), ()):
        with pytest.raises(ValueError, match=r"action must have shape \(2,\), got " + re.escape(str(shape))):
            env.step(np.zeros(shape, dtype=np.float32))
    obs, *_ = env.step(np.zeros(2, dtype=np.float32))  # the env is still usable afterwards
    assert np.isfinite(obs).all()
