"""Drive one episode of the FollowingDriving scenario and keep its log, written atomically.

The library under the commands that log single episodes (``hwp validate``, its held-out
variant, the sweeps, ``hwp compare``, the synthetic study): each drives through
:func:`experiments.rollout.drive_episode` and records through
:func:`hwp_env.recording.record_episode_atomically`, so a killed run never leaves a log
that could be taken for complete.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym

import hwp_env
from controllers import HighwayPilot
from controllers.algorithms import PilotSpec
from experiments.rollout import EpisodeOutcome, drive_episode
from hwp_env.config import ScenarioConfig
from hwp_env.errors import ConfigError
from hwp_env.logs import EpisodeLog, load_episode
from hwp_env.recording import record_episode_atomically

__all__ = ["drive_logged", "run_episode"]


def drive_logged(path: Path, spec: PilotSpec, config: Mapping[str, Any], env_seed: int,
                 metadata: Mapping[str, Any]) -> tuple[EpisodeOutcome, EpisodeLog]:
    """Drive the pilot ``spec`` through one episode and log it atomically to ``path``.

    Returns:
        The :class:`~experiments.rollout.EpisodeOutcome` and the loaded log.
    """
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=dict(config))
    with record_episode_atomically(env, path, extra_metadata=metadata) as stage:
        pilot = HighwayPilot.from_spec(spec, stage.recorder.unwrapped.scenario_config)
        outcome = drive_episode(stage.recorder, pilot, seed=env_seed)
    return outcome, load_episode(path)


def run_episode(policy: Any, config: ScenarioConfig, seed: int, log_dir: str | Path,
                name: str = "episode") -> EpisodeLog:
    """Drive one episode with ``policy.predict`` into ``<log_dir>/<name>-0000.parquet``; returns the log.

    Raises:
        ConfigError: that log exists already (runs are never mixed or overwritten).
    """
    path = Path(log_dir) / f"{name}-0000.parquet"
    if path.exists():
        raise ConfigError(f"{path.parent} already holds {path.name}; choose an empty directory or another name")
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=config.to_dict())
    with record_episode_atomically(env, path, name_prefix=name, extra_metadata={"policy": name}) as stage:
        drive_episode(stage.recorder, policy, seed=seed)
    return load_episode(path)
