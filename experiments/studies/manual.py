"""``hwp manual``: the paper's manual-driving experiment (section 2.2), simulated.

For every driver of a population (:mod:`experiments.studies.population`) one FreeDriving
and one FollowingDriving episode driven by the driver's human model
(:func:`experiments.studies.population.human_driver`: Eq. 5 or a model that is not Eq. 5),
with a gaze sequence from :mod:`controllers.gaze` drawn before the drive (the
intermittent model steers by it), as units of the resumable runner. Writes
``truth.json``, the manifest and per driver ``logs/driver-<id>/{free,following}.parquet``
with their ``.gaze.parquet`` (:func:`driver_log_paths`); with ``sessions > 1`` one such
folder per session (``session-a/``, ``session-b/``, ...: the same drivers, independent
seeds; sessions b, c, ... on a leader script of their own, :func:`session_script`, unless
``same_script``). :func:`replicate_drive` drives a logged driver again on the same
scenario realisation. Same arguments give byte-identical files, serially or with
workers. Layout: ``docs/human-driver-model.md``.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controllers.gaze import GAZE_SAMPLE_RATE_HZ, gaze_sequence
from controllers.profiles import DriverProfile, load_profiles, save_profiles
from experiments.runner import MANIFEST_SCHEMA, RunnerOptions, make_backend
from experiments.cli.options import add_runner_options, integer, runner_options, add_seed_option
from experiments.studies.population import (
    NOISE_LEVELS,
    POPULATION_MODELS,
    check_human_model,
    check_noise,
    gaze_params,
    human_drivers,
    human_model_of,
    make_population,
    parse_population,
)
from experiments.rollout import drive_copies
from experiments.runner import DEFAULT_CHUNK_SIZE, RunReport, UnitResult, WorkUnit, output_lock, run_units
from hwp_env.config import ScenarioConfig, make_config
from hwp_env.checks import check_known_keys
from hwp_env.errors import ConfigError, HwpError
from hwp_env.io import OwnManifest, check_output, check_output_file
from hwp_env.logs import GAZE_SCHEMA, load_episode, load_table, write_table
from hwp_env.recording import EPISODE_SCHEMA, staged_files
from hwp_env.scenario import draw_leader_script, get_scenario
from hwp_env.messages import plural

__all__ = [
    "SCENARIO_ENV_IDS",
    "ALGORITHM",
    "TRUTH_FILE",
    "MANIFEST_FILE",
    "LOGS_DIR",
    "SESSION_PREFIX",
    "MAX_SESSIONS",
    "driver_log_paths",
    "gaze_log_path",
    "session_name",
    "session_folder",
    "session_seeds",
    "session_script",
    "SCRIPT_KEYS",
    "manual_units",
    "execute_manual_units",
    "run_manual_experiment",
    "replicate_drive",
    "replicate_drives",
    "register",
]

#: Scenario name -> registered env, in the order a driver runs them (paper section 2.2).
SCENARIO_ENV_IDS: dict[str, str] = {"free": "hwp/FreeDriving-v0", "following": "hwp/FollowingDriving-v0"}
#: The algorithm name of the work units: a human drives.
ALGORITHM = "human"
TRUTH_FILE = "truth.json"
MANIFEST_FILE = "manifest.json"
LOGS_DIR = "logs"
#: Session ``k`` of a multi-session run lives in ``<out>/session-<letter k>``.
SESSION_PREFIX = "session-"
#: At most this many sessions (``a`` to ``z``).
MAX_SESSIONS = 26
#: Spawn-key offset of the seeds of sessions b, c, ... (session a uses the unit's own seeds).
_SESSION_SPAWN_KEY = 1000
#: Spawn-key offset of the generator that draws the leader script of sessions b, c, ...
_SCRIPT_SPAWN_KEY = 2000
#: The FollowingDriving config keys a drawn leader script sets (:func:`session_script`).
SCRIPT_KEYS = ("offset_magnitudes_m", "offset_signs", "offset_holds_s")


def driver_log_paths(out_dir: str | os.PathLike[str], driver_id: str) -> dict[str, Path]:
    """Where ``hwp manual`` writes a driver's logs (in a single-session folder or one session's).

    Returns:
        ``{"free", "free_gaze", "following", "following_gaze"}`` -> path.
    """
    folder = Path(out_dir) / LOGS_DIR / f"driver-{driver_id}"
    paths: dict[str, Path] = {}
    for scenario in SCENARIO_ENV_IDS:
        paths[scenario] = folder / f"{scenario}.parquet"
        paths[f"{scenario}_gaze"] = gaze_log_path(paths[scenario])
    return paths


def gaze_log_path(episode_path: str | os.PathLike[str]) -> Path:
    """The gaze log next to an episode log: ``X/name.parquet`` -> ``X/name.gaze.parquet``."""
    path = Path(episode_path)
    stem = path.name[: -len(".parquet")] if path.name.endswith(".parquet") else path.name
    return path.with_name(f"{stem}.gaze.parquet")


def session_name(session: int) -> str:
    """The name of session ``session``: 0 -> ``"a"``, 1 -> ``"b"``, ..."""
    if isinstance(session, bool) or not isinstance(session, int) or not 0 <= session < MAX_SESSIONS:
        raise ConfigError(f"session = {session!r} must be an integer in [0, {MAX_SESSIONS - 1}]")
    return chr(ord("a") + session)


def session_folder(out_dir: str | os.PathLike[str], session: int) -> Path:
    """The folder of session ``session`` (0 -> ``session-a``) of a multi-session run."""
    return Path(out_dir) / f"{SESSION_PREFIX}{session_name(session)}"


def session_seeds(unit: WorkUnit, session: int = 0) -> tuple[np.random.SeedSequence, ...]:
    """``(env, driver, gaze)`` seed sequences of a unit in a session.

    Session 0 (``a``, and every single-session run) uses the unit's own seeds; session
    ``k > 0`` a sibling sequence of the same entropy under spawn key ``1000 + k``, so its
    traffic, wander, perception noise and gaze are independent of session 0's and of the
    worker that runs it.
    """
    base = unit.seed_sequence()
    if session:
        base = np.random.SeedSequence(base.entropy, spawn_key=(_SESSION_SPAWN_KEY + session,))
    return tuple(base.spawn(3))


def session_script(following: Mapping[str, Any], seed: int, session: int) -> dict[str, list[Any]]:
    """The leader script of session ``session`` (>= 1) of a run with base seed ``seed``.

    :func:`~hwp_env.scenario.draw_leader_script` around the run's FollowingDriving config
    ``following`` (overrides), on a generator seeded by ``seed`` under spawn key
    ``2000 + session``: a pure function of (config, seed, session), one script for every
    driver of the session (one second protocol for all participants), so a resumed run
    draws it again.

    Returns:
        The :data:`SCRIPT_KEYS` overrides, as lists (what the session's logs and manifest hold).
    """
    if isinstance(session, bool) or not isinstance(session, int) or not 1 <= session < MAX_SESSIONS:
        raise ConfigError(f"session = {session!r} must be an integer in [1, {MAX_SESSIONS - 1}] (session a keeps "
                          "the run's script)")
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_SCRIPT_SPAWN_KEY + session,)))
    drawn = draw_leader_script(make_config(following), rng)
    return {key: list(getattr(drawn, key)) for key in SCRIPT_KEYS}


def manual_units(profiles: Sequence[DriverProfile], seed: int) -> list[WorkUnit]:
    """One unit per driver and scenario, drivers in population order."""
    return [WorkUnit(p.driver_id, i, scenario, ALGORITHM, seed)
            for i, p in enumerate(profiles) for scenario in SCENARIO_ENV_IDS]


def _relative(path: Path, out_dir: Path) -> str:
    return path.relative_to(out_dir).as_posix()


@dataclass(frozen=True)
class _Drive:
    """What one written drive reports: the manifest summary's facts."""

    env_seed: int
    n_steps: int
    terminated: bool
    collision: bool
    crossed_fraction: float
    gaze_samples: int
    trials: list[dict[str, float]]


@dataclass(frozen=True)
class _DriveJob:
    """One drive of a chunk: who, on which seeds, into which files."""

    profile: DriverProfile
    env_seed: int
    driver_seq: np.random.SeedSequence
    gaze_seq: np.random.SeedSequence
    episode_path: Path
    gaze_path: Path
    extra_metadata: Mapping[str, Any]


def _drive_and_write(jobs: Sequence[_DriveJob], scenario: str, config: Mapping[str, Any]) -> list[_Drive]:
    """Drives the jobs' episodes together (one batched simulation) and writes their logs atomically.

    Each driver's gaze is drawn first, over the whole planned episode, and given to the
    driver (the intermittent model steers by it); the gaze log holds the samples of the
    time actually driven. A driver's two logs are written into a fresh hidden folder next
    to them and renamed into place, so a killed run leaves only ``.tmp-*`` folders (removed
    by the next attempt) and never a log that could be taken for complete. Copy ``k``'s
    logs are those of driving the job alone (its own seeds only).
    """
    cfg = make_config(config)
    script_s = get_scenario(SCENARIO_ENV_IDS[scenario]).episode_duration_s(cfg)
    planned_s = int(round(script_s / cfg.policy_dt_s)) * cfg.simulation_dt_s * cfg.frames_per_action
    gazes = [gaze_sequence(gaze_params(job.profile), scenario, planned_s, np.random.default_rng(job.gaze_seq))
             for job in jobs]
    policy = human_drivers([job.profile for job in jobs], cfg,
                           [np.random.default_rng(job.driver_seq) for job in jobs], gazes)
    episodes = drive_copies(SCENARIO_ENV_IDS[scenario], cfg, [job.env_seed for job in jobs], policy)
    out = []
    for k, (job, episode, (time_s, aoi)) in enumerate(zip(jobs, episodes, gazes)):
        steps = episode.n_steps
        duration_s = steps * cfg.simulation_dt_s * cfg.frames_per_action
        # The samples gaze_sequence(duration_s) would have: the gaze of the time driven.
        kept = int(math.floor(duration_s * GAZE_SAMPLE_RATE_HZ + 1e-9)) + 1
        time_s, aoi = time_s[:kept], aoi[:kept]
        gaze_metadata = {"driver_id": job.profile.driver_id, "scenario": scenario,
                         "sample_rate_hz": GAZE_SAMPLE_RATE_HZ, "episode_file": job.episode_path.name}
        gaze_metadata.update({k: v for k, v in job.extra_metadata.items() if k not in gaze_metadata})
        with staged_files(job.episode_path) as stage:
            episode_tmp, gaze_tmp = stage.folder / "episode.parquet", stage.folder / "gaze.parquet"
            write_table(episode.frame, episode_tmp, EPISODE_SCHEMA, episode.metadata(job.extra_metadata))
            write_table(pd.DataFrame({"time_s": time_s, "aoi": aoi}), gaze_tmp, GAZE_SCHEMA, gaze_metadata)
            stage.add(gaze_tmp, job.gaze_path)
            stage.add(episode_tmp, job.episode_path)
        frame = episode.frame
        crossed = int(frame["safe_boundary_crossed"].to_numpy()[1:].sum())
        out.append(_Drive(env_seed=job.env_seed, n_steps=steps, terminated=episode.terminated,
                          collision=bool(frame["collision"].to_numpy()[1:].any()),
                          crossed_fraction=round(crossed / max(steps, 1), 6), gaze_samples=int(time_s.size),
                          trials=[{k: round(v, 6) for k, v in t.items()} for t in policy.trial_log(k)]))
    return out


def _log_metadata(profile: DriverProfile, scenario: str, session: str | None) -> dict[str, Any]:
    """Extra metadata of a log. The default run (Eq. 5, one session) writes only the driver
    and scenario, so its logs stay byte-identical to those of earlier versions; every other
    run adds the driver's ``human_model`` and, with sessions, the ``session``."""
    metadata: dict[str, Any] = {"driver_id": profile.driver_id, "scenario": scenario}
    model = human_model_of(profile)
    if model != "eq5" or session is not None:
        metadata["human_model"] = model
    if session is not None:
        metadata["session"] = session
    return metadata


def execute_manual_units(units: Sequence[WorkUnit], out_dir: Path, *, truth: Mapping[str, DriverProfile],
                         configs: Mapping[str, Mapping[str, Any]], session: int | None = None) -> list[UnitResult]:
    """Drives the units' episodes (one scenario) together and writes their logs (the runner's ``execute_chunk``).

    Args:
        units: Units of one scenario (driver, scenario, seed); each derives everything from its own seed.
        out_dir: The (session's) output folder.
        truth: Truth profiles by driver id.
        configs: Scenario config overrides by scenario.
        session: Index of the session of a multi-session run (``None``: single session).
    """
    scenarios = {unit.scenario for unit in units}
    if len(scenarios) != 1:
        raise ConfigError(f"a chunk of manual units drives one scenario, got {sorted(scenarios)}")
    scenario = scenarios.pop()
    name = None if session is None else session_name(session)
    jobs = []
    for unit in units:
        profile = truth[unit.driver_id]
        paths = driver_log_paths(out_dir, unit.driver_id)
        env_seq, driver_seq, gaze_seq = session_seeds(unit, session or 0)
        jobs.append(_DriveJob(profile, int(env_seq.generate_state(1)[0]), driver_seq, gaze_seq, paths[scenario],
                              paths[f"{scenario}_gaze"], _log_metadata(profile, scenario, name)))
    results = []
    for job, drive in zip(jobs, _drive_and_write(jobs, scenario, configs.get(scenario, {}))):
        summary = {"env_seed": drive.env_seed, "n_steps": drive.n_steps, "terminated": drive.terminated,
                   "collision": drive.collision, "safe_boundary_crossed_fraction": drive.crossed_fraction,
                   "gaze_samples": drive.gaze_samples, "trials": drive.trials}
        results.append(UnitResult(files=(_relative(job.episode_path, out_dir), _relative(job.gaze_path, out_dir)),
                                  summary=summary))
    return results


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
        truth_path: ``truth.json`` (of session a in a multi-session run).
        profiles: The truth profiles, in driver order.
        run: The runner's report (executed, skipped and failed units; of the last session
            in a multi-session run).
        sessions: Session name (``"a"``, ``"b"``, ...) -> that session's report; empty for a
            single-session run.
    """

    out_dir: Path
    truth_path: Path
    profiles: list[DriverProfile]
    run: RunReport
    sessions: dict[str, ManualRunReport] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """No unit failed (in any session)."""
        reports = self.sessions.values() if self.sessions else (self,)
        return all(r.run.ok for r in reports)


def _check_configs(configs: Mapping[str, Mapping[str, Any]] | None) -> dict[str, dict[str, Any]]:
    configs = dict(configs or {})
    check_known_keys(configs, tuple(SCENARIO_ENV_IDS), "scenario in scenario_configs")
    checked = {}
    for scenario, overrides in configs.items():
        config = make_config(overrides)  # validates, names a bad key
        if config.action_mode != "control":
            raise ConfigError(f"scenario_configs[{scenario!r}]: a human steers; action_mode must be 'control'")
        checked[scenario] = dict(overrides)
    return checked


def run_manual_experiment(out_dir: str | os.PathLike[str], population: str = "table2", seed: int = 0, *,
                          human_model: str = "eq5", noise: str = "literature", sessions: int = 1,
                          same_script: bool = False,
                          workers: int = 1, progress: bool = True,
                          scenario_configs: Mapping[str, Mapping[str, Any]] | None = None,
                          max_drivers: int | None = None,
                          options: RunnerOptions | None = None,
                          chunk_size: int = DEFAULT_CHUNK_SIZE) -> ManualRunReport:
    """Runs (or resumes) the simulated manual-driving experiment.

    Args:
        out_dir: Output folder (layout in the module docstring).
        population: ``"table2"``, ``"random:N"``, ``"null:N"`` or ``"uniform:N"``.
        seed: Base seed (drivers, traffic, noise and gaze all derive from it).
        human_model: The drivers' lateral model, one of
            :data:`~experiments.studies.population.POPULATION_MODELS` (default ``"eq5"``,
            the paper-analog population).
        noise: Sizes of the drivers' imperfections, one of
            :data:`~experiments.studies.population.NOISE_LEVELS` (default ``"literature"``).
        sessions: Drives per driver and scenario, each with independent seeds; 1 writes
            into ``out_dir``, more into ``out_dir/session-a``, ``session-b``, ... (each a
            complete folder with the same ``truth.json``). Session a drives the run's
            FollowingDriving script, sessions b, c, ... each a script of their own
            (:func:`session_script`, in their logs' config and their manifest's
            ``leader_script``).
        same_script: Drive every session on session a's script (only new noise and
            traffic in b, c, ...); recorded as ``same_script`` in every session's manifest.
        workers: Worker processes (local backend; ignored when ``options`` is given).
        progress: Show a progress bar (on a terminal).
        scenario_configs: Optional ``{"free" | "following": {ScenarioConfig field: value}}``
            overrides (e.g. a shorter FreeDriving ``duration_s``).
        max_drivers: Only the first this many drivers of the population (quick runs).
        options: Backend, workers and Ray address (:class:`~experiments.runner.backends.RunnerOptions`).
        chunk_size: Drivers driven together in one batched simulation (a runner unit); the
            logs do not depend on it (each driver draws only from its own seeds).

    Returns:
        A :class:`ManualRunReport`.

    Raises:
        ConfigError: Bad population, seed, model, sessions or config, or ``out_dir`` holds
            another run.
        OutputLockedError: Another run is writing into ``out_dir``.
    """
    parse_population(population)
    check_human_model(human_model)
    check_noise(noise)
    if isinstance(sessions, bool) or not isinstance(sessions, int) or not 1 <= sessions <= MAX_SESSIONS:
        raise ConfigError(f"sessions = {sessions!r} must be an integer in [1, {MAX_SESSIONS}]")
    if not isinstance(same_script, bool):
        raise ConfigError(f"same_script = {same_script!r} must be True or False")
    configs = _check_configs(scenario_configs)
    options = options if options is not None else RunnerOptions(workers=workers)
    make_backend(options)  # a missing Ray is reported before anything is written
    profiles = make_population(population, seed, human_model, noise)
    if max_drivers is not None:
        if isinstance(max_drivers, bool) or not isinstance(max_drivers, int) or max_drivers < 2:
            raise ConfigError(f"max_drivers = {max_drivers!r} must be an integer >= 2 (or None)")
        profiles = profiles[:max_drivers]
    run_info: dict[str, Any] = {"experiment": "manual", "population": population, "seed": seed,
                                "scenario_configs": configs, "algorithm": ALGORITHM}
    if human_model != "eq5":
        run_info["human_model"] = human_model
    run_info["noise"] = noise
    if max_drivers is not None:
        run_info["max_drivers"] = max_drivers
    with output_lock(out_dir) as out:
        _check_layout(out, sessions)
        if sessions == 1:
            return _run_locked(out, run_info, configs, profiles, None, options, progress, chunk_size)
        reports = {}
        for k in range(sessions):
            name = session_name(k)
            info = {**run_info, "sessions": sessions, "session": name}
            session_configs = configs
            if same_script:
                info["same_script"] = True  # so a rerun without --same-script is refused, and vice versa
            elif k:
                script = session_script(configs.get("following", {}), seed, k)
                session_configs = {**configs, "following": {**configs.get("following", {}), **script}}
                info["leader_script"] = script
            with output_lock(session_folder(out, k)) as session_out:
                reports[name] = _run_locked(session_out, info, session_configs, profiles, k, options, progress,
                                            chunk_size)
        last = reports[name]
        return ManualRunReport(out_dir=out, truth_path=reports["a"].truth_path, profiles=profiles, run=last.run,
                               sessions=reports)


def _check_layout(out: Path, sessions: int) -> None:
    """Refuse to mix a single-session folder and a multi-session one."""
    multi = sorted(p.name for p in out.glob(f"{SESSION_PREFIX}*") if p.is_dir())
    single = [name for name in (TRUTH_FILE, MANIFEST_FILE, LOGS_DIR) if (out / name).exists()]
    if sessions == 1 and multi:
        raise ConfigError(f"{out} holds a multi-session run ({', '.join(multi)}); rerun with the same --sessions "
                          "to resume, or choose another --out")
    if sessions > 1 and single:
        raise ConfigError(f"{out} holds a single-session run ({', '.join(single)}); rerun with --sessions 1 to "
                          "resume, or choose another --out")
    extra = [name for name in multi if name > session_folder(out, sessions - 1).name]
    if extra:
        raise ConfigError(f"{out} holds more sessions ({', '.join(multi)}) than --sessions {sessions}; rerun with "
                          "the same --sessions to resume, or choose another --out")


def _run_locked(out: Path, run_info: Mapping[str, Any], configs: dict[str, dict[str, Any]],
                profiles: list[DriverProfile], session: int | None, options: RunnerOptions,
                progress: bool, chunk_size: int) -> ManualRunReport:
    truth_path = out / TRUTH_FILE
    if truth_path.exists():
        try:
            existing = load_profiles(truth_path)
        except HwpError:
            existing = None  # damaged: rewritten below (it is derived from population and seed)
        if existing is not None and existing != profiles:
            raise ConfigError(f"{truth_path} holds another population; rerun with the same --population, "
                              "--seed, --human-model and --noise to resume, or choose another --out")
    execute = functools.partial(execute_manual_units, truth={p.driver_id: p for p in profiles}, configs=configs,
                                session=session)
    description = "hwp manual" if session is None else f"hwp manual, session {run_info['session']}"
    report = run_units(manual_units(profiles, int(run_info["seed"])), None, out, run_info=run_info,
                       options=options, verify=verify_manual_unit, progress=progress, description=description,
                       manifest_name=MANIFEST_FILE, execute_chunk=execute, chunk_size=chunk_size)
    # After the manifest: the folder's first file is the one that names it a manual run.
    save_profiles(profiles, truth_path)
    return ManualRunReport(out_dir=out, truth_path=truth_path, profiles=profiles, run=report)


def replicate_drive(profile: DriverProfile, scenario_config: ScenarioConfig | Mapping[str, Any] | None,
                    env_seed: int, noise_seed: int, path: str | os.PathLike[str], *,
                    scenario: str = "following") -> Path:
    """Drives a driver again on the scenario realisation of a logged drive, with new noise.

    The env is reset with ``env_seed`` (a logged drive's metadata ``seed``), so the leader
    and the traffic are those of that drive; the driver's wander, perception noise and gaze
    come from ``noise_seed`` instead. This is the "floor" of held-out scoring: how well a
    second drive of the same person matches the first. :func:`replicate_drives` drives
    many at once.

    Args:
        profile: The driver's truth profile.
        scenario_config: The logged drive's scenario config (its metadata ``config``) or
            overrides of the defaults.
        env_seed: Seed of ``env.reset``, >= 0.
        noise_seed: Seed of the driver's and the gaze's randomness, >= 0.
        path: Where the episode log goes; its gaze log is written next to it
            (:func:`gaze_log_path`). Both are written atomically (replacing existing files).
        scenario: ``"following"`` (default) or ``"free"``.

    Returns:
        ``path``.

    Raises:
        ConfigError: Bad seeds, scenario or config, or ``path`` cannot be written.
    """
    return replicate_drives([(profile, env_seed, noise_seed, path)], scenario_config, scenario=scenario)[0]


def replicate_drives(drives: Sequence[tuple[DriverProfile, int, int, str | os.PathLike[str]]],
                     scenario_config: ScenarioConfig | Mapping[str, Any] | None, *,
                     scenario: str = "following") -> list[Path]:
    """:func:`replicate_drive` of every ``(profile, env_seed, noise_seed, path)``, as copies of one batch."""
    if scenario not in SCENARIO_ENV_IDS:
        raise ConfigError(f"scenario = {scenario!r} is not one of {tuple(SCENARIO_ENV_IDS)}")
    config = make_config(scenario_config)
    if config.action_mode != "control":
        raise ConfigError("scenario_config: a human steers; action_mode must be 'control'")
    jobs = []
    for profile, env_seed, noise_seed, path in drives:
        for name, value in (("env_seed", env_seed), ("noise_seed", noise_seed)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ConfigError(f"{name} = {value!r} must be a non-negative integer")
        path = check_output_file(path)
        driver_seq, gaze_seq = np.random.SeedSequence(int(noise_seed)).spawn(2)
        metadata = {**_log_metadata(profile, scenario, "replicate"), "noise_seed": int(noise_seed)}
        jobs.append(_DriveJob(profile, int(env_seed), driver_seq, gaze_seq, path, gaze_log_path(path), metadata))
    if jobs:
        _drive_and_write(jobs, scenario, config.to_dict())
    return [job.episode_path for job in jobs]


#: How ``hwp manual`` recognises its own folder (single- or multi-session) to resume into.
OWN_MANIFESTS = (OwnManifest(MANIFEST_FILE, MANIFEST_SCHEMA, "manual"),
                 OwnManifest(f"{SESSION_PREFIX}a/{MANIFEST_FILE}", MANIFEST_SCHEMA, "manual"))


def _main(args: argparse.Namespace) -> int:
    check_output(args.out, kind="folder", resumable=OWN_MANIFESTS)
    report = run_manual_experiment(args.out, args.population, args.seed, human_model=args.human_model,
                                   noise=args.noise, sessions=args.sessions, same_script=args.same_script,
                                   options=runner_options(args),
                                   progress=not args.no_progress)
    for name, session in (report.sessions or {"": report}).items():
        run = session.run
        where = f" session {name}:" if name else ""
        print(f"hwp manual:{where} {plural(len(session.profiles), 'driver')}, {plural(len(run.executed), 'episode')} run, "
              f"{len(run.skipped)} already complete; truth {session.truth_path}, manifest {run.manifest_path}")
        print(f"hwp manual:{where} {run.summary_line()}")
        for key, error in run.failed.items():
            print(f"hwp manual:{where} unit {key} failed: {error}", file=sys.stderr)
    return 0 if report.ok else 1


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "manual", help="simulate the manual-driving experiment (human drivers with known truth)",
        description="Drive one FreeDriving and one FollowingDriving episode per simulated driver (and session); "
                    "write the 50 Hz driving logs, 25 Hz gaze logs, truth.json and manifest.json. Rerunning into "
                    "the same folder resumes.")
    parser.add_argument("--population", default="table2",
                        help="'table2' (the paper's 16 drivers), 'random:N', 'null:N' (nobody responds to the "
                             "leader) or 'uniform:N' (one lateral response for all)")
    parser.add_argument("--human-model", default="eq5", choices=POPULATION_MODELS,
                        help="the drivers' lateral model: eq5 (the paper's Eq. 5, default), two-point, "
                             "intermittent, nonlinear, or mixed (one of the three per driver)")
    parser.add_argument("--noise", default="literature", choices=NOISE_LEVELS,
                        help="sizes of the drivers' perception errors and lane wander: literature (default) or "
                             "low (the reduced sizes; docs/human-driver-model.md)")
    parser.add_argument("--sessions", type=integer(1), default=1, metavar="N",
                        help="drive every driver N times with independent seeds into session-a/, session-b/, ... "
                             "(default 1: no session folders); sessions b, c, ... on a leader script drawn from the "
                             "seed and the session")
    parser.add_argument("--same-script", action="store_true",
                        help="drive every session on session a's leader script (only new noise and traffic)")
    add_seed_option(parser)
    parser.add_argument("--out", required=True, help="output folder")
    add_runner_options(parser)
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.set_defaults(func=_main)
