"""hwp_env: the paper's highway scenarios as Gymnasium environments on highway-env.

``import hwp_env`` registers every scenario of :data:`hwp_env.scenario.SCENARIOS`
(``hwp/FollowingDriving-v0``, ``hwp/FreeDriving-v0``; idempotently) without importing Gymnasium itself, so the pure layers below the env
(:mod:`hwp_env.dynamics`, :mod:`hwp_env.config`, :mod:`hwp_env.logs`) load without the
simulator: if Gymnasium is already imported the ids are registered now, otherwise the
moment it is. :func:`make_batched` builds the batched simulator (N copies in numpy, an
SB3 ``VecEnv`` or a Gymnasium ``VectorEnv``). Layout and import rules: ``docs/architecture.md``.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys
from typing import Any

from hwp_env.config import ScenarioConfig, make_config
from hwp_env.errors import ConfigError, DataFormatError, HwpError, LogFormatError
from hwp_env.scenario import FOLLOWING_DRIVING, FREE_DRIVING, SCENARIOS

__all__ = [
    "FOLLOWING_DRIVING_ID",
    "FREE_DRIVING_ID",
    "ScenarioConfig",
    "make_config",
    "register_envs",
    "make_batched",
    "HwpError",
    "ConfigError",
    "LogFormatError",
    "DataFormatError",
]

FOLLOWING_DRIVING_ID = FOLLOWING_DRIVING.env_id
FREE_DRIVING_ID = FREE_DRIVING.env_id


def register_envs() -> None:
    """Register the hwp scenarios with Gymnasium (idempotent; imports Gymnasium)."""
    from gymnasium.envs.registration import register, registry

    for env_id, scenario in SCENARIOS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=scenario.entry_point)


def make_batched(n_envs: int, config: ScenarioConfig | dict[str, Any] | None = None, seed: int | None = 0,
                 env_id: str = FOLLOWING_DRIVING_ID, *, api: str = "sb3", infos: str = "minimal") -> Any:
    """``n_envs`` copies of a scenario stepped together in numpy (``docs/batched.md``).

    Copy ``k`` is seeded ``seed + k`` and reproduces ``gymnasium.make(env_id,
    config=config).reset(seed=seed + k)`` driven with the same actions, bit for bit.
    A finished copy is reset inside the step that ended it (its last observation in the
    infos). Imports Gymnasium and stable-baselines3 only when called.

    Args:
        n_envs: number of copies.
        config: the scenario config shared by every copy (a dict or ScenarioConfig).
        seed: seed of copy 0 (applied at the first reset); None draws fresh entropy.
        env_id: a scenario's id (:data:`hwp_env.scenario.SCENARIOS`).
        api: ``"sb3"`` for a ``stable_baselines3`` ``VecEnv``, ``"gymnasium"`` for a
            ``gymnasium.vector.VectorEnv``.
        infos: ``"minimal"``, ``"arrays"`` or ``"full"`` (:data:`hwp_env.vector.INFO_MODES`).
    """
    from hwp_env.vector import BatchedVecEnv, BatchedVectorEnv

    classes = {"sb3": BatchedVecEnv, "gymnasium": BatchedVectorEnv}
    if api not in classes:
        raise ConfigError(f"api = {api!r} must be one of {sorted(classes)}")
    return classes[api](n_envs, config=config, seed=seed, env_id=env_id, infos=infos)


class _RegisterWhenGymnasiumLoads(importlib.abc.MetaPathFinder):
    """Registers the envs right after ``gymnasium`` finishes importing, then steps aside."""

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> Any:
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None and hasattr(spec.loader, "exec_module"):
            run_module = spec.loader.exec_module

            def exec_module(module: Any) -> None:
                run_module(module)
                register_envs()

            spec.loader.exec_module = exec_module  # type: ignore[method-assign]
        return spec


if "gymnasium" in sys.modules:
    register_envs()
elif not any(isinstance(finder, _RegisterWhenGymnasiumLoads) for finder in sys.meta_path):
    sys.meta_path.insert(0, _RegisterWhenGymnasiumLoads())
