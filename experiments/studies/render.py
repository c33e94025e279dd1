"""``hwp render --out FILE.gif``: a short animation of an episode, the leader highlighted.

The ego is driven by the lane-centring :class:`~controllers.pilot.HighwayPilot` (or the
pilot of a Table 2 driver with ``--driver`` and ``--algorithm``); frames come from
``render_mode="rgb_array"``, which works headless (do not set ``SDL_VIDEODRIVER=dummy``:
highway-env then disables its viewer and the frames are blank).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import gymnasium as gym
import numpy as np

from experiments.cli.options import FORCE_FLAG, add_force_option, integer, add_seed_option
from hwp_env.errors import ConfigError
from hwp_env.io import atomic_path, check_output
import hwp_env  # noqa: F401  (registers the hwp envs)
from controllers import HighwayPilot, comparison_algorithms, table2_profiles
from controllers.profiles import get_profile

__all__ = ["register", "render_episode"]


def render_episode(out: str | os.PathLike[str], *, env_id: str = "hwp/FollowingDriving-v0",
                   seed: int = 0, start_s: float = 43.0, seconds: float = 20.0, fps: int = 10,
                   driver: str | None = None, algorithm: str = "P", force: bool = False) -> Path:
    """Write a GIF of ``seconds`` of an episode starting at ``start_s``; returns its path."""
    import imageio.v2 as imageio

    out = Path(out)
    if out.suffix.lower() != ".gif":
        raise ConfigError(f"--out {out} must end in .gif")
    if seconds <= 0 or start_s < 0 or fps <= 0:
        raise ConfigError("--seconds and --fps must be positive and --start-s non-negative")
    check_output(out, force=force, force_flag=FORCE_FLAG)
    env = gym.make(env_id, render_mode="rgb_array")
    cfg = env.unwrapped.scenario_config
    if driver is None:
        pilot = HighwayPilot(scenario=cfg, name="lane-centring")
    else:
        spec = comparison_algorithms(get_profile(table2_profiles(), driver))[algorithm]
        pilot = HighwayPilot.from_spec(spec, cfg)
    obs, _ = env.reset(seed=seed)
    every = max(1, int(round(cfg.policy_frequency_hz / fps)))
    first = int(round(start_s * cfg.policy_frequency_hz))
    last = first + int(round(seconds * cfg.policy_frequency_hz))
    frames = []
    start = True
    for step in range(last):
        if step >= first and (step - first) % every == 0:
            frames.append(np.asarray(env.render()))
        action, _ = pilot.predict(obs, episode_start=start)
        start = False
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    env.close()
    if not frames:
        raise ConfigError(f"--start-s {start_s} is after the end of the episode")
    with atomic_path(out, suffix=".gif") as tmp:
        imageio.mimsave(tmp, frames, duration=1000.0 / fps, loop=0)
    return out


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("render", help="write a GIF animation of an episode")
    parser.add_argument("--out", required=True, help="output .gif file")
    parser.add_argument("--env", default="following", choices=("following", "free"))
    add_seed_option(parser, "scenario seed")
    parser.add_argument("--start-s", type=float, default=43.0,
                        help="episode time of the first frame [s] (default 43: just before the first offset)")
    parser.add_argument("--seconds", type=float, default=20.0, help="animation length [s]")
    parser.add_argument("--fps", type=integer(1), default=10)
    parser.add_argument("--driver", default=None, help="a Table 2 driver id (default: lane centring)")
    parser.add_argument("--algorithm", default="P", choices=("P", "C1", "C2"))
    add_force_option(parser, "an existing GIF at --out")

    def run(args: argparse.Namespace) -> int:
        env_id = "hwp/FollowingDriving-v0" if args.env == "following" else "hwp/FreeDriving-v0"
        path = render_episode(args.out, env_id=env_id, seed=args.seed, start_s=args.start_s,
                              seconds=args.seconds, fps=args.fps, driver=args.driver,
                              algorithm=args.algorithm, force=args.force)
        print(f"wrote {path}")
        return 0

    parser.set_defaults(func=run)
