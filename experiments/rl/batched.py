"""The learned baselines' training env on the batched simulator: N copies, one numpy step.

:class:`BatchedAgentVecEnv` is what :func:`experiments.rl.envs.make_agent_env` builds, for
``n_envs`` copies at once and behind SB3's ``VecEnv``: the 50 Hz batched scenario
(:func:`hwp_env.make_batched`), the reward of :mod:`experiments.rl.rewards` on every frame,
the action held for ``frames`` frames, the agent's input (blind or informed) and, for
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
from controllers.idm import PersonalHeadway
from controllers.lateral import LateralReference, safe_lateral_bound_m
from controllers.profiles import DriverProfile
from experiments.rl.envs import (
    MAX_HEADWAY_S,
    SIMULATION_HZ,
    AgentFeatures,
    InformedFeatures,
    frames_per_decision,
    make_features,
    residual_base,
)
from experiments.rl.rewards import (
    MAX_DIAGNOSTIC_HEADWAY_ERROR_S,
    REWARDS,
    GenericRewardWeights,
    PersonalizedRewardWeights,
    generic_reward,
    personalized_reward,
)
from hwp_env.config import SAFE_BOUNDARY_MARGIN_M, ScenarioConfig, make_config
from hwp_env.errors import ConfigError
from hwp_env.observation import OBS, OBSERVATION_FIELDS
from hwp_env.units import KMH

__all__ = ["BatchedReward", "BatchedFeatures", "BatchedAgentVecEnv"]


class BatchedReward:
    """The reward wrappers of :mod:`experiments.rl.rewards` for ``n`` copies (same terms, same order).

    Args:
        n: copies.
        reward: ``generic`` or ``personalized``.
        profile: the driver (``personalized``).
        scenario: the scenario (its 50 Hz step, lane width, speed limit).
    """

    def __init__(self, n: int, reward: str, profile: DriverProfile | None, scenario: ScenarioConfig) -> None:
        if reward not in REWARDS:
            raise ConfigError(f"reward = {reward!r} must be one of {REWARDS}")
        if reward == "personalized" and profile is None:
            raise ConfigError("reward 'personalized' needs a driver profile (--profiles P.json --driver ID)")
        self.name, self.n, self.scenario = reward, n, scenario
        self.dt_s = scenario.policy_dt_s
        self.desired_speed_mps = scenario.speed_limit_kmh * KMH
        if reward == "personalized":
            bound = safe_lateral_bound_m(scenario.lane_width_m, scenario.ego_width_m, SAFE_BOUNDARY_MARGIN_M)
            self.headway = PersonalHeadway.from_kph(profile.time_headway_s)
            self.preferred = LateralReference(profile.alpha, profile.tau_s, self.dt_s, bound_m=bound, n=n)
            self.weights: Any = PersonalizedRewardWeights()
        else:
            self.weights = GenericRewardWeights()
        self._accel, self._heading = np.zeros(n), np.zeros(n)
        self._sums = {key: np.zeros(n) for key in ("headway_abs", "headway_n", "lateral_sq", "lateral_n",
                                                   "boundary", "steps")}

    def reset(self, rows: np.ndarray, info: dict[str, np.ndarray]) -> None:
        """New episodes in ``rows``; ``info``: the info arrays right after their reset."""
        self._accel[rows] = info["ego_accel_mps2"][rows]
        self._heading[rows] = info["ego_heading_rad"][rows]
        for values in self._sums.values():
            values[rows] = 0.0
        if self.name == "personalized":
            self.preferred.reset(rows)

    def step(self, info: dict[str, np.ndarray], rows: np.ndarray) -> np.ndarray:
        """The reward of one frame in every copy (meaningful where ``rows``, a bool mask)."""
        accel, heading, v = info["ego_accel_mps2"], info["ego_heading_rad"], info["ego_speed_mps"]
        accel_change = accel - self._accel
        lateral_accel = v * (heading - self._heading) / self.dt_s
        self._accel = np.where(rows, accel, self._accel)
        self._heading = np.where(rows, heading, self._heading)
        y = info["ego_lateral_offset_m"]
        settled = info["leader_settled"]
        crashed = info["collision"] | info["off_road"]
        present = info["leader_present"]
        if self.name == "generic":
            self._account(info, rows, None, np.where(settled, y, np.nan))
            reward, _ = generic_reward(
                speed_mps=v, desired_speed_mps=self.desired_speed_mps, lateral_offset_m=y,
                accel_change_mps2=accel_change, lateral_accel_mps2=lateral_accel,
                boundary_crossed=info["safe_boundary_crossed"], crashed=crashed, dt_s=self.dt_s,
                weights=self.weights)
            return reward
        y_pref = self.preferred.update(np.where(present, info["leader_lateral_offset_m"], np.nan), settled, rows)
        lateral_error = y - y_pref
        with np.errstate(invalid="ignore"):
            targeted = present & (np.abs(info["leader_lane_position_m"]) < 0.5 * self.scenario.lane_width_m)
        leader_speed = info["leader_speed_mps"]
        speed = np.where(np.isnan(leader_speed), v, leader_speed)
        preferred_headway = np.asarray(self.headway.at(np.maximum(speed, 0.1)), dtype=float)
        thw = info["time_headway_s"]
        self._account(info, rows, np.where(targeted & ~np.isnan(thw), thw - preferred_headway, np.nan),
                      np.where(settled, lateral_error, np.nan))
        reward, _ = personalized_reward(
            targeted=targeted, time_headway_s=thw, preferred_headway_s=preferred_headway, speed_mps=v,
            desired_speed_mps=np.where(present, leader_speed, self.desired_speed_mps),
            lateral_error_m=lateral_error, accel_change_mps2=accel_change, lateral_accel_mps2=lateral_accel,
            boundary_crossed=info["safe_boundary_crossed"], crashed=crashed, dt_s=self.dt_s, weights=self.weights)
        return reward

    def _account(self, info: dict[str, np.ndarray], rows: np.ndarray, headway_error: np.ndarray | None,
                 lateral_error: np.ndarray) -> None:
        s = self._sums
        s["steps"] += rows
        s["boundary"] += rows & info["safe_boundary_crossed"]
        if headway_error is not None:
            has = rows & ~np.isnan(headway_error)
            s["headway_abs"] += np.where(has, np.minimum(np.abs(headway_error), MAX_DIAGNOSTIC_HEADWAY_ERROR_S), 0.0)
            s["headway_n"] += has
        has = rows & ~np.isnan(lateral_error)
        s["lateral_sq"] += np.where(has, lateral_error, 0.0) ** 2
        s["lateral_n"] += has

    def episode_terms(self, k: int, info: dict[str, np.ndarray]) -> dict[str, float]:
        """Copy ``k``'s episode diagnostics, as the wrappers' ``info["episode_terms"]``."""
        s = {key: float(values[k]) for key, values in self._sums.items()}
        return {
            "headway_error_s": s["headway_abs"] / s["headway_n"] if s["headway_n"] else float("nan"),
            "lateral_error_m": float(np.sqrt(s["lateral_sq"] / s["lateral_n"])) if s["lateral_n"] else float("nan"),
            "boundary_share": s["boundary"] / max(s["steps"], 1),
            "crash": float(info["collision"][k] or info["off_road"][k]),
        }


class BatchedFeatures:
    """:class:`~experiments.rl.envs.AgentFeatures` / ``InformedFeatures`` for ``n`` copies.

    Args:
        n: copies.
        single: the one-copy input builder (:func:`~experiments.rl.envs.make_features`) whose
            layout, space and parameters the batch takes.
    """

    def __init__(self, n: int, single: AgentFeatures) -> None:
        self.n, self.history_len = n, single.history_len
        self.space, self.size = single.space, single.size
        self.informed = isinstance(single, InformedFeatures)
        if self.informed:
            self.headway = single.headway
            law = single.preferred
            self.preferred = LateralReference(law.alpha[0], law.tau_s[0], law.sample_time_s, bound_m=law.bound_m[0],
                                              n=n)
        self._history = np.zeros((n, self.history_len), dtype=np.float32)
        self.previous_action = np.zeros((n, 2), dtype=np.float32)
        self._y_pref = np.zeros(n)

    def reset(self, rows: np.ndarray) -> None:
        self._history[rows] = 0.0
        self.previous_action[rows] = 0.0
        self._y_pref[rows] = 0.0
        if self.informed:
            self.preferred.reset(rows)

    def record_action(self, actions: np.ndarray) -> np.ndarray:
        self.previous_action = np.clip(np.asarray(actions, dtype=np.float32).reshape(self.n, 2), -1.0, 1.0)
        return self.previous_action

    def frame(self, obs: np.ndarray, rows: np.ndarray) -> None:
        """A 50 Hz frame of the copies in ``rows`` (a bool mask); only the informed input keeps per-frame state."""
        if self.informed:
            present = obs[:, OBS.leader_present] > 0.5
            settled = present & (obs[:, OBS.leader_settled] > 0.5)
            offset = np.where(present, obs[:, OBS.leader_lateral_offset_m].astype(float), np.nan)
            self._y_pref = self.preferred.update(offset, settled, rows).copy()

    def decide(self, obs: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The inputs of the copies in ``rows`` (indices) at their decision; remembers their leader offsets."""
        mask = np.zeros(self.n, dtype=bool)
        mask[rows] = True
        self.frame(obs, mask)
        o = obs[rows]
        present = o[:, OBS.leader_present] > 0.5
        gap = np.maximum(o[:, OBS.leader_gap_m].astype(float), 0.0)
        speed = np.maximum(o[:, OBS.ego_speed_mps].astype(float), 1.0)
        headway = np.minimum(np.where(present, gap / speed, MAX_HEADWAY_S), MAX_HEADWAY_S)
        parts = [o, headway.astype(np.float32)[:, None], self._history[rows], self.previous_action[rows]]
        if self.informed:
            v = o[:, OBS.ego_speed_mps].astype(float)
            v = np.where(present, v + o[:, OBS.leader_relative_speed_mps].astype(float), v)
            t_p = np.asarray(self.headway.at(np.maximum(v, 0.1)), dtype=float)
            y_pref = self._y_pref[rows]
            extra = np.stack([t_p, headway - t_p, y_pref, y_pref - o[:, OBS.ego_lateral_offset_m].astype(float)],
                             axis=1)
            parts.append(extra.astype(np.float32))
        out = np.concatenate(parts, axis=1)
        if self.history_len:
            settled = present & (o[:, OBS.leader_settled] > 0.5)
            history = self._history[rows]
            history[:, 1:] = history[:, :-1].copy()
            history[:, 0] = np.where(settled, o[:, OBS.leader_lateral_offset_m], 0.0)
            self._history[rows] = history
        return out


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
        self.features = BatchedFeatures(n, make_features(inputs, history_len, profile, config))
        self.reward = BatchedReward(n, reward, profile, config)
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
            total += np.where(running, self.reward.step(info, running), 0.0)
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
