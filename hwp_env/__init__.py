"""hwp_env: the paper's highway scenarios as Gymnasium environments on highway-env.

``import hwp_env`` registers ``hwp/FollowingDriving-v0`` and ``hwp/FreeDriving-v0``
(idempotently) without importing Gymnasium itself, so the pure layers below the env
(:mod:`hwp_env.dynamics`, :mod:`hwp_env.config`, :mod:`hwp_env.logs`) load without the
simulator: if Gymnasium is already imported the ids are registered now, otherwise the
moment it is. Layout and import rules: ``docs/architecture.md``.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys
from typing import Any

from hwp_env.config import ScenarioConfig, make_config
from hwp_env.errors import ConfigError, DataFormatError, HwpError, LogFormatError

__all__ = [
    "FOLLOWING_DRIVING_ID",
    "FREE_DRIVING_ID",
    "ScenarioConfig",
    "make_config",
    "register_envs",
    "HwpError",
    "ConfigError",
    "LogFormatError",
    "DataFormatError",
]

FOLLOWING_DRIVING_ID = "hwp/FollowingDriving-v0"
FREE_DRIVING_ID = "hwp/FreeDriving-v0"
_ENTRY_POINTS = {FOLLOWING_DRIVING_ID: "hwp_env.envs:FollowingDrivingEnv",
                 FREE_DRIVING_ID: "hwp_env.envs:FreeDrivingEnv"}


def register_envs() -> None:
    """Register the hwp scenarios with Gymnasium (idempotent; imports Gymnasium)."""
    from gymnasium.envs.registration import register, registry

    for env_id, entry_point in _ENTRY_POINTS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point)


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
