"""``hwp reproduce``: the main job.

Until the full pipeline (manual experiment, personalization, validation) is wired in, the
main job drives one ``hwp/FollowingDriving-v0`` episode with the lane-centring IDM pilot
and writes, into ``--out`` (default ``results/``):

* ``logs/episode-0000.parquet``: the episode log (``hwp.episode/1``, docs/log-format.md);
* ``trajectory.png``: lateral offsets of leader and ego (cases shaded), gap, headway, speeds;
* ``report.md``: what was run and the headline figures.

Outputs are built in a temporary folder inside ``--out`` and moved into place at the end,
so an interrupted run never leaves half-written results behind.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np

from hwp_env.errors import ConfigError

__all__ = ["register", "reproduce"]


def reproduce(out: str | os.PathLike[str], seed: int = 0) -> Path:
    """Run the main job into ``out``; returns the report path."""
    import hwp_env
    from controllers import HighwayPilot
    from experiments.figures import plot_episode_trajectory
    from hwp_env.recording import EpisodeRecorder, load_episode
    from hwp_env.scenario import steady_following_window

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".reproduce-", dir=out))
    try:
        env = EpisodeRecorder(gym.make(hwp_env.FOLLOWING_DRIVING_ID), work / "logs",
                              extra_metadata={"policy": "HighwayPilot lane-centring"})
        pilot = HighwayPilot(scenario=env.unwrapped.scenario_config, name="lane-centring")
        obs, _ = env.reset(seed=seed)
        done, start = False, True
        while not done:
            action, _ = pilot.predict(obs, episode_start=start)
            start = False
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        env.close()
        log = load_episode(env.written_paths[0])
        data, meta = log.data, log.metadata
        cases = meta["cases"]
        plot_episode_trajectory(data, cases, work / "trajectory.png",
                                title=f"hwp/FollowingDriving-v0, lane-centring IDM pilot, seed {seed}")
        lines = [
            "# hwp reproduce",
            "",
            "Simulated run: one `hwp/FollowingDriving-v0` episode (the paper's four-stage",
            "following scenario) driven by the lane-centring IDM pilot (`HighwayPilot` with",
            "the default 1.8 s headway). The full pipeline of the paper (manual experiment,",
            "personalization, validation) replaces this job as it lands.",
            "",
            f"- seed: {seed}; steps: {meta['n_steps']}; duration: {data['time_s'].iloc[-1]:.1f} s",
            f"- cases: {len(cases)}; collisions: {int(data['collision'].any())}; "
            f"safe-boundary crossings: {int(data['safe_boundary_crossed'].sum())} samples",
            "",
            "| stage | leader speed [km/h] | steady time headway [s] | peak leader offset [m] | peak ego offset [m] |",
            "|---|---|---|---|---|",
        ]
        t = data["time_s"].to_numpy()
        for k, speed in enumerate(meta["config"]["stage_speeds_kmh"]):
            s0, s1 = steady_following_window(cases, k)
            steady = (t >= s0) & (t <= s1)
            in_cases = np.zeros_like(steady)
            for c in cases:
                if c["stage_index"] == k:
                    in_cases |= (t >= c["start_s"]) & (t <= c["end_s"])
            lines.append(
                f"| {k} | {speed:.0f} | {np.nanmean(data['time_headway_s'].to_numpy()[steady]):.2f} | "
                f"{np.nanmax(np.abs(data['leader_lateral_offset_m'].to_numpy()[in_cases])):.2f} | "
                f"{np.nanmax(np.abs(data['ego_lateral_offset_m'].to_numpy()[in_cases])):.3f} |")
        lines += ["", "![trajectory](trajectory.png)", ""]
        (work / "report.md").write_text("\n".join(lines), encoding="utf-8")
        for name in ("logs", "trajectory.png", "report.md"):
            target = out / name
            if target.is_dir():
                shutil.rmtree(target)
            os.replace(work / name, target)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out / "report.md"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("reproduce", help="run the main job (the paper's pipeline)")
    parser.add_argument("--out", default="results", help="output folder (default: results)")
    parser.add_argument("--seed", type=int, default=0)

    def run(args: argparse.Namespace) -> int:
        report = reproduce(args.out, seed=args.seed)
        print(f"wrote {report}")
        return 0

    parser.set_defaults(func=run)
