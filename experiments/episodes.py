"""Drive episodes of the FollowingDriving scenario and keep their logs, written atomically.

The library under the commands that log episodes (``hwp validate``, its held-out variant,
the sweeps, ``hwp compare``, the synthetic study). :func:`drive_logged_runs` drives many
pilots at once, one copy of the batched simulator each (:func:`experiments.rollout.drive_copies`),
and writes each log through :func:`hwp_env.recording.staged_files`; :func:`run_episode`
drives any policy in one Gymnasium env through :func:`hwp_env.recording.record_episode_atomically`.
A killed run never leaves a log that could be taken for complete.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

import hwp_env
from controllers import HighwayPilot
from controllers.algorithms import PilotSpec
from experiments.rollout import CopyEpisode, drive_copies, drive_episode
from hwp_env.config import ScenarioConfig, make_config
from hwp_env.errors import ConfigError
from hwp_env.logs import EPISODE_SCHEMA, EpisodeLog, load_episode, write_table
from hwp_env.recording import record_episode_atomically, staged_files

__all__ = ["LoggedRun", "drive_logged_runs", "drive_logged", "write_episode_log", "run_episode"]


@dataclass(frozen=True)
class LoggedRun:
    """One pilot run to drive and log: where, which pilot, on which scenario seed.

    Attributes:
        path: the episode log to write.
        spec: the pilot (one algorithm of the comparison).
        env_seed: the reset seed (the leader script is shared, the traffic is the seed's).
        metadata: extra log metadata (driver, algorithm, ...).
    """

    path: Path
    spec: PilotSpec
    env_seed: int
    metadata: Mapping[str, Any]


def write_episode_log(episode: CopyEpisode, path: str | Path, metadata: Mapping[str, Any]) -> EpisodeLog:
    """Write a batched copy's episode as an ``hwp.episode/1`` log, atomically; returns the log."""
    path = Path(path)
    full = episode.metadata(metadata)
    with staged_files(path) as stage:
        staged = stage.folder / path.name
        write_table(episode.frame, staged, EPISODE_SCHEMA, full)
        stage.add(staged, path)
    return EpisodeLog(path, episode.frame, full)


def drive_logged_runs(runs: Sequence[LoggedRun], config: ScenarioConfig | Mapping[str, Any] | None
                      ) -> list[tuple[CopyEpisode, EpisodeLog]]:
    """Drive every run's pilot through one episode, all as copies of one batch, and log each.

    Copy ``k`` is ``runs[k]``'s pilot alone on its seed (the pilot over arrays with one
    parameter set per copy), so a run's log does not depend on the other runs.

    Returns:
        Per run, the driven episode and its written log.
    """
    if not runs:
        return []
    cfg = make_config(config)
    pilot = HighwayPilot.from_specs([run.spec for run in runs], cfg)
    episodes = drive_copies(hwp_env.FOLLOWING_DRIVING_ID, cfg, [run.env_seed for run in runs], pilot)
    return [(episode, write_episode_log(episode, run.path, run.metadata)) for run, episode in zip(runs, episodes)]


def drive_logged(path: Path, spec: PilotSpec, config: ScenarioConfig | Mapping[str, Any] | None, env_seed: int,
                 metadata: Mapping[str, Any]) -> tuple[CopyEpisode, EpisodeLog]:
    """:func:`drive_logged_runs` of one run."""
    return drive_logged_runs([LoggedRun(Path(path), spec, int(env_seed), metadata)], config)[0]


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
