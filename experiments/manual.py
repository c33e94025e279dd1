"""``hwp manual``: the paper's manual-driving experiment (section 2.2), simulated.

For every driver of a population (:mod:`experiments.population`) one FreeDriving and one
FollowingDriving episode are driven by :class:`controllers.human.HumanDriver`, with a gaze
sequence from :mod:`controllers.gaze`, through the resumable runner
(:mod:`experiments.runner`; one work unit = one driver and scenario).

Output folder (see :func:`driver_log_paths`; documented in docs/human-driver-model.md)::

    DIR/truth.json                                   hwp.profiles/1, truth under extra.truth
    DIR/manifest.json                                hwp.manifest/1, one entry per unit
    DIR/logs/driver-<id>/free.parquet                hwp.episode/1, 50 Hz
    DIR/logs/driver-<id>/free.gaze.parquet           hwp.gaze/1, 25 Hz
    DIR/logs/driver-<id>/following.parquet
    DIR/logs/driver-<id>/following.gaze.parquet

A log counts only once the manifest marks its unit complete. Same population and seed
give byte-identical files, serially or with workers.
"""

from __future__ import annotations

import argparse
import functools
import os
import shutil
import sys
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd

import hwp_env  # noqa: F401  (registers the hwp envs)
from controllers.gaze import GAZE_SAMPLE_RATE_HZ, gaze_sequence
from controllers.human import HumanDriver
from controllers.profiles import DriverProfile, load_profiles, save_profiles
from experiments.backends import RunnerOptions, make_backend
from experiments.cli_options import add_runner_options, runner_options
from experiments.population import (
    gaze_params,
    human_params,
    make_population,
    parse_population,
)
from experiments.rollout import drive_episode
from experiments.runner import RunReport, UnitResult, WorkUnit, output_lock, run_units
from hwp_env.config import make_config
from hwp_env.errors import ConfigError, HwpError
from hwp_env.recording import (
    GAZE_SCHEMA,
    EpisodeRecorder,
    load_episode,
    load_table,
    write_table,
)

__all__ = [
    "SCENARIO_ENV_IDS",
    "ALGORITHM",
    "TRUTH_FILE",
    "MANIFEST_FILE",
    "LOGS_DIR",
    "driver_log_paths",
    "manual_units",
    "run_manual_experiment",
    "register",
]

#: Scenario name -> registered env, in the order a driver runs them (paper section 2.2).
SCENARIO_ENV_IDS: dict[str, str] = {"free": "hwp/FreeDriving-v0", "following": "hwp/FollowingDriving-v0"}
#: The algorithm name of the work units: a human drives.
ALGORITHM = "human"
TRUTH_FILE = "truth.json"
MANIFEST_FILE = "manifest.json"
LOGS_DIR = "logs"


def driver_log_paths(out_dir: str | os.PathLike[str], driver_id: str) -> dict[str, Path]:
    """Where ``hwp manual`` writes a driver's logs.

    Returns:
        ``{"free", "free_gaze", "following", "following_gaze"}`` -> path.
    """
    folder = Path(out_dir) / LOGS_DIR / f"driver-{driver_id}"
    paths: dict[str, Path] = {}
    for scenario in SCENARIO_ENV_IDS:
        paths[scenario] = folder / f"{scenario}.parquet"
        paths[f"{scenario}_gaze"] = folder / f"{scenario}.gaze.parquet"
    return paths


def manual_units(profiles: Sequence[DriverProfile], seed: int) -> list[WorkUnit]:
    """One unit per driver and scenario, drivers in population order."""
    return [WorkUnit(p.driver_id, i, scenario, ALGORITHM, seed)
            for i, p in enumerate(profiles) for scenario in SCENARIO_ENV_IDS]


def _relative(path: Path, out_dir: Path) -> str:
    return path.relative_to(out_dir).as_posix()


