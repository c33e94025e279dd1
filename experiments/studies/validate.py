"""``hwp validate``: the paper's automated-driving experiment (section 4.1), simulated.

For every driver with a fitted profile, P, C1 and C2 each drive one FollowingDriving
episode in a seeded random order, all on the same scenario seed; each run is scored
against the driver's true preferences (:mod:`experiments.analysis.metrics`) and the
algorithms are compared with one-way and repeated-measures ANOVA and a Friedman test
(:func:`experiments.analysis.statistics.compare_conditions`). Resumable. Outputs:
``docs/validation.md``.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controllers import comparison_algorithms
from controllers.profiles import DriverProfile, load_profiles
from experiments.analysis.metrics import RunMetrics, run_metrics
from experiments.episodes import LoggedRun, drive_logged_runs
from experiments.runner import DEFAULT_CHUNK_SIZE, RunnerOptions, make_backend
from experiments.cli.options import add_runner_options, runner_options, add_seed_option
from experiments.runner import MANIFEST_SCHEMA, RunReport, UnitResult, WorkUnit, load_manifest, output_lock, run_units
from experiments.analysis.statistics import ConditionComparison, compare_conditions
from experiments.analysis.heldout import SMALLEST_EFFECTS
from experiments.studies.heldout import MANIFEST_FILE as HELDOUT_MANIFEST, heldout_markdown, run_heldout_validation
from hwp_env.config import make_config
from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError, DataFormatError
from hwp_env.io import OwnManifest, atomic_write_text, check_output, json_ready
from hwp_env.logs import load_episode
from personalization.provenance import check_heldout

__all__ = ["ALGORITHMS", "MEASURES", "algorithm_order", "run_paths", "validation_units",
           "run_validation", "ValidationResult", "register"]

ALGORITHMS = ("P", "C1", "C2")
#: Measures compared across algorithms (columns of metrics.csv).
MEASURES = ("preference_distance", "lateral_error_m", "mean_headway_error_s", "rms_jerk_mps3",
            "peak_lateral_accel_mps2")
RUNS_DIR = "runs"
MANIFEST_FILE = "manifest.json"
SCENARIO = "following"


def _stable(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


def algorithm_order(seed: int, driver_index: int) -> tuple[str, ...]:
    """The seeded random order in which one driver tries P, C1 and C2."""
    rng = np.random.default_rng(np.random.SeedSequence((seed, driver_index, _stable("validation-order"))))
    return tuple(ALGORITHMS[i] for i in rng.permutation(len(ALGORITHMS)))


def scenario_seed(seed: int, driver_index: int) -> int:
    """The env seed of all three runs of a driver (same traffic for every algorithm)."""
    sequence = np.random.SeedSequence((seed, driver_index, _stable("validation-scenario")))
    return int(sequence.generate_state(1)[0])


def run_paths(out_dir: str | os.PathLike[str], driver_id: str) -> dict[str, Path]:
    """``{algorithm: episode log path}`` of one driver."""
    folder = Path(out_dir) / RUNS_DIR / f"driver-{driver_id}"
    return {name: folder / f"{name}.parquet" for name in ALGORITHMS}


def validation_units(profiles: Sequence[DriverProfile], seed: int) -> list[WorkUnit]:
    """One unit per driver and algorithm, each driver's algorithms in their seeded order."""
    return [WorkUnit(p.driver_id, i, SCENARIO, name, seed)
            for i, p in enumerate(profiles) for name in algorithm_order(seed, i)]


def true_preferences(truth: DriverProfile) -> dict[str, Any]:
    """The preferences a run is scored against: T_p, alpha, tau and the lane-centre bias.

    A truth profile written by ``hwp manual`` carries the human model under
    ``extra["truth"]["human"]``; its lane bias is used. Any other profile counts as having
    no bias.
    """
    human = (truth.extra.get("truth") or {}).get("human") or {}
    return {"time_headway_s": dict(truth.time_headway_s), "alpha": float(truth.alpha),
            "tau_s": float(truth.tau_s), "bias_m": float(human.get("lane_bias_m", 0.0))}


def run_metrics_against(log: Any, truth: DriverProfile, config: Mapping[str, Any]) -> RunMetrics:
    """A logged run's metrics against ``truth``'s (Eq. 5) preferences."""
    cfg = make_config(config)
    wanted = true_preferences(truth)
    return run_metrics(log.data, log.metadata["cases"], wanted["time_headway_s"], wanted["alpha"],
                       wanted["tau_s"], bias_m=wanted["bias_m"], stage_speeds_kmh=cfg.stage_speeds_kmh,
                       lane_width_m=cfg.lane_width_m, ego_width_m=cfg.ego_width_m)


