"""Drive one episode with any policy that speaks stable-baselines3's ``predict`` protocol.

The one rollout loop of hwp: the main job, the validation experiment, the manual-driving
experiment and the RL comparison all drive episodes through :func:`drive_episode`, so the
rule-based pilot, the human-driver models and trained agents are evaluated alike.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

__all__ = ["EpisodeOutcome", "drive_episode"]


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
