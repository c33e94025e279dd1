"""How an RL agent sees and acts on the hwp scenarios (shared by training and evaluation).

The scenario always runs at 50 Hz; the agent decides at ``decision_hz`` (10 Hz by default)
and its action is held outside the env (:class:`DecisionWrapper` in training,
:class:`experiments.rl.policy.RLPolicy` in evaluation), so every policy is simulated,
logged and scored on the same scenario. :class:`AgentFeatures` builds the agent's input
from the raw observation: the observation, the time headway, the settled leader's offset
over the last ``history_s`` and the previous action. Layout: ``docs/rl-baselines.md``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import hwp_env
from controllers.profiles import DriverProfile
from experiments.rl.rewards import make_reward_wrapper
from hwp_env.config import ScenarioConfig, make_config
from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError
from hwp_env.observation import OBS, OBSERVATION_FIELDS, observation_bounds

__all__ = ["AgentFeatures", "DecisionWrapper", "frames_per_decision", "history_length",
           "make_agent_env", "SIMULATION_HZ"]

#: The scenario's simulation and policy rate for every compared policy [Hz].
SIMULATION_HZ = 50
_N_OBS = len(OBSERVATION_FIELDS)
_LEADER_OFFSET_BOUND_M = 3.0
_MAX_HEADWAY_S = 10.0


def frames_per_decision(config: ScenarioConfig, decision_hz: int) -> int:
    """Frames an agent's action is held in the env ``config`` (its policy rate / ``decision_hz``)."""
    rate = config.policy_frequency_hz
    if not isinstance(decision_hz, int) or decision_hz < 1 or rate % decision_hz:
        raise ConfigError(f"decision_hz = {decision_hz!r} must be a positive integer dividing "
                          f"the scenario's policy_frequency_hz = {rate}")
    return rate // decision_hz


def history_length(history_s: float, decision_hz: int) -> int:
    """Number of past decisions whose leader offset the agent sees."""
    check_scalar(history_s, "history_s", min_val=0.0, max_val=10.0, unit="s")
    return int(round(history_s * decision_hz))


class AgentFeatures:
    """The agent's input at successive decisions of one episode (module docstring).

    Args:
        history_len: K, the number of past leader offsets.
    """

    def __init__(self, history_len: int) -> None:
        self.history_len = int(history_len)
        self.size = _N_OBS + 1 + self.history_len + 2
        self.reset()

    @property
    def space(self) -> spaces.Box:
        low, high = observation_bounds()
        k = self.history_len
        low = np.concatenate([low, [0.0], np.full(k, -_LEADER_OFFSET_BOUND_M), -np.ones(2)]).astype(np.float32)
        high = np.concatenate([high, [_MAX_HEADWAY_S], np.full(k, _LEADER_OFFSET_BOUND_M),
                               np.ones(2)]).astype(np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    def reset(self) -> None:
        self._history = np.zeros(self.history_len, dtype=np.float32)
        self._previous_action = np.zeros(2, dtype=np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The input for the decision at raw observation ``obs``; then remembers its leader offset."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs[OBS.leader_present] > 0.5:
            headway = max(float(obs[OBS.leader_gap_m]), 0.0) / max(float(obs[OBS.ego_speed_mps]), 1.0)
        else:
            headway = _MAX_HEADWAY_S
        headway = np.array([min(headway, _MAX_HEADWAY_S)], dtype=np.float32)
        out = np.concatenate([obs, headway, self._history, self._previous_action])
        if self.history_len:
            settled = obs[OBS.leader_present] > 0.5 and obs[OBS.leader_settled] > 0.5
            self._history[1:] = self._history[:-1]
            self._history[0] = obs[OBS.leader_lateral_offset_m] if settled else 0.0
        return out

    def record_action(self, action: np.ndarray) -> np.ndarray:
        """Remember the action taken (clipped to [-1, 1], as the env applies it); returns it."""
        self._previous_action = np.clip(np.asarray(action, dtype=np.float32).reshape(2), -1.0, 1.0)
        return self._previous_action


class DecisionWrapper(gym.Wrapper):
    """Holds each action for ``frames`` env steps and returns the agent's input.

    The reward is the sum of the held steps' rewards; the info is the last step's. An
    episode that ends during a hold ends there.

    Args:
        env: a (reward-wrapped) hwp scenario env.
        frames: env steps per decision.
        history_len: see :class:`AgentFeatures`.
    """

    def __init__(self, env: gym.Env, frames: int, history_len: int) -> None:
        super().__init__(env)
        if frames < 1:
            raise ConfigError(f"frames = {frames!r} must be >= 1")
        self.frames = int(frames)
        self.features = AgentFeatures(history_len)
        self.observation_space = self.features.space

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.features.reset()
        return self.features(obs), info

    def step(self, action):
        action = self.features.record_action(action)
        total = 0.0
        for _ in range(self.frames):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
        return self.features(obs), total, terminated, truncated, info


def make_agent_env(config: ScenarioConfig | dict[str, Any] | None, *, reward: str,
                   profile: DriverProfile | None, decision_hz: int, history_len: int) -> gym.Env:
    """The training env: FollowingDriving at 50 Hz, the reward wrapper, the decision hold.

    Raises:
        ConfigError: a scenario whose policy rate is not the 50 Hz of the comparison, or an
            invalid reward / decision rate.
    """
    config = make_config(config)
    if config.policy_frequency_hz != SIMULATION_HZ or config.simulation_frequency_hz != SIMULATION_HZ:
        raise ConfigError(
            f"RL agents train on the {SIMULATION_HZ} Hz scenario every policy is compared on; "
            f"set decision_hz instead of policy_frequency_hz = {config.policy_frequency_hz}")
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=config.to_dict())
    env = make_reward_wrapper(env, reward, profile)
    return DecisionWrapper(env, frames_per_decision(config, decision_hz), history_len)