def execute_manual_unit(unit: WorkUnit, out_dir: Path, *, truth: Mapping[str, DriverProfile],
                        configs: Mapping[str, Mapping[str, Any]]) -> UnitResult:
    """Drives one episode and writes its episode and gaze logs (the runner's ``execute``).

    Everything is written into a fresh hidden folder next to the logs and renamed into
    place at the end, so a killed unit leaves only a ``.tmp-*`` folder (removed by the
    next attempt) and never a log the manifest would take for complete.
    """
    profile = truth[unit.driver_id]
    scenario = unit.scenario
    paths = driver_log_paths(out_dir, unit.driver_id)
    folder = paths[scenario].parent
    folder.mkdir(parents=True, exist_ok=True)
    for stale in folder.glob(f".tmp-{scenario}-*"):
        shutil.rmtree(stale, ignore_errors=True)
    env_seq, driver_seq, gaze_seq = unit.seed_sequence().spawn(3)
    env_seed = int(env_seq.generate_state(1)[0])
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{scenario}-", dir=folder))
    env = gym.make(SCENARIO_ENV_IDS[scenario], config=dict(configs.get(scenario, {})))
    recorder = EpisodeRecorder(env, tmp, name_prefix=scenario,
                               extra_metadata={"driver_id": unit.driver_id, "scenario": scenario})
    cfg = env.unwrapped.scenario_config
    driver = HumanDriver(human_params(profile), cfg, random_state=np.random.default_rng(driver_seq))
    try:
        flags = {"crossed": 0, "collision": False}

        def count(info: Mapping[str, Any]) -> None:
            flags["crossed"] += bool(info["safe_boundary_crossed"])
            flags["collision"] = flags["collision"] or bool(info["collision"])

        outcome = drive_episode(recorder, driver, seed=env_seed, on_step=count)
        steps, terminated = outcome.n_steps, outcome.terminated
        crossed, collision = flags["crossed"], flags["collision"]
        trials = driver.trial_log()
    finally:
        recorder.close()
    if len(recorder.written_paths) != 1:
        raise HwpError(f"driver {unit.driver_id} {scenario}: the recorder wrote {len(recorder.written_paths)} "
                       "episode logs instead of one")
    duration_s = steps * cfg.simulation_dt_s * cfg.frames_per_action
    time_s, aoi = gaze_sequence(gaze_params(profile), scenario, duration_s, np.random.default_rng(gaze_seq))
    gaze_tmp = tmp / "gaze.parquet"
    write_table(pd.DataFrame({"time_s": time_s, "aoi": aoi}), gaze_tmp, GAZE_SCHEMA,
                {"driver_id": unit.driver_id, "scenario": scenario, "sample_rate_hz": GAZE_SAMPLE_RATE_HZ,
                 "episode_file": paths[scenario].name})
    os.replace(gaze_tmp, paths[f"{scenario}_gaze"])
    os.replace(recorder.written_paths[0], paths[scenario])
    shutil.rmtree(tmp, ignore_errors=True)
    summary = {"env_seed": env_seed, "n_steps": steps, "terminated": bool(terminated),
               "collision": collision, "safe_boundary_crossed_fraction": round(crossed / max(steps, 1), 6),
               "gaze_samples": int(time_s.size),
               "trials": [{k: round(v, 6) for k, v in t.items()} for t in trials]}
    return UnitResult(files=(_relative(paths[scenario], out_dir), _relative(paths[f"{scenario}_gaze"], out_dir)),
                      summary=summary)


def verify_manual_unit(unit: WorkUnit, out_dir: Path, files: Sequence[str]) -> bool:
    """Whether a unit's logs load and are complete (the runner's ``verify``)."""
    paths = driver_log_paths(out_dir, unit.driver_id)
    episode = load_episode(paths[unit.scenario])
    load_table(paths[f"{unit.scenario}_gaze"], GAZE_SCHEMA)
    return bool(episode.metadata.get("complete")) and episode.metadata.get("driver_id") == unit.driver_id


@dataclass
class ManualRunReport:
    """Outcome of :func:`run_manual_experiment`.

    Attributes:
        out_dir: The output folder.
        truth_path: ``truth.json``.
        profiles: The truth profiles, in driver order.
        run: The runner's report (executed, skipped and failed units).
    """

    out_dir: Path
    truth_path: Path
    profiles: list[DriverProfile]
    run: RunReport


def _check_configs(configs: Mapping[str, Mapping[str, Any]] | None) -> dict[str, dict[str, Any]]:
    configs = dict(configs or {})
    unknown = sorted(set(configs) - set(SCENARIO_ENV_IDS))
    if unknown:
        raise ConfigError(f"scenario_configs key {unknown[0]!r} is not a scenario; use {sorted(SCENARIO_ENV_IDS)}")
    checked = {}
    for scenario, overrides in configs.items():
        config = make_config(overrides)  # validates, names a bad key
        if config.action_mode != "control":
            raise ConfigError(f"scenario_configs[{scenario!r}]: a human steers; action_mode must be 'control'")
        checked[scenario] = dict(overrides)
    return checked


