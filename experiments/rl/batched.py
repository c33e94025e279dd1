"""The learned baselines' training env on the batched simulator: N copies, one numpy step.

:class:`BatchedAgentVecEnv` is what :func:`experiments.rl.envs.make_agent_env` builds, for
``n_envs`` copies at once and behind SB3's ``VecEnv``: the 50 Hz batched scenario
(:func:`hwp_env.make_batched`), the reward of :class:`experiments.rl.rewards.RewardTerms` on
every frame, the action held for ``frames`` frames, the agent's input
(:class:`experiments.rl.envs.AgentFeatures` of ``n_envs`` copies, blind or informed) and, for
residual policies, C1 under the residual. Copy ``k`` equals ``make_agent_env(...)`` reset
with ``seed + k`` and given the same actions (``tests/experiments/rl/test_batched_training.py``).
``stagger`` cuts copy k's first episode after (k + 1) / N of its decisions, so the copies
spread over the scenario's phases instead of all merging, following and exiting together.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

import hwp_env
from controllers.profiles import DriverProfile
from experiments.rl.envs import SIMULATION_HZ, frames_per_decision, make_features, residual_base
from experiments.rl.rewards import RewardTerms
from hwp_env.config import ScenarioConfig, make_config
from hwp_env.errors import ConfigError
from hwp_env.observation import OBSERVATION_FIELDS

__all__ = ["BatchedAgentVecEnv"]


class BatchedAgentVecEnv(VecEnv):
    """``n_envs`` training copies of :func:`~experiments.rl.envs.make_agent_env` as one SB3 ``VecEnv``.

    Args mirror :func:`~experiments.rl.envs.make_agent_env`, plus ``n_envs``, ``seed`` (copy
    ``k`` is reset with ``seed + k``) and ``stagger`` (module docstring).
    """

    def __init__(self, config: ScenarioConfig | dict[str, Any] | None, *, n_envs: int, seed: int | None,
                 reward: str, profile: DriverProfile | None, decision_hz: int, history_len: int,
                 inputs: str = "blind", residual_bound: tuple[float, float] | None = None,
                 stagger: bool = False) -> None:
        config = make_config(config)
        if config.policy_frequency_hz != SIMULATION_HZ or config.simulation_frequency_hz != SIMULATION_HZ:
            raise ConfigError(
                f"RL agents train on the {SIMULATION_HZ} Hz scenario every policy is compared on; "
                f"set decision_hz instead of policy_frequency_hz = {config.policy_frequency_hz}")
        self.inner = hwp_env.make_batched(n_envs, config=config, seed=seed)
        self.core, self.scenario_config = self.inner.core, config
        n = self.inner.num_envs
        self.frames = frames_per_decision(config, decision_hz)
        self.features = make_features(inputs, history_len, profile, config, n=n)
        self.reward = RewardTerms(n, reward, profile, config)
        self.base = residual_base(profile, config) if residual_bound is not None else None
        self.bound = None if residual_bound is None else np.asarray(residual_bound, dtype=np.float32).reshape(2)
        self.stagger = bool(stagger)
        self.decisions_per_episode = -(-self.core.max_steps // self.frames)
        super().__init__(n, self.features.space, self.inner.single_action_space)
        self._actions: np.ndarray | None = None
        self._raw = np.zeros((n, len(OBSERVATION_FIELDS)), dtype=np.float32)
        self._base_start = np.ones(n, dtype=bool)
        self._decisions = np.zeros(n, dtype=np.int64)
        self._limit = np.zeros(n, dtype=np.int64)

    # -- VecEnv ------------------------------------------------------------------------
    def seed(self, seed: int | None = None):
        return self.inner.seed(seed)

    def reset(self) -> np.ndarray:
        self.inner.reset()
        rows = np.arange(self.num_envs)
        self._start(rows)
        if self.stagger and self.num_envs > 1:
            cut = np.round(self.decisions_per_episode * (rows + 1) / self.num_envs).astype(np.int64)
            self._limit = np.where(cut < self.decisions_per_episode, cut, 0)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self.features.decide(self._raw, rows)

    def _start(self, rows: np.ndarray) -> None:
        """Bookkeeping of new episodes in ``rows`` (their scenario copies are already reset)."""
        self.reward.reset(rows, self.core.info_arrays())
        self.features.reset(rows)
        self._raw[rows] = self.core.observe()[rows]
        self._base_start[rows] = True
        self._decisions[rows] = 0
        self._limit[rows] = 0

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("call step_async(actions) before step_wait()")
        n = self.num_envs
        action = self.features.record_action(self._actions)
        self._actions = None
        running = np.ones(n, dtype=bool)
        total = np.zeros(n)
        out = np.empty((n, self.features.size), dtype=np.float32)
        terminated, truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(n)]
        for f in range(self.frames):
            env_action = action
            if self.base is not None:
                base, _ = self.base.predict(self._raw, episode_start=self._base_start)
                self._base_start[:] = False
                env_action = np.clip(base + self.bound * action, -1.0, 1.0)
            raw, _, term, trunc = self.core.step(env_action, rows=running)
            info = self.core.info_arrays()
            total += np.where(running, self.reward.step(info, running)[0], 0.0)
            self._raw[running] = raw[running]
            ended = np.flatnonzero(running & (term | trunc))
            if ended.size:
                out[ended] = self.features.decide(raw, ended)
                terminated[ended], truncated[ended] = term[ended], trunc[ended]
                for k in ended:
                    infos[k]["episode_terms"] = self.reward.episode_terms(k, info)
                running[ended] = False
                if not running.any():
                    break
            if f < self.frames - 1:
                self.features.frame(raw, running)
        going = np.flatnonzero(running)
        out[going] = self.features.decide(self._raw, going)
        self._decisions += 1
        cut = running & (self._limit > 0) & (self._decisions >= self._limit)
        truncated |= cut
        done = terminated | truncated
        info = self.core.info_arrays() if cut.any() else None
        for k in np.flatnonzero(done):
            infos[k]["terminal_observation"] = out[k].copy()
            infos[k]["TimeLimit.truncated"] = bool(truncated[k] and not terminated[k])
            if cut[k]:
                infos[k]["episode_terms"] = self.reward.episode_terms(k, info)
        for k in np.flatnonzero(~done):
            infos[k]["TimeLimit.truncated"] = False
        rows = np.flatnonzero(done)
        if rows.size:
            self.core.reset(rows)
            self._start(rows)
            out[rows] = self.features.decide(self._raw, rows)
        return out, total.astype(np.float32), done, infos

    def close(self) -> None:
        self.inner.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self.inner.get_attr(attr_name, indices)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self.inner.set_attr(attr_name, value, indices)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return self.inner.env_method(method_name, *method_args, indices=indices, **method_kwargs)

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
