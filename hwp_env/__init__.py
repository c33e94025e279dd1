"""hwp_env: the paper's highway scenarios as Gymnasium environments on highway-env.

Importing the package registers ``hwp/FollowingDriving-v0`` and ``hwp/FreeDriving-v0``
(idempotently; the env classes are imported lazily by ``gymnasium.make``).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from hwp_env.config import ScenarioConfig, make_config
from hwp_env.errors import ConfigError, DataFormatError, HwpError, LogFormatError

__all__ = [
    "FOLLOWING_DRIVING_ID",
    "FREE_DRIVING_ID",
    "ScenarioConfig",
    "make_config",
    "HwpError",
    "ConfigError",
    "LogFormatError",
    "DataFormatError",
]

FOLLOWING_DRIVING_ID = "hwp/FollowingDriving-v0"
FREE_DRIVING_ID = "hwp/FreeDriving-v0"


def _register() -> None:
    for env_id, entry_point in (
        (FOLLOWING_DRIVING_ID, "hwp_env.envs:FollowingDrivingEnv"),
        (FREE_DRIVING_ID, "hwp_env.envs:FreeDrivingEnv"),
    ):
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point)


_register()
