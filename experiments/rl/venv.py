"""The vector envs every learned baseline trains on: N copies of :func:`make_agent_env`.

Below :mod:`experiments.rl.train` and the benchmark, above :mod:`experiments.rl.envs` (one
env) and :mod:`experiments.rl.batched` (N copies in one numpy step), so that neither of
those two needs the other.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from experiments.rl.envs import make_agent_env
from hwp_env.errors import ConfigError

__all__ = ["AgentEnvFactory", "make_training_venv", "VEC_ENVS"]

#: How the training copies are stepped (:func:`make_training_venv`).
VEC_ENVS = ("batched", "dummy", "subproc")


class AgentEnvFactory:
    """Picklable constructor of one training env (subprocess vector envs rebuild it)."""

    def __init__(self, scenario: dict[str, Any], **kwargs: Any) -> None:
        self.scenario, self.kwargs = scenario, kwargs

    def __call__(self) -> gym.Env:
        return make_agent_env(self.scenario, **self.kwargs)


def make_training_venv(factory: AgentEnvFactory, n_envs: int, seed: int, vec_env: str = "batched",
                       stagger: bool = False):
    """The SB3 ``VecEnv`` every learned baseline trains on: copy k reset with ``seed + k``.

    ``vec_env``: ``batched`` (all copies in one numpy step, :class:`experiments.rl.batched.BatchedAgentVecEnv`;
    ``stagger`` spreads their first episodes), ``dummy`` (one env object per copy, in this
    process) or ``subproc`` (one process per copy). All three give the same transitions.
    """
    # stable-baselines3 (which experiments.rl.batched builds on) loads only when training
    # starts, so `hwp train --help` and every other command stay quick.
    if vec_env == "batched":
        from experiments.rl.batched import BatchedAgentVecEnv

        return BatchedAgentVecEnv(factory.scenario, n_envs=n_envs, seed=seed, stagger=stagger, **factory.kwargs)
    if vec_env not in VEC_ENVS:
        raise ConfigError(f"vec_env = {vec_env!r} must be one of {VEC_ENVS}")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    return make_vec_env(factory, n_envs=n_envs, seed=seed,
                        vec_env_cls=SubprocVecEnv if n_envs > 1 and vec_env == "subproc" else DummyVecEnv)