def drive_scored_runs(runs: Sequence[LoggedRun], truths: Sequence[DriverProfile],
                      config: Mapping[str, Any]) -> list[tuple[Any, RunMetrics]]:
    """:func:`~experiments.episodes.drive_logged_runs` (all runs as copies of one batch), then
    each run's metrics against its driver's truth."""
    return [(episode, run_metrics_against(log, truth, config))
            for (episode, log), truth in zip(drive_logged_runs(runs, config), truths)]


def json_metrics(metrics: RunMetrics) -> dict[str, Any]:
    """The metrics for a manifest summary (non-finite values become ``None``)."""
    return json_ready(metrics.as_dict())


def execute_validation_units(units: Sequence[WorkUnit], out_dir: Path, *, fitted: Mapping[str, DriverProfile],
                             truth: Mapping[str, DriverProfile], config: Mapping[str, Any]) -> list[UnitResult]:
    """Drive each unit's algorithm for its driver (all as copies of one batch), write the
    logs, score them (the runner's ``execute_chunk``)."""
    runs, positions = [], []
    for unit in units:
        order = algorithm_order(unit.seed, unit.driver_index)
        positions.append(order.index(unit.algorithm))
        runs.append(LoggedRun(run_paths(out_dir, unit.driver_id)[unit.algorithm],
                              comparison_algorithms(fitted[unit.driver_id])[unit.algorithm],
                              scenario_seed(unit.seed, unit.driver_index),
                              {"driver_id": unit.driver_id, "algorithm": unit.algorithm,
                               "order_position": positions[-1]}))
    scored = drive_scored_runs(runs, [truth[unit.driver_id] for unit in units], config)
    return [UnitResult(files=(run.path.relative_to(out_dir).as_posix(),),
                       summary={"env_seed": run.env_seed, "order_position": position,
                                "terminated": episode.terminated, "metrics": json_metrics(metrics)})
            for run, position, (episode, metrics) in zip(runs, positions, scored)]


def verify_validation_unit(unit: WorkUnit, out_dir: Path, files: Sequence[str]) -> bool:
    log = load_episode(run_paths(out_dir, unit.driver_id)[unit.algorithm])
    return bool(log.metadata.get("complete")) and log.metadata.get("algorithm") == unit.algorithm


@dataclass(frozen=True)
class ValidationResult:
    """Outcome of :func:`run_validation`.

    Attributes:
        out_dir: the output folder.
        metrics: one row per driver and algorithm (driver_id, style, algorithm,
            order_position and every :class:`~experiments.analysis.metrics.RunMetrics` field).
        comparisons: measure -> :class:`~experiments.analysis.statistics.ConditionComparison`.
        run: the runner's report.
    """

    out_dir: Path
    metrics: pd.DataFrame
    comparisons: dict[str, ConditionComparison]
    run: RunReport


def _check_drivers(fitted: Sequence[DriverProfile], truth: Sequence[DriverProfile]) -> None:
    truth_ids = {p.driver_id for p in truth}
    missing = [p.driver_id for p in fitted if p.driver_id not in truth_ids]
    if missing:
        raise DataFormatError(f"driver {missing[0]!r} has a fitted profile but no truth profile; "
                              "pass the truth.json of the same population")
    if not fitted:
        raise DataFormatError("the profiles file lists no driver")


def run_validation(out_dir: str | os.PathLike[str], fitted: Sequence[DriverProfile],
                   truth: Sequence[DriverProfile], *, seed: int = 0, workers: int = 1,
                   progress: bool = True, config: Mapping[str, Any] | None = None,
                   options: RunnerOptions | None = None,
                   chunk_size: int = DEFAULT_CHUNK_SIZE) -> ValidationResult:
    """Run (or resume) the validation experiment and write its tables.

    Args:
        out_dir: output folder.
        fitted: the profiles the pilots are built from (e.g. ``hwp personalize`` output).
        truth: the drivers' true preferences (``truth.json``).
        seed: base seed (algorithm order and scenario seeds derive from it).
        workers: worker processes (local backend; ignored when ``options`` is given).
        progress: show a progress bar.
        config: FollowingDriving config overrides (validated).
        options: backend, workers, Ray address and chunk size.
        chunk_size: runs driven together as copies of one batch (a runner unit).
    """
    fitted, truth = list(fitted), list(truth)
    _check_drivers(fitted, truth)
    check_scalar(seed, "seed", min_val=0, integer=True)
    config = dict(config or {})
    make_config(config)  # names a bad key or value before anything runs
    for profile in fitted:
        comparison_algorithms(profile)  # an unusable profile fails here, not in every unit
    options = options if options is not None else RunnerOptions(workers=workers)
    make_backend(options)
    with output_lock(out_dir) as out:
        return _run_locked(out, fitted, truth, seed, config, options, progress, chunk_size)


