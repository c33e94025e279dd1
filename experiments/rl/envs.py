"""How an RL agent sees and acts on the hwp scenarios (shared by training and evaluation).

The scenario always runs at 50 Hz; the agent decides at ``decision_hz`` (10 Hz by default)
and its action is held outside the env (:class:`DecisionWrapper` in training,
:class:`experiments.rl.policy.RLPolicy` in evaluation), so every policy is simulated,
logged and scored on the same scenario. :class:`AgentFeatures` builds the agent's input
from the raw observation: the observation, the time headway, the settled leader's offset
over the last ``history_s`` and the previous action; :class:`InformedFeatures` adds what P
is told (T_p, THW - T_p, the preferred offset). The vector envs of training are built in
:mod:`experiments.rl.venv`. Layout: ``docs/rl-baselines.md``, ``docs/learned-baselines.md``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import hwp_env
from controllers.algorithms import comparison_algorithms
from controllers.idm import PersonalHeadway
from controllers.lateral import LateralReference, safe_lateral_bound_m
from controllers.pilot import HighwayPilot
from controllers.profiles import DriverProfile
from experiments.rl.rewards import make_reward_wrapper
from hwp_env.config import SAFE_BOUNDARY_MARGIN_M, ScenarioConfig, make_config
from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError
from hwp_env.observation import OBS, OBSERVATION_FIELDS, observation_bounds

__all__ = ["AgentFeatures", "InformedFeatures", "InformedObservation", "DecisionWrapper", "ResidualAction",
           "INPUTS", "frames_per_decision", "history_length", "make_features", "make_agent_env",
           "SIMULATION_HZ", "MAX_HEADWAY_S", "time_headway_s"]

#: The agent's inputs: ``informed`` (what P is told, from the driver's profile) or ``blind``.
INPUTS = ("informed", "blind")

#: The scenario's simulation and policy rate for every compared policy [Hz].
SIMULATION_HZ = 50
_N_OBS = len(OBSERVATION_FIELDS)
_LEADER_OFFSET_BOUND_M = 3.0
#: The time headway an agent is shown without a leader, and its cap [s].
MAX_HEADWAY_S = 10.0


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
    """The agent's input at successive decisions of ``n`` copies' episodes (module docstring).

    One env is a batch of one: ``features(obs)`` of a 1-D observation returns a 1-D input,
    ``record_action`` of a 2-vector returns the clipped 2-vector. The batched training env
    and the DAgger rollouts use the ``rows`` of :meth:`decide` and :meth:`frame`.

    Args:
        history_len: K, the number of past leader offsets.
        n: copies.
    """

    def __init__(self, history_len: int, n: int = 1) -> None:
        self.history_len, self.n = int(history_len), int(n)
        self.size = _N_OBS + 1 + self.history_len + 2
        self._history = np.zeros((self.n, self.history_len), dtype=np.float32)
        self.previous_action = np.zeros((self.n, 2), dtype=np.float32)

    def copies(self, n: int) -> AgentFeatures:
        """A fresh input builder of the same layout and parameters for ``n`` copies."""
        return AgentFeatures(self.history_len, n)

    @property
    def space(self) -> spaces.Box:
        low, high = observation_bounds()
        k = self.history_len
        low = np.concatenate([low, [0.0], np.full(k, -_LEADER_OFFSET_BOUND_M), -np.ones(2)]).astype(np.float32)
        high = np.concatenate([high, [MAX_HEADWAY_S], np.full(k, _LEADER_OFFSET_BOUND_M),
                               np.ones(2)]).astype(np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    def reset(self, rows: np.ndarray | None = None) -> None:
        """New episodes in ``rows`` (indices or a bool mask; every copy if None)."""
        rows = slice(None) if rows is None else rows
        self._history[rows] = 0.0
        self.previous_action[rows] = 0.0

    def record_action(self, actions: np.ndarray) -> np.ndarray:
        """Remember the actions taken (clipped to [-1, 1], as the env applies them); returns them."""
        self.previous_action = np.clip(np.asarray(actions, dtype=np.float32).reshape(self.n, 2), -1.0, 1.0)
        return self.previous_action[0] if np.ndim(actions) == 1 else self.previous_action

    def frame(self, obs: np.ndarray, rows: np.ndarray | None = None) -> None:
        """See a 50 Hz frame between two decisions of the copies in ``rows`` (a bool mask; all
        if None); the blind input keeps no per-frame state."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The inputs of every copy at a decision: ``(n, n_obs) -> (n, size)``, or 1-D for one env."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim == 1:
            return self.decide(obs[None], np.arange(1))[0]
        return self.decide(obs, np.arange(self.n))

    def decide(self, obs: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The inputs of the copies in ``rows`` (indices) at their decision, from the raw
        observations ``obs`` of all copies; then remembers their leader offsets."""
        mask = np.zeros(self.n, dtype=bool)
        mask[rows] = True
        self.frame(obs, mask)
        o = obs[rows]
        present = o[:, OBS.leader_present] > 0.5
        headway = time_headway_s(o)
        parts = [o, headway.astype(np.float32)[:, None], self._history[rows], self.previous_action[rows]]
        parts += self._extra(o, rows, headway)
        out = np.concatenate(parts, axis=1)
        if self.history_len:
            settled = present & (o[:, OBS.leader_settled] > 0.5)
            history = self._history[rows]
            history[:, 1:] = history[:, :-1].copy()
            history[:, 0] = np.where(settled, o[:, OBS.leader_lateral_offset_m], 0.0)
            self._history[rows] = history
        return out

    def _extra(self, obs: np.ndarray, rows: np.ndarray, headway: np.ndarray) -> list[np.ndarray]:
        """Columns appended to the blind input (none)."""
        return []


def time_headway_s(obs: np.ndarray) -> np.ndarray:
    """Net gap over ego speed (at least 1 m/s) of raw observations ``(n, n_obs)``, capped at
    ``MAX_HEADWAY_S`` (which it is without a leader) [s]."""
    present = obs[:, OBS.leader_present] > 0.5
    gap = np.maximum(obs[:, OBS.leader_gap_m].astype(float), 0.0)
    speed = np.maximum(obs[:, OBS.ego_speed_mps].astype(float), 1.0)
    return np.minimum(np.where(present, gap / speed, MAX_HEADWAY_S), MAX_HEADWAY_S)


class InformedFeatures(AgentFeatures):
    """:class:`AgentFeatures` plus what P is told: T_p, THW - T_p and the preferred offset.

    Appended to the blind input: T_p at the leader's speed (the ego's without a leader)
    [s], THW - T_p [s], the driver's preferred lateral offset y_pref (Eq. 5 with the
    profile's alpha and tau, updated at every 50 Hz frame exactly as the personalized
    reward computes it) [m] and y_pref - ego offset [m]. Call :meth:`frame` on the frames
    between decisions so y_pref sees every frame.

    Args:
        history_len: K of :class:`AgentFeatures`.
        profile: the driver whose preferences are given.
        scenario: the scenario (its 50 Hz step and safe boundary).
        n: copies.
    """

    EXTRA = ("preferred_headway_s", "headway_minus_preferred_s", "preferred_offset_m", "offset_error_m")

    def __init__(self, history_len: int, profile: DriverProfile, scenario: ScenarioConfig, n: int = 1) -> None:
        super().__init__(history_len, n)
        self.profile, self.scenario = profile, scenario
        self.headway = PersonalHeadway.from_kph(profile.time_headway_s)
        bound = safe_lateral_bound_m(scenario.lane_width_m, scenario.ego_width_m, SAFE_BOUNDARY_MARGIN_M)
        self.preferred = LateralReference(profile.alpha, profile.tau_s, scenario.policy_dt_s, bound_m=bound, n=n)
        self._y_pref = np.zeros(self.n)
        self.size += len(self.EXTRA)

    def copies(self, n: int) -> InformedFeatures:
        return InformedFeatures(self.history_len, self.profile, self.scenario, n)

    @property
    def space(self) -> spaces.Box:
        base = super().space
        low = np.concatenate([base.low, [0.0, -MAX_HEADWAY_S, -_LEADER_OFFSET_BOUND_M, -2 * _LEADER_OFFSET_BOUND_M]])
        high = np.concatenate([base.high, [MAX_HEADWAY_S, MAX_HEADWAY_S, _LEADER_OFFSET_BOUND_M,
                                           2 * _LEADER_OFFSET_BOUND_M]])
        return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)

    def reset(self, rows: np.ndarray | None = None) -> None:
        super().reset(rows)
        self._y_pref[slice(None) if rows is None else rows] = 0.0
        self.preferred.reset(rows)

    def frame(self, obs: np.ndarray, rows: np.ndarray | None = None) -> None:
        obs = np.asarray(obs, dtype=np.float32).reshape(self.n, -1)
        rows = np.ones(self.n, dtype=bool) if rows is None else rows
        present = obs[:, OBS.leader_present] > 0.5
        settled = present & (obs[:, OBS.leader_settled] > 0.5)
        offset = np.where(present, obs[:, OBS.leader_lateral_offset_m].astype(float), np.nan)
        self._y_pref = self.preferred.update(offset, settled, rows).copy()

    def preferred_headway_s(self, obs: np.ndarray) -> np.ndarray:
        """T_p behind the leader at its speed (``ego speed + relative speed``), else at the ego's
        speed, of raw observations ``(n, n_obs)`` [s]."""
        v = obs[:, OBS.ego_speed_mps].astype(float)
        v = np.where(obs[:, OBS.leader_present] > 0.5, v + obs[:, OBS.leader_relative_speed_mps].astype(float), v)
        return np.asarray(self.headway.at(np.maximum(v, 0.1)), dtype=float)

    def _extra(self, obs: np.ndarray, rows: np.ndarray, headway: np.ndarray) -> list[np.ndarray]:
        t_p = self.preferred_headway_s(obs)
        y_pref = self._y_pref[rows]
        extra = np.stack([t_p, headway - t_p, y_pref, y_pref - obs[:, OBS.ego_lateral_offset_m].astype(float)], axis=1)
        return [extra.astype(np.float32)]


def make_features(inputs: str, history_len: int, profile: DriverProfile | None,
                  scenario: ScenarioConfig, n: int = 1) -> AgentFeatures:
    """The agent's input builder of ``n`` copies: ``informed`` (needs the profile) or ``blind``."""
    if inputs == "blind":
        return AgentFeatures(history_len, n)
    if inputs == "informed":
        if profile is None:
            raise ConfigError("inputs 'informed' need a driver profile (--profiles P.json --driver ID)")
        return InformedFeatures(history_len, profile, scenario, n)
    raise ConfigError(f"inputs = {inputs!r} must be one of {INPUTS}")