def run_manual_experiment(out_dir: str | os.PathLike[str], population: str = "table2", seed: int = 0, *,
                          workers: int = 1, progress: bool = True,
                          scenario_configs: Mapping[str, Mapping[str, Any]] | None = None,
                          max_drivers: int | None = None,
                          options: RunnerOptions | None = None) -> ManualRunReport:
    """Runs (or resumes) the simulated manual-driving experiment.

    Args:
        out_dir: Output folder (layout in the module docstring).
        population: ``"table2"`` or ``"random:N"``.
        seed: Base seed (drivers, traffic, noise and gaze all derive from it).
        workers: Worker processes (local backend; ignored when ``options`` is given).
        progress: Show a progress bar (on a terminal).
        scenario_configs: Optional ``{"free" | "following": {ScenarioConfig field: value}}``
            overrides (e.g. a shorter FreeDriving ``duration_s``).
        max_drivers: Only the first this many drivers of the population (quick runs).
        options: Backend, workers and Ray address (:class:`~experiments.backends.RunnerOptions`).

    Returns:
        A :class:`ManualRunReport`.

    Raises:
        ConfigError: Bad population, seed or config, or ``out_dir`` holds another run.
        OutputLockedError: Another run is writing into ``out_dir``.
    """
    parse_population(population)
    configs = _check_configs(scenario_configs)
    options = options if options is not None else RunnerOptions(workers=workers)
    make_backend(options)  # a missing Ray is reported before anything is written
    profiles = make_population(population, seed)
    if max_drivers is not None:
        if isinstance(max_drivers, bool) or not isinstance(max_drivers, int) or max_drivers < 2:
            raise ConfigError(f"max_drivers = {max_drivers!r} must be an integer >= 2 (or None)")
        profiles = profiles[:max_drivers]
    with output_lock(out_dir) as out:
        return _run_locked(out, population, seed, configs, profiles, max_drivers, options, progress)


def _run_locked(out: Path, population: str, seed: int, configs: dict[str, dict[str, Any]],
                profiles: list[DriverProfile], max_drivers: int | None, options: RunnerOptions,
                progress: bool) -> ManualRunReport:
    truth_path = out / TRUTH_FILE
    if truth_path.exists():
        try:
            existing = load_profiles(truth_path)
        except HwpError:
            existing = None  # damaged: rewritten below (it is derived from population and seed)
        if existing is not None and existing != profiles:
            raise ConfigError(f"{truth_path} holds another population; rerun with the same --population and "
                              "--seed to resume, or choose another --out")
    save_profiles(profiles, truth_path)
    run_info = {"experiment": "manual", "population": population, "seed": seed,
                "scenario_configs": configs, "algorithm": ALGORITHM}
    if max_drivers is not None:
        run_info["max_drivers"] = max_drivers
    execute = functools.partial(execute_manual_unit, truth={p.driver_id: p for p in profiles}, configs=configs)
    report = run_units(manual_units(profiles, seed), execute, out, run_info=run_info, options=options,
                       verify=verify_manual_unit, progress=progress, description="hwp manual",
                       manifest_name=MANIFEST_FILE)
    return ManualRunReport(out_dir=out, truth_path=truth_path, profiles=profiles, run=report)


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} must be >= 0")
    return value


def _main(args: argparse.Namespace) -> int:
    report = run_manual_experiment(args.out, args.population, args.seed, options=runner_options(args),
                                   progress=not args.no_progress)
    run = report.run
    print(f"hwp manual: {len(report.profiles)} drivers, {len(run.executed)} episodes run, "
          f"{len(run.skipped)} already complete; truth {report.truth_path}, manifest {run.manifest_path}")
    print(f"hwp manual: {run.summary_line()}")
    for key, error in run.failed.items():
        print(f"hwp manual: unit {key} failed: {error}", file=sys.stderr)
    return 0 if run.ok else 1


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "manual", help="simulate the manual-driving experiment (human drivers with known truth)",
        description="Drive one FreeDriving and one FollowingDriving episode per simulated driver; write the "
                    "50 Hz driving logs, 25 Hz gaze logs, truth.json and manifest.json. Rerunning into the same "
                    "folder resumes.")
    parser.add_argument("--population", default="table2", help="'table2' (the paper's 16 drivers) or 'random:N'")
    parser.add_argument("--seed", type=_non_negative_int, default=0, help="base seed (default 0)")
    parser.add_argument("--out", required=True, help="output folder")
    add_runner_options(parser)
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.set_defaults(func=_main)