def _run_locked(out: Path, fitted: list[DriverProfile], truth: list[DriverProfile], seed: int,
                config: dict[str, Any], options: RunnerOptions, progress: bool, chunk_size: int) -> ValidationResult:
    run_info = {"experiment": "validation", "seed": seed, "config": config,
                "profiles": [p.to_json_dict() for p in fitted]}
    execute = functools.partial(execute_validation_units, fitted={p.driver_id: p for p in fitted},
                                truth={p.driver_id: p for p in truth}, config=config)
    report = run_units(validation_units(fitted, seed), None, out, run_info=run_info, options=options,
                       verify=verify_validation_unit, progress=progress, description="hwp validate",
                       manifest_name=MANIFEST_FILE, execute_chunk=execute, chunk_size=chunk_size,
                       chunk_key=lambda unit: unit.scenario)
    if not report.ok:
        first = next(iter(report.failed.items()))
        raise DataFormatError(f"{len(report.failed)} validation run(s) failed, first {first[0]}: {first[1]}; "
                              "fix the cause and rerun to redo only those")
    styles = {p.driver_id: p.style for p in fitted}
    rows = []
    for entry in load_manifest(out / MANIFEST_FILE)["units"]:
        rows.append({"driver_id": entry["driver_id"], "style": styles[entry["driver_id"]],
                     "algorithm": entry["algorithm"], "order_position": entry["summary"]["order_position"],
                     **{k: (np.nan if v is None else v) for k, v in entry["summary"]["metrics"].items()}})
    table = pd.DataFrame(rows)
    comparisons = {m: compare_conditions(table, subject="driver_id", condition="algorithm", value=m)
                   for m in MEASURES} if table["driver_id"].nunique() >= 2 else {}
    result = ValidationResult(out, table, comparisons, report)
    _write_outputs(result)
    return result


def statistics_table(comparisons: Mapping[str, ConditionComparison]) -> pd.DataFrame:
    """One row per measure: means per algorithm, one-way ANOVA, repeated-measures ANOVA, Friedman."""
    rows = []
    for measure, c in comparisons.items():
        row: dict[str, Any] = {"measure": measure}
        row.update({f"mean_{k}": v for k, v in c.means.items()})
        row.update(anova_F=c.one_way.f, anova_p=c.one_way.p, rm_anova_F=c.repeated.f, rm_anova_p=c.repeated.p)
        if c.friedman is not None:
            row.update(friedman_chi2=c.friedman.chi2, friedman_p=c.friedman.p)
            for test in c.friedman.posthoc:
                row[f"wilcoxon_{test.a}_{test.b}_p_holm"] = test.p_holm
        rows.append(row)
    return pd.DataFrame(rows)


def p_lowest_share(metrics: pd.DataFrame, measure: str = "preference_distance") -> float:
    """Share of drivers for whom P has the lowest value of ``measure``."""
    wide = metrics.pivot(index="driver_id", columns="algorithm", values=measure)
    return float((wide.idxmin(axis=1) == "P").mean())


def _fmt(value: float) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{value:.3g}"


