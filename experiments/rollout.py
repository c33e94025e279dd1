"""Drive one episode with any policy that speaks stable-baselines3's ``predict`` protocol.

The rollout loops of hwp: :func:`drive_episode` drives one Gymnasium env (a real-time
drive, a wrapped env, an RL agent's evaluation); :func:`drive_copies` drives one episode in
each of N copies of the batched simulator with one policy over all of them (the studies:
a whole population of drivers at once). Both go through ``predict``, so the rule-based
pilot, the human-driver models and trained agents are evaluated alike.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
from gymnasium.utils.seeding import np_random

from hwp_env.batched import BatchedScenario
from hwp_env.config import ScenarioConfig, make_config
from hwp_env.errors import ConfigError
from hwp_env.envs import HighwayScenarioEnv
from hwp_env.recording import EPISODE_SCHEMA, episode_frame, episode_metadata
from hwp_env.scenario import get_scenario

__all__ = ["EpisodeOutcome", "drive_episode", "CopyEpisode", "drive_copies"]

SCENARIO_VERSION = HighwayScenarioEnv.SCENARIO_VERSION


@dataclass(frozen=True)
class EpisodeOutcome:
    """How an episode ended.

    Attributes:
        n_steps: ``step()`` calls.
        terminated, truncated: the flags of the last step.
        last_info: the last ``info`` dict.
    """

    n_steps: int
    terminated: bool
    truncated: bool
    last_info: dict[str, Any]


def drive_episode(env: gym.Env, policy: Any, *, seed: int | None = None, deterministic: bool = True,
                  on_step: Callable[[dict[str, Any]], None] | None = None,
                  max_steps: int | None = None) -> EpisodeOutcome:
    """Reset ``env`` with ``seed`` and step it with ``policy.predict`` until the episode ends.

    Args:
        env: the environment (possibly wrapped, e.g. by an ``EpisodeRecorder``).
        policy: anything with ``predict(obs, state=None, episode_start=None,
            deterministic=True) -> (action, state)``; recurrent state is passed through.
        seed: the reset seed.
        deterministic: passed to ``predict``.
        on_step: called with every step's ``info``.
        max_steps: stop after this many steps even if the episode has not ended.
    """
    obs, info = env.reset(seed=seed)
    state, start = None, True
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        action, state = policy.predict(obs, state=state, episode_start=start, deterministic=deterministic)
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if on_step is not None:
            on_step(info)
        if max_steps is not None and steps >= max_steps:
            break
    return EpisodeOutcome(steps, bool(terminated), bool(truncated), info)


@dataclass(frozen=True)
class CopyEpisode:
    """One copy's episode of :func:`drive_copies`.

    Attributes:
        seed: the copy's reset seed.
        frame: the episode as an ``hwp.episode/1`` table (the reset row, then one row per step).
        terminated, truncated: the flags of the copy's last step.
    """

    seed: int
    frame: pd.DataFrame
    terminated: bool
    truncated: bool
    env_id: str
    config: ScenarioConfig
    cases: tuple[Any, ...]

    @property
    def n_steps(self) -> int:
        return len(self.frame) - 1

    def metadata(self, extra: Mapping[str, Any] | None = None, *, episode_index: int = 0) -> dict[str, Any]:
        """The log metadata :class:`~hwp_env.recording.EpisodeRecorder` writes for this episode."""
        return episode_metadata(dict(extra or {}), scenario_version=SCENARIO_VERSION, env_id=self.env_id,
                                seed=self.seed, config=self.config.to_dict(), episode_index=episode_index,
                                complete=self.terminated or self.truncated, terminated=self.terminated,
                                truncated=self.truncated, n_steps=self.n_steps, cases=self.cases)


def drive_copies(env_id: str, config: ScenarioConfig | Mapping[str, Any] | None, seeds: Sequence[int],
                 policy: Any, *, deterministic: bool = True, max_steps: int | None = None) -> list[CopyEpisode]:
    """One episode in each of ``len(seeds)`` copies of a scenario, all stepped together.

    Copy ``k`` is the episode of ``gymnasium.make(env_id, config=config)`` reset with
    ``seeds[k]`` and driven by row ``k`` of ``policy``'s actions, bit for bit (the batched
    simulator is the env's own core). A copy whose episode ends stops moving while the
    others go on; ``policy.predict`` always sees every row (the policy's state for a
    finished copy is never read again).

    Args:
        env_id: ``hwp/FollowingDriving-v0`` or ``hwp/FreeDriving-v0``.
        config: the scenario config shared by every copy.
        seeds: one reset seed per copy.
        policy: ``predict(obs (n, 18), state=None, episode_start=None, deterministic=True)``.
        deterministic: passed to ``predict``.
        max_steps: stop every copy after this many steps (``complete`` logs need the end).
    """
    scenario = get_scenario(env_id)
    if not seeds:
        raise ConfigError("drive_copies needs at least one seed")
    cfg = make_config(config)
    core = BatchedScenario(cfg, [np_random(int(s))[0] for s in seeds], scenario)
    core.reset()
    n = core.n
    # The episode's rows at most (the reset row, then one per action), recorded straight into
    # the log's columns in their dtypes: no per-step objects, no second copy at the end.
    rows = -(-core.max_steps // cfg.frames_per_action) + 1 if max_steps is None else max_steps + 1
    columns = {c.name: np.empty((rows, n), dtype=c.dtype) for c in EPISODE_SCHEMA.columns}
    columns["action_0"][0] = columns["action_1"][0] = columns["reward"][0] = np.nan

    def record(row: int, info: Mapping[str, np.ndarray]) -> None:
        for key, values in info.items():
            columns[key][row] = values

    obs = core.observe()
    record(0, core.info_arrays())
    active = np.ones(n, dtype=bool)
    last = np.zeros(n, dtype=np.int64)  # each copy's last recorded row
    terminated = np.zeros(n, dtype=bool)
    truncated = np.zeros(n, dtype=bool)
    row, start = 0, True
    while active.any() and row + 1 < rows:
        action, _ = policy.predict(obs, episode_start=start, deterministic=deterministic)
        start = False
        action = np.asarray(action, dtype=np.float32).reshape(n, 2)
        obs, reward, term, trunc = core.step(action, rows=active)
        row += 1
        record(row, core.info_arrays())
        columns["action_0"][row], columns["action_1"][row], columns["reward"][row] = action[:, 0], action[:, 1], reward
        last[active] = row
        terminated |= active & term
        truncated |= active & trunc
        active &= ~(term | trunc)
    cases = core.script.cases if core.script is not None else ()
    out = []
    for k, seed in enumerate(seeds):
        kept = slice(0, int(last[k]) + 1)
        frame = episode_frame({key: values[kept, k] for key, values in columns.items()})
        out.append(CopyEpisode(int(seed), frame, bool(terminated[k]), bool(truncated[k]), env_id, cfg, cases))
    return out