class InformedObservation(gym.ObservationWrapper):
    """Replaces a 50 Hz hwp env's observation by the agent's input at every frame.

    Args:
        env: an hwp scenario env.
        features: an :class:`AgentFeatures` (e.g. :class:`InformedFeatures`).
    """

    def __init__(self, env: gym.Env, features: AgentFeatures) -> None:
        super().__init__(env)
        self.features = features
        self.observation_space = features.space

    def reset(self, **kwargs):
        self.features.reset()
        return super().reset(**kwargs)

    def step(self, action):
        self.features.record_action(action)
        return super().step(action)

    def observation(self, observation):
        return self.features(observation)


class DecisionWrapper(gym.Wrapper):
    """Holds each action for ``frames`` env steps and returns the agent's input.

    The reward is the sum of the held steps' rewards; the info is the last step's. An
    episode that ends during a hold ends there.

    Args:
        env: a (reward-wrapped) hwp scenario env.
        frames: env steps per decision.
        features: the agent's input (:class:`AgentFeatures`, :class:`InformedFeatures`) or
            an int, the ``history_len`` of a blind :class:`AgentFeatures`.
    """

    def __init__(self, env: gym.Env, frames: int, features: AgentFeatures | int) -> None:
        super().__init__(env)
        if frames < 1:
            raise ConfigError(f"frames = {frames!r} must be >= 1")
        self.frames = int(frames)
        self.features = AgentFeatures(features) if isinstance(features, int) else features
        self.observation_space = self.features.space

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.features.reset()
        return self.features(obs), info

    def step(self, action):
        action = self.features.record_action(action)
        total = 0.0
        for k in range(self.frames):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
            if k < self.frames - 1:
                self.features.frame(obs)
        return self.features(obs), total, terminated, truncated, info