def summary_markdown(result: ValidationResult) -> str:
    table = result.metrics
    lines = ["# Validation experiment (simulated)", "",
             "Every driver's pilots P, C1 and C2 (paper section 4.1) drove one FollowingDriving episode "
             "each, in a seeded random order, on the same scenario seed; each run is scored against the "
             "driver's true preferences. The preference distance is a simulation proxy for "
             "workload, not a physiological measure.", "",
             f"- drivers: {table['driver_id'].nunique()}; runs: {len(table)}; collisions: "
             f"{int(table['collision'].sum())}; runs with safe-boundary crossings: "
             f"{int((table['boundary_crossing_samples'] > 0).sum())}",
             f"- P has the lowest preference distance for {p_lowest_share(table):.0%} of the drivers", "",
             "| measure | P | C1 | C2 | ANOVA F | p | RM-ANOVA F | p | Friedman chi2 | p |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for measure, c in result.comparisons.items():
        fr = c.friedman
        lines.append(f"| {measure} | " + " | ".join(_fmt(c.means.get(a, np.nan)) for a in ALGORITHMS)
                     + f" | {_fmt(c.one_way.f)} | {_fmt(c.one_way.p)} | {_fmt(c.repeated.f)} | "
                       f"{_fmt(c.repeated.p)} | {_fmt(fr.chi2 if fr else np.nan)} | {_fmt(fr.p if fr else np.nan)} |")
    lines += ["", "## Safety", "", "| algorithm | collisions | runs crossing the safe boundary | min gap [m] | "
              "min TTC [s] | peak lateral acceleration [m/s^2] |", "|---|---|---|---|---|---|"]
    for name in ALGORITHMS:
        rows = table[table["algorithm"] == name]
        lines.append(f"| {name} | {int(rows['collision'].sum())} | {int((rows['boundary_crossing_samples'] > 0).sum())} "
                     f"| {_fmt(rows['min_gap_m'].min())} | {_fmt(rows['min_ttc_s'].min())} | "
                     f"{_fmt(rows['peak_lateral_accel_mps2'].max())} |")
    return "\n".join(lines) + "\n"


def _write_outputs(result: ValidationResult) -> None:
    out = result.out_dir
    atomic_write_text(out / "metrics.csv", result.metrics.to_csv(index=False, float_format="%.6g"))
    if result.comparisons:
        atomic_write_text(out / "statistics.csv",
                          statistics_table(result.comparisons).to_csv(index=False, float_format="%.6g"))
        atomic_write_text(out / "validation.md", summary_markdown(result))


def _smallest_effects(items: Sequence[str]) -> dict[str, float]:
    """``["response_mismatch_m=0.02", ...]`` -> ``{"response_mismatch_m": 0.02}`` (checked by the validation)."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise ConfigError(f"--smallest-effect {item!r} must be ENDPOINT=VALUE, e.g. response_mismatch_m=0.01")
    return out


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "validate", help="the automated-driving experiment: pilots against the drivers' truth or held-out drives",
        description="Drive the pilots of every fitted profile in FollowingDriving. With --truth: P, C1 and C2 "
                    "scored against the drivers' true (Eq. 5) preferences (by construction). With --heldout: P, "
                    "C1, C2 and fair comparators scored against each driver's own held-out drive. Resumable.")
    parser.add_argument("--profiles", required=True, help="fitted profiles (hwp.profiles/1)")
    parser.add_argument("--truth", default=None, help="true profiles (hwp.profiles/1, e.g. truth.json)")
    parser.add_argument("--heldout", default=None, metavar="SESSION_B_DIR",
                        help="the drivers' held-out session (e.g. hwp manual --sessions 2's session-b)")
    parser.add_argument("--no-floor", action="store_true",
                        help="--heldout: skip the floor (a second drive of each simulated driver)")
    parser.add_argument("--smallest-effect", action="append", default=[], metavar="ENDPOINT=VALUE",
                        help="--heldout: the smallest difference of interest of an endpoint, in its unit (repeatable; "
                             "defaults: " + ", ".join(f"{k}={v:g}" for k, v in SMALLEST_EFFECTS.items())
                             + "; docs/validation.md)")
    parser.add_argument("--out", required=True, help="output folder (new, empty, or a validation's to resume)")
    add_seed_option(parser)
    add_runner_options(parser)
    parser.add_argument("--no-progress", action="store_true")

    def run(args: argparse.Namespace) -> int:
        if args.truth is None and args.heldout is None:
            raise ConfigError("pass --truth T.json (scoring against the true preferences) or "
                              "--heldout SESSION_B_DIR (scoring against held-out drives)")
        if args.truth is not None and args.heldout is not None:
            raise ConfigError("--truth and --heldout are two validations with their own reports; choose one per "
                              "command (run hwp validate twice, with a different --out)")
        options = runner_options(args)
        profiles = load_profiles(args.profiles)
        check_output(args.out, inputs=[args.profiles, args.truth, args.heldout], kind="folder",
                     resumable=[OwnManifest(MANIFEST_FILE, MANIFEST_SCHEMA, "validation"),
                                OwnManifest(HELDOUT_MANIFEST, MANIFEST_SCHEMA, "heldout-validation")])
        if args.heldout is not None:  # before any run, also the --truth one
            warning = check_heldout(args.profiles, args.heldout)
            if warning is not None:
                print(f"hwp validate: warning: {warning}", file=sys.stderr)
        if args.truth is not None:
            result = run_validation(args.out, profiles, load_profiles(args.truth), seed=args.seed, options=options,
                                    progress=not args.no_progress)
            print(summary_markdown(result) if result.comparisons else result.metrics.to_string())
            print(f"hwp validate: {result.run.summary_line()}")
        if args.heldout is not None:
            heldout = run_heldout_validation(args.out, profiles, args.heldout, seed=args.seed, options=options,
                                             progress=not args.no_progress, floor=not args.no_floor,
                                             smallest_effects=_smallest_effects(args.smallest_effect))
            print(heldout_markdown(heldout))
            print(f"hwp validate --heldout: {heldout.run.summary_line()}")
        return 0

    parser.set_defaults(func=run)
