"""The env's generic driving reward, for one env (Python floats) or a batch (numpy arrays).

``0.1 * min(v / speed_limit, 1) - 0.05 * min((y / (lane_width / 2))^2, 4) - 0.05 *
boundary_crossed``, and ``-10`` on a crash (the env docstring, Rewards). One formula on an
``ops`` namespace (:mod:`hwp_env.dynamics`), evaluated by the world (:mod:`hwp_env.world`)
for the single env and the batched simulator alike.
"""

from __future__ import annotations

from hwp_env.config import ScenarioConfig
from hwp_env.units import KMH

__all__ = ["CRASH_REWARD", "driving_reward"]

#: The reward of a step that ends in a collision or off the road.
CRASH_REWARD = -10.0


def driving_reward(ops, config: ScenarioConfig, speed_mps, lateral_m, boundary_crossed, crashed):
    """The reward of one step: a Python float (``ops = SCALAR_OPS``) or a float64 array (``ARRAY_OPS``)."""
    progress = ops.minimum(speed_mps / (config.speed_limit_kmh * KMH), 1.0)
    centring = lateral_m / (0.5 * config.lane_width_m)
    # 0.05 * a bool is 0.05 * 1.0 or 0.0 exactly, for a Python bool and a bool array alike.
    terms = 0.1 * progress - 0.05 * ops.minimum(centring * centring, 4.0) - 0.05 * boundary_crossed
    return ops.where(crashed, CRASH_REWARD, terms)