class ResidualAction(gym.Wrapper):
    """The action is a bounded residual on a base policy: ``clip(base(obs) + bound * residual)``.

    The base (a :class:`~controllers.HighwayPilot`, e.g. C1) acts on every 50 Hz frame;
    the residual is whatever the agent last decided. A zero residual drives the base
    exactly, so a residual policy whose last layer starts at zero starts at the base.

    Args:
        env: a 50 Hz hwp scenario env (any wrappers).
        base: a ``predict``-protocol policy acting on the raw observation.
        bound: the residual's bound per action component, in the normalised [-1, 1] units.
    """

    def __init__(self, env: gym.Env, base: Any, bound: tuple[float, float]) -> None:
        super().__init__(env)
        self.base = base
        self.bound = np.asarray(bound, dtype=np.float32).reshape(2)
        self._obs: np.ndarray | None = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.base.reset()
        self._obs = obs
        return obs, info

    def step(self, action):
        base, _ = self.base.predict(self._obs)
        combined = np.clip(base + self.bound * np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0), -1.0, 1.0)
        obs, reward, terminated, truncated, info = self.env.step(combined)
        self._obs = obs
        return obs, reward, terminated, truncated, info


def make_agent_env(config: ScenarioConfig | dict[str, Any] | None, *, reward: str,
                   profile: DriverProfile | None, decision_hz: int, history_len: int,
                   inputs: str = "blind", residual_bound: tuple[float, float] | None = None) -> gym.Env:
    """The training env: FollowingDriving at 50 Hz, the reward wrapper, the decision hold.

    ``inputs`` selects the agent's input (:func:`make_features`); ``residual_bound`` makes
    the action a residual on the driver's un-personalized pilot C1 (:class:`ResidualAction`).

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
    if residual_bound is not None:
        env = ResidualAction(env, residual_base(profile, config), residual_bound)
    features = make_features(inputs, history_len, profile, config)
    return DecisionWrapper(env, frames_per_decision(config, decision_hz), features)


def residual_base(profile: DriverProfile | None, config: ScenarioConfig) -> Any:
    """The residual's base: the driver's C1 (Typical lane keeping, the driver's headways)."""
    if profile is None:
        raise ConfigError("a residual policy needs the driver's profile for its base pilot C1")
    return HighwayPilot.from_spec(comparison_algorithms(profile)["C1"], config)
