"""The env's generic driving reward, for one env (Python floats) or a batch (numpy arrays).

``0.1 * min(v / speed_limit, 1) - 0.05 * min((y / (lane_width / 2))^2, 4) - 0.05 *
boundary_crossed``, and ``-10`` on a crash (the env docstring, Rewards). One formula for
:class:`hwp_env.envs.HighwayScenarioEnv` and :mod:`hwp_env.batched`.
"""

from __future__ import annotations

import numpy as np

from hwp_env.config import ScenarioConfig
from hwp_env.units import KMH

__all__ = ["CRASH_REWARD", "driving_reward", "driving_reward_array"]

#: The reward of a step that ends in a collision or off the road.
CRASH_REWARD = -10.0


def _terms(minimum, config: ScenarioConfig, speed_mps, lateral_m, boundary_crossed):
    progress = minimum(speed_mps / (config.speed_limit_kmh * KMH), 1.0)
    centring = lateral_m / (0.5 * config.lane_width_m)
    return 0.1 * progress - 0.05 * minimum(centring * centring, 4.0) - 0.05 * boundary_crossed


def driving_reward(config: ScenarioConfig, speed_mps: float, lateral_m: float, boundary_crossed: bool,
                   crashed: bool) -> float:
    """The reward of one step of one env (a Python float)."""
    if crashed:
        return CRASH_REWARD
    return float(_terms(min, config, speed_mps, lateral_m, float(boundary_crossed)))


def driving_reward_array(config: ScenarioConfig, speed_mps: np.ndarray, lateral_m: np.ndarray,
                         boundary_crossed: np.ndarray, crashed: np.ndarray) -> np.ndarray:
    """:func:`driving_reward` of a batch of envs (float64 arrays, bit for bit the same)."""
    terms = _terms(np.minimum, config, speed_mps, lateral_m, boundary_crossed.astype(float))
    return np.where(crashed, CRASH_REWARD, terms)
