"""The batched simulator behind stable-baselines3's ``VecEnv`` and Gymnasium's ``VectorEnv``.

Both wrap one :class:`~hwp_env.batched.BatchedScenario` and reset a finished copy inside
the step that ended it (SB3's rule; Gymnasium's ``AutoresetMode.SAME_STEP``), the final
observation going into the infos. Copy ``k`` is seeded ``seed + k`` through Gymnasium's
``seeding.np_random``, as ``gymnasium.make(...).reset(seed=seed + k)`` is. Imported only
by :func:`hwp_env.make_batched` (it loads Gymnasium and SB3). Design: ``docs/batched.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils.seeding import np_random
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from hwp_env.batched import BatchedScenario
from hwp_env.config import ScenarioConfig, make_config
from hwp_env.errors import ConfigError
from hwp_env.observation import observation_bounds
from hwp_env.scenario import get_scenario

__all__ = ["BatchedVecEnv", "BatchedVectorEnv", "INFO_MODES"]

#: ``minimal``: only the auto-reset keys; ``arrays``: also ``info_arrays`` (every info key
#: of the single env as an array over the copies, before the auto-reset); ``full``: the
#: single env's info dict per copy (slow: Python dicts of about 30 keys per copy and step).
INFO_MODES = ("minimal", "arrays", "full")


class _Batch:
    """What both adapters share: the core, the seeding and the auto-reset step."""

    def _setup(self, n_envs: int, config: ScenarioConfig | dict | None, seed: int | None, env_id: str,
               infos: str) -> None:
        scenario = get_scenario(env_id)
        if infos not in INFO_MODES:
            raise ConfigError(f"infos = {infos!r} must be one of {INFO_MODES}")
        if not isinstance(n_envs, (int, np.integer)) or isinstance(n_envs, bool) or n_envs < 1:
            raise ConfigError(f"n_envs = {n_envs!r} must be a positive integer")
        self.env_id, self.infos_mode = env_id, infos
        self.scenario_config = make_config(config)
        self.rngs = [np_random(None if seed is None else seed + k)[0] for k in range(int(n_envs))]
        self.core = BatchedScenario(self.scenario_config, self.rngs, scenario)
        low, high = observation_bounds()
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        #: The step's info keys as arrays over the copies (``infos="arrays"`` or ``"full"``),
        #: taken before finished copies were reset.
        self.info_arrays: dict[str, np.ndarray] | None = None

    def _reseed(self, seeds: Sequence[int | None]) -> None:
        for k, seed in enumerate(seeds):
            if seed is not None:
                self.rngs[k] = np_random(int(seed))[0]

    def _step_batch(self, actions: np.ndarray):
        """Step every copy, reset the finished ones: obs, reward, terminated, truncated, final obs."""
        obs, reward, terminated, truncated = self.core.step(actions)
        self.info_arrays = self.core.info_arrays() if self.infos_mode != "minimal" else None
        done = (terminated | truncated).nonzero()[0]
        final_obs = obs[done]  # a copy: fancy indexing
        if done.size:
            self.core.reset(done)
            obs[done] = self.core.observe()[done]
        return obs, reward, terminated, truncated, done, final_obs

    def _copy_info(self, k: int) -> dict[str, Any]:
        return self.core.info(k, self.info_arrays) if self.infos_mode == "full" else {}


class BatchedVecEnv(_Batch, VecEnv):
    """``n_envs`` copies of an hwp scenario as a stable-baselines3 ``VecEnv`` (see :func:`hwp_env.make_batched`)."""

    def __init__(self, n_envs: int, config: ScenarioConfig | dict | None = None, seed: int | None = 0,
                 env_id: str = "hwp/FollowingDriving-v0", infos: str = "minimal") -> None:
        self._setup(n_envs, config, seed, env_id, infos)
        self.num_envs = int(n_envs)
        VecEnv.__init__(self, self.num_envs, self.single_observation_space, self.single_action_space)
        self._seeds = [None if seed is None else seed + k for k in range(self.num_envs)]
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        if any(self._options):
            raise ConfigError("the batched simulator takes no reset options; pass the config to make_batched")
        self._reseed(self._seeds)
        self._reset_seeds()
        self._reset_options()
        self.core.reset()
        self.info_arrays = self.core.info_arrays() if self.infos_mode != "minimal" else None
        self.reset_infos = [self._copy_info(k) for k in range(self.num_envs)]
        return self.core.observe()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("call step_async(actions) before step_wait()")
        obs, reward, terminated, truncated, done, final_obs = self._step_batch(self._actions)
        self._actions = None
        if self.infos_mode == "full":
            infos = [self._copy_info(k) for k in range(self.num_envs)]
            for info in infos:
                info["TimeLimit.truncated"] = False
        else:
            infos = [{"TimeLimit.truncated": False} for _ in range(self.num_envs)]
        for j, k in enumerate(done):
            infos[k]["TimeLimit.truncated"] = bool(truncated[k] and not terminated[k])
            infos[k]["terminal_observation"] = final_obs[j]
            self.reset_infos[k] = {}
        return obs, reward.astype(np.float32), terminated | truncated, infos

    def close(self) -> None:
        pass

    def _views(self, indices: VecEnvIndices) -> list[_CopyView]:
        return [_CopyView(self, int(k)) for k in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """An attribute of each copy: ``np_random`` per copy; ``render_mode``, ``spec`` None;
        else the shared one (``scenario_config``, ``cases``, ``script``, ``episode_duration_s``)."""
        return [getattr(view, attr_name) for view in self._views(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Only ``np_random`` (a copy's generator) can be set; the config is shared by all copies."""
        if attr_name != "np_random":
            raise AttributeError(f"cannot set {attr_name!r} on a batched copy; only 'np_random' "
                                 "(pass another config to make_batched instead)")
        for k in self._get_indices(indices):
            self.rngs[k] = value

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """A method of each copy: ``info()`` (its info dict now) or ``traffic_snapshot()``."""
        return [getattr(view, method_name)(*method_args, **method_kwargs) for view in self._views(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


class _CopyView:
    """One copy of a batch, read-only, for ``get_attr`` and ``env_method``."""

    render_mode = None
    spec = None

    def __init__(self, env: BatchedVecEnv, k: int) -> None:
        self._env, self._k = env, k

    @property
    def np_random(self) -> np.random.Generator:
        return self._env.rngs[self._k]

    @property
    def scenario_config(self) -> ScenarioConfig:
        return self._env.scenario_config

    @property
    def script(self):
        return self._env.core.script

    @property
    def cases(self) -> tuple:
        return self._env.core.script.cases if self._env.core.script is not None else ()

    @property
    def episode_duration_s(self) -> float:
        return self._env.core.max_steps * self._env.core.dt

    def info(self) -> dict[str, Any]:
        return self._env.core.info(self._k)

    def traffic_snapshot(self) -> dict[str, Any]:
        t, k = self._env.core.traffic, self._k
        return {"vehicle_id": t.vehicle_id[k].copy(), "x_m": t.x[k].copy(), "lateral_m": t.y.astype(float),
                "speed_mps": t.v[k].copy(), "accel_mps2": t.accel[k].copy(), "lane": t.lane.copy(),
                "length_m": t.length_m, "width_m": t.width_m}


class BatchedVectorEnv(_Batch, VectorEnv):
    """``n_envs`` copies of an hwp scenario as a Gymnasium ``VectorEnv`` (same-step auto-reset).

    ``infos`` follows Gymnasium's vector convention: ``final_obs`` (an object array) and
    ``final_info`` with their ``_final_obs`` / ``_final_info`` masks for the copies that
    finished; with ``infos="arrays"`` or ``"full"`` also every info key as an array with
    its ``_key`` mask (NaN where the single env says None).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, n_envs: int, config: ScenarioConfig | dict | None = None, seed: int | None = 0,
                 env_id: str = "hwp/FollowingDriving-v0", infos: str = "minimal") -> None:
        self._setup(n_envs, config, seed, env_id, infos)
        self.num_envs = int(n_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._next_seeds: list[int | None] = [None if seed is None else seed + k for k in range(self.num_envs)]

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        if options:
            raise ConfigError("the batched simulator takes no reset options; pass the config to make_batched")
        if seed is not None:
            seeds = [seed + k for k in range(self.num_envs)] if isinstance(seed, (int, np.integer)) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be an int or {self.num_envs} seeds, got {len(seeds)}")
            self._next_seeds = seeds
        self._reseed(self._next_seeds)
        self._next_seeds = [None] * self.num_envs
        self.core.reset()
        self.info_arrays = self.core.info_arrays() if self.infos_mode != "minimal" else None
        return self.core.observe(), self._vector_info()

    def step(self, actions: np.ndarray):
        obs, reward, terminated, truncated, done, final_obs = self._step_batch(actions)
        infos = self._vector_info()
        if done.size:
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[done] = True
            array = np.full(self.num_envs, None, dtype=object)
            for j, k in enumerate(done):
                array[k] = final_obs[j]
            infos.update(final_obs=array, _final_obs=mask, _final_info=mask.copy(),
                         final_info={key: value.copy() for key, value in infos.items()
                                     if not key.startswith("_")})
        return obs, reward, terminated, truncated, infos

    def _vector_info(self) -> dict[str, Any]:
        if self.info_arrays is None:
            return {}
        infos: dict[str, Any] = dict(self.info_arrays)
        for key in list(infos):
            infos["_" + key] = np.ones(self.num_envs, dtype=bool)
        return infos
