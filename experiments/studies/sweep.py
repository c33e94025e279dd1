"""``hwp sweep CONFIG.toml --out DIR``: a grid over scenario and pilot settings for a population.

Every grid point is a FollowingDriving configuration at which each driver is driven by
each listed algorithm (the driver's own P, C1, C2 from the true profile, or a ``following``
pilot with set or gridded alpha and tau), scored with the validation metrics on the
validation experiment's scenario seed of that driver. One unit per run on the runner;
``sweep.csv`` (one row per point x driver x algorithm) once every unit is complete.
Format and outputs: ``docs/sweep.md``.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import math
import numbers
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import pandas as pd

from controllers import comparison_algorithms
from controllers.algorithms import LateralBehaviour, PilotSpec
from controllers.profiles import DriverProfile
from experiments.runner import MANIFEST_SCHEMA, RunnerOptions, make_backend
from experiments.cli.options import add_runner_options, runner_options
from experiments.analysis.metrics import RunMetrics
from experiments.studies.population import make_population, parse_population
from experiments.runner import RunReport, UnitResult, WorkUnit, load_manifest, output_lock, run_units
from experiments.episodes import LoggedRun
from experiments.studies.validate import drive_scored_runs, json_metrics, scenario_seed
from hwp_env.checks import check_known_keys, unknown_key_error
from hwp_env.config import ScenarioConfig, make_config
from hwp_env.errors import ConfigError
from hwp_env.io import OwnManifest, atomic_write_text, check_output
from hwp_env.messages import plural

__all__ = ["SWEEP_SCHEMA", "SweepConfig", "load_sweep_config", "parse_sweep_config", "sweep_units",
           "run_sweep", "SweepResult", "register"]

SWEEP_SCHEMA = "hwp.sweep/1"
ALGORITHMS = ("P", "C1", "C2", "following")
PILOT_KEYS = ("alpha", "tau_s")
#: Metric names of ``metrics = [...]``; ``headway_error_s`` selects its per-stage columns.
METRICS = tuple(f.name for f in fields(RunMetrics))
TOP_KEYS = ("schema", "population", "seed", "drivers", "algorithms", "metrics", "scenario", "pilot", "grid")
GRID_KEYS = ("scenario", "pilot")
DEFAULT_PILOT = {"alpha": 1.0, "tau_s": 1.0}
#: Refuse grids beyond this many units (a typo such as a 1000-value list).
MAX_UNITS = 200_000
RUNS_DIR = "runs"
MANIFEST_FILE = "manifest.json"
TABLE_FILE = "sweep.csv"


def _check_keys(kind: str, table: Any, valid: Sequence[str]) -> dict[str, Any]:
    if not isinstance(table, Mapping):
        raise ConfigError(f"{kind} must be a table, not {type(table).__name__}")
    check_known_keys(table, valid, f"{kind} key")
    return dict(table)


def _int(name: str, value: Any, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low \
            or (high is not None and value > high):
        bound = f"in [{low}, {high}]" if high is not None else f">= {low}"
        raise ConfigError(f"{name} = {value!r} must be an integer {bound}")
    return int(value)


def _names(name: str, value: Any, valid: Sequence[str]) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{name} = {value!r} must be a non-empty list of names")
    for item in value:
        if item not in valid:
            raise unknown_key_error(name.rstrip("s"), item, valid)
    if len(set(value)) != len(value):
        raise ConfigError(f"{name} = {value!r} lists a name twice")
    return tuple(value)


def _pilot(values: Mapping[str, Any], where: str) -> tuple[float, float]:
    for key, value in values.items():
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise ConfigError(f"{where}.{key} = {value!r} must be a finite number")
    try:
        behaviour = LateralBehaviour.following(values["alpha"], values["tau_s"])
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return behaviour.alpha, behaviour.tau_s


def _grid(kind: str, table: Mapping[str, Any]) -> dict[str, list[Any]]:
    grid = {}
    for key, values in table.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"grid.{kind}.{key} = {values!r} must be a non-empty list of values")
        grid[key] = values
    return grid


def _points(grid: Mapping[str, list[Any]]) -> list[dict[str, Any]]:
    keys = list(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


@dataclass(frozen=True)
class SweepConfig:
    """A parsed, validated sweep (see ``docs/sweep.md``).

    Attributes:
        population: ``"table2"`` or ``"random:N"``.
        seed: Base seed (population, traffic).
        drivers: Number of drivers of the population used (the first ones).
        algorithms: Subset of ``P``, ``C1``, ``C2``, ``following``, in run order.
        metrics: Metric columns of ``sweep.csv``.
        scenario_points: One FollowingDriving config override dict per grid point.
        scenario_grid_keys: The scenario keys varied by the grid (table columns).
        pilot_points: ``(alpha, tau_s)`` of each ``following`` pilot.
    """

    population: str
    seed: int
    drivers: int
    algorithms: tuple[str, ...]
    metrics: tuple[str, ...]
    scenario_points: tuple[Mapping[str, Any], ...]
    scenario_grid_keys: tuple[str, ...]
    pilot_points: tuple[tuple[float, float], ...]

    def to_json(self) -> dict[str, Any]:
        return json.loads(json.dumps({
            "population": self.population, "seed": self.seed, "drivers": self.drivers,
            "algorithms": list(self.algorithms), "metrics": list(self.metrics),
            "scenario_points": [dict(p) for p in self.scenario_points],
            "pilot_points": [list(p) for p in self.pilot_points]}))


def parse_sweep_config(document: Mapping[str, Any]) -> SweepConfig:
    """Validate a sweep document (a parsed TOML table).

    Raises:
        ConfigError: An unknown key (naming the closest valid one), a wrong schema, an
            empty list, a non-finite or out-of-range value, in one line.
    """
    doc = _check_keys("sweep config", document, TOP_KEYS)
    if not doc:
        raise ConfigError("the sweep config is empty; say at least what varies, e.g. a [grid.scenario] table "
                          "of lists (see docs/sweep.md and docs/examples/sweep.toml)")
    schema = doc.get("schema", SWEEP_SCHEMA)
    if schema != SWEEP_SCHEMA:
        raise ConfigError(f"schema = {schema!r} is not supported; this hwp reads {SWEEP_SCHEMA!r}")
    population = doc.get("population", "table2")
    _, size = parse_population(population)
    seed = _int("seed", doc.get("seed", 0), 0)
    drivers = _int("drivers", doc.get("drivers", size), 1, size)
    algorithms = _names("algorithms", doc.get("algorithms", ["P", "C1", "C2"]), ALGORITHMS)
    metrics = _names("metrics", doc.get("metrics", list(METRICS)), METRICS)
    fixed = _check_keys("scenario", doc.get("scenario", {}), ScenarioConfig.field_names())
    pilot = _check_keys("pilot", doc.get("pilot", {}), PILOT_KEYS)
    grid = _check_keys("grid", doc.get("grid", {}), GRID_KEYS)
    scenario_grid = _grid("scenario", _check_keys("grid.scenario", grid.get("scenario", {}),
                                                  ScenarioConfig.field_names()))
    pilot_grid = _grid("pilot", _check_keys("grid.pilot", grid.get("pilot", {}), PILOT_KEYS))
    both = sorted(set(fixed) & set(scenario_grid)) or sorted(set(pilot) & set(pilot_grid))
    if both:
        raise ConfigError(f"{both[0]!r} is both fixed and in the grid; keep one")
    if (pilot or pilot_grid) and "following" not in algorithms:
        raise ConfigError("[pilot] and [grid.pilot] set the 'following' pilot; add 'following' to algorithms")

    scenario_points = []
    for point in _points(scenario_grid):
        overrides = {**fixed, **point}
        make_config(overrides)  # names a bad key or value (NaN, out of range) with the closest key
        scenario_points.append(overrides)
    pilot_points: list[tuple[float, float]] = []
    if "following" in algorithms:
        for point in _points(pilot_grid):
            pilot_points.append(_pilot({**DEFAULT_PILOT, **pilot, **point}, "grid.pilot" if pilot_grid else "pilot"))
    runs = len(scenario_points) * drivers * (len(algorithms) - ("following" in algorithms) + len(pilot_points))
    if runs > MAX_UNITS:
        raise ConfigError(f"the sweep has {runs} runs, more than {MAX_UNITS}; shrink the grid or the population")
    return SweepConfig(population, seed, drivers, algorithms, metrics, tuple(scenario_points),
                       tuple(scenario_grid), tuple(pilot_points))


def load_sweep_config(path: str | os.PathLike[str]) -> SweepConfig:
    """Read and validate a sweep TOML file.

    Raises:
        ConfigError: Missing or unreadable file, invalid TOML, or an invalid sweep.
    """
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        raise ConfigError("hwp sweep reads TOML with tomllib, which needs Python 3.11 or newer") from None
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: sweep config not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the sweep config ({exc})") from None
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    try:
        return parse_sweep_config(document)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def point_name(index: int) -> str:
    """The scenario name of grid point ``index`` in unit keys and paths: ``s0003``."""
    return f"s{index:04d}"


def _algorithm_names(config: SweepConfig) -> list[str]:
    names = []
    for name in config.algorithms:
        if name == "following":
            names += [f"following.p{i}" for i in range(len(config.pilot_points))]
        else:
            names.append(name)
    return names


def sweep_units(config: SweepConfig, profiles: Sequence[DriverProfile]) -> list[WorkUnit]:
    """One unit per grid point, driver and algorithm (pilot point), in table order."""
    return [WorkUnit(p.driver_id, i, point_name(s), name, config.seed)
            for s in range(len(config.scenario_points)) for i, p in enumerate(profiles)
            for name in _algorithm_names(config)]


def _spec(name: str, profile: DriverProfile, pilot_points: Sequence[tuple[float, float]]) -> PilotSpec:
    if name.startswith("following.p"):
        alpha, tau_s = pilot_points[int(name.split(".p")[1])]
        # PilotSpec names only P/C1/C2; the Following pilot is the driver's P with other lateral parameters.
        return PilotSpec("P", LateralBehaviour.following(alpha, tau_s), profile.time_headway_s)
    return comparison_algorithms(profile)[name]


def run_path(out_dir: str | os.PathLike[str], unit: WorkUnit) -> Path:
    """Episode log of one unit: ``runs/<point>/driver-<id>/<algorithm>.parquet``."""
    return Path(out_dir) / RUNS_DIR / unit.scenario / f"driver-{unit.driver_id}" / f"{unit.algorithm}.parquet"


def execute_sweep_units(units: Sequence[WorkUnit], out_dir: Path, *, profiles: Mapping[str, DriverProfile],
                        points: Mapping[str, Mapping[str, Any]],
                        pilot_points: Sequence[tuple[float, float]]) -> list[UnitResult]:
    """Drive the units' runs of one grid point as copies of one batch, write and score them
    (the runner's ``execute_chunk``)."""
    names = {unit.scenario for unit in units}
    if len(names) != 1:
        raise ConfigError(f"a chunk of sweep units drives one grid point, got {sorted(names)}")
    config = points[names.pop()]
    specs = [_spec(unit.algorithm, profiles[unit.driver_id], pilot_points) for unit in units]
    runs = [LoggedRun(run_path(out_dir, unit), spec, scenario_seed(unit.seed, unit.driver_index),
                      {"driver_id": unit.driver_id, "algorithm": unit.algorithm, "grid_point": unit.scenario})
            for unit, spec in zip(units, specs)]
    scored = drive_scored_runs(runs, [profiles[unit.driver_id] for unit in units], config)
    return [UnitResult(files=(run.path.relative_to(out_dir).as_posix(),),
                       summary={"env_seed": run.env_seed, "terminated": episode.terminated,
                                "alpha": spec.lateral.alpha, "tau_s": spec.lateral.tau_s,
                                "metrics": json_metrics(metrics)})
            for run, spec, (episode, metrics) in zip(runs, specs, scored)]


def _cell(value: Any) -> Any:
    return json.dumps(value, separators=(",", ":")) if isinstance(value, (list, tuple)) else value


def sweep_table(config: SweepConfig, profiles: Sequence[DriverProfile], manifest: Mapping[str, Any]) -> pd.DataFrame:
    """The tidy table: one row per grid point x driver x algorithm, the chosen metrics as columns."""
    styles = {p.driver_id: p.style for p in profiles}
    index = {point_name(i): i for i in range(len(config.scenario_points))}
    rows = []
    for entry in manifest["units"]:
        point = index[entry["scenario"]]
        algorithm = entry["algorithm"]
        summary = entry["summary"]
        row: dict[str, Any] = {"point": point}
        row.update({k: _cell(config.scenario_points[point][k]) for k in config.scenario_grid_keys})
        row.update(driver_id=entry["driver_id"], style=styles[entry["driver_id"]],
                   algorithm="following" if algorithm.startswith("following.") else algorithm,
                   pilot_alpha=summary["alpha"], pilot_tau_s=summary["tau_s"])
        for name, value in summary["metrics"].items():
            base = "headway_error_s" if name.startswith("headway_error_stage") else name
            if base in config.metrics:
                row[name] = math.nan if value is None else value
        rows.append(row)
    return pd.DataFrame(rows)


@dataclass(frozen=True)
class SweepResult:
    """Outcome of :func:`run_sweep`: the folder, the table (``None`` if units failed), the run."""

    out_dir: Path
    table: pd.DataFrame | None
    run: RunReport


def run_sweep(config: SweepConfig, out_dir: str | os.PathLike[str], *, options: RunnerOptions | None = None,
              progress: bool = True) -> SweepResult:
    """Run (or resume) a sweep; writes ``sweep.csv`` once every unit is complete."""
    options = options if options is not None else RunnerOptions()
    make_backend(options)
    profiles = make_population(config.population, config.seed)[: config.drivers]
    for profile in profiles:
        comparison_algorithms(profile)
    execute = functools.partial(execute_sweep_units, profiles={p.driver_id: p for p in profiles},
                                points={point_name(i): p for i, p in enumerate(config.scenario_points)},
                                pilot_points=config.pilot_points)
    with output_lock(out_dir) as out:
        report = run_units(sweep_units(config, profiles), None, out,
                           run_info={"experiment": "sweep", **config.to_json()}, options=options,
                           progress=progress, description="hwp sweep", manifest_name=MANIFEST_FILE,
                           execute_chunk=execute, chunk_key=lambda unit: unit.scenario)
        if not report.ok:
            return SweepResult(out, None, report)
        table = sweep_table(config, profiles, load_manifest(out / MANIFEST_FILE))
        atomic_write_text(out / TABLE_FILE, table.to_csv(index=False, float_format="%.6g"))
        return SweepResult(out, table, report)


def _main(args: argparse.Namespace) -> int:
    options = runner_options(args)
    config = load_sweep_config(args.config)
    check_output(args.out, inputs=[args.config], kind="folder",
                 resumable=[OwnManifest(MANIFEST_FILE, MANIFEST_SCHEMA, "sweep")])
    result = run_sweep(config, args.out, options=options, progress=not args.no_progress)
    print(f"hwp sweep: {result.run.summary_line()}")
    for key, error in result.run.failed.items():
        print(f"hwp sweep: unit {key} failed: {error}", file=sys.stderr)
    if result.table is None:
        print(f"hwp sweep: {len(result.run.failed)} unit(s) failed, {TABLE_FILE} not written; fix the cause "
              "and rerun the same command to redo only those", file=sys.stderr)
        return 1
    print(f"hwp sweep: {plural(len(result.table), 'row')} in {result.out_dir / TABLE_FILE}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sweep", help="run a grid over scenario and pilot settings for a population (docs/sweep.md)",
        description="Drive every driver of a population with the chosen pilots at every point of a grid "
                    "of FollowingDriving and pilot settings; write one tidy table of the validation "
                    "metrics (sweep.csv), the episode logs and the manifest. Rerunning resumes.")
    parser.add_argument("config", metavar="CONFIG.toml", help="the sweep (format: docs/sweep.md)")
    parser.add_argument("--out", required=True, help="output folder (new, empty, or a sweep's to resume)")
    add_runner_options(parser)
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.set_defaults(func=_main)
