"""``hwp validate --heldout``: pilots scored against what each driver did in a held-out session.

Every pilot of :mod:`experiments.studies.comparators` (P, C1, C2, population-average,
style-only, shuffled, lane centring), built from the session-A profiles, drives each
driver's session-B scenario realisation (the B log's config and seed: the same leader and
traffic) and is scored against the human's own B drive (:mod:`experiments.analysis.heldout`).
Identical pilots of a driver run once. The floor is a second noise realisation of the
same simulated driver on that realisation (when B holds the truth). P is compared with
every other pilot by paired tests across drivers. Outputs and the claim's rule:
``docs/validation.md``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controllers.algorithms import PilotSpec
from controllers.profiles import DriverProfile, load_profiles
from experiments.analysis.heldout import HELDOUT_MEASURES, heldout_metrics
from experiments.analysis.statistics import PairedComparison, paired_comparison
from experiments.runner import RunnerOptions, RunReport, UnitResult, WorkUnit, load_manifest, make_backend, \
    output_lock, run_units
from experiments.studies.comparators import COMPARATORS, comparator_specs
from experiments.episodes import LoggedRun, drive_logged_runs
from experiments.studies.manual import replicate_drives
from hwp_env.checks import check_scalar
from hwp_env.errors import DataFormatError
from hwp_env.io import atomic_write_text, file_sha256, json_ready
from hwp_env.logs import load_episode
from personalization.discovery import find_driver_logs

__all__ = ["FLOOR", "HeldoutResult", "run_heldout_validation", "heldout_statistics", "heldout_markdown"]

#: The name of the floor rows: the same simulated driver driving the B realisation again.
FLOOR = "human-replicate"
SCENARIO = "heldout"
RUNS_DIR = "runs"
MANIFEST_FILE = "heldout-manifest.json"
TRUTH_FILE = "truth.json"


@dataclass(frozen=True)
class HeldoutResult:
    """Outcome of :func:`run_heldout_validation`.

    Attributes:
        out_dir: the output folder.
        metrics: one row per driver and pilot (and the floor): driver_id, style (profiled),
            responder (true, when known), pilot, run (the run it shares), every held-out metric.
        statistics: P against every other pilot, per measure and driver group.
        run: the runner's report.
    """

    out_dir: Path
    metrics: pd.DataFrame
    statistics: pd.DataFrame
    run: RunReport


def _sessions(heldout_dir: Path, profiles: Sequence[DriverProfile]) -> dict[str, Path]:
    """Driver -> its session-B following log's path, for the drivers with a fitted profile
    (found from the files' metadata; each log is loaded by the units that score against it)."""
    logs = {d.driver_id: d.following for d in find_driver_logs(heldout_dir)}
    missing = [p.driver_id for p in profiles if p.driver_id not in logs]
    if missing:
        raise DataFormatError(f"driver {missing[0]!r} has a profile but no following drive in {heldout_dir}; "
                              "pass the held-out session of the same drivers")
    return {p.driver_id: logs[p.driver_id] for p in profiles}


def _unit_runs(specs: Mapping[str, PilotSpec | None]) -> dict[str, str]:
    """Pilot -> the label of the run it shares (identical pilots run once)."""
    runs = {}
    for name, spec in specs.items():
        if spec is not None:
            headways = hashlib.sha256(repr(sorted(spec.time_headway_s.items())).encode()).hexdigest()[:8]
            runs[name] = f"{spec.lateral.label}-h{headways}"
    return runs


def _execute(units: Sequence[WorkUnit], out_dir: Path, *, jobs: Mapping[str, Any]) -> list[UnitResult]:
    """Drive the units' runs (pilots, or the human again for the floor) as copies of batches
    (one per scenario config), score each against its driver's B drive (``execute_chunk``)."""
    logs = {path: load_episode(path) for path in {jobs[unit.key]["human_log"] for unit in units}}  # once each
    humans = {unit.key: logs[jobs[unit.key]["human_log"]] for unit in units}
    paths = {unit.key: out_dir / RUNS_DIR / f"driver-{unit.driver_id}" / f"{unit.algorithm}.parquet"
             for unit in units}
    groups: dict[str, list[WorkUnit]] = {}
    for unit in units:  # the session's drives share one config; any others get their own batch
        groups.setdefault(json.dumps(humans[unit.key].metadata["config"], sort_keys=True), []).append(unit)
    runs: dict[str, Any] = {}
    for members in groups.values():
        config = humans[members[0].key].metadata["config"]
        seed_of = {u.key: int(humans[u.key].metadata["seed"]) for u in members}
        pilots = [u for u in members if jobs[u.key]["spec"] is not None]
        floors = [u for u in members if jobs[u.key]["spec"] is None]
        logged = drive_logged_runs(
            [LoggedRun(paths[u.key], jobs[u.key]["spec"], seed_of[u.key],
                       {"driver_id": u.driver_id, "algorithm": u.algorithm, "heldout_seed": seed_of[u.key]})
             for u in pilots], config)
        runs.update({u.key: log for u, (_, log) in zip(pilots, logged)})
        replicate_drives([(jobs[u.key]["truth"], seed_of[u.key], int(u.seed_sequence().generate_state(1)[0]),
                           paths[u.key]) for u in floors], config)
        runs.update({u.key: load_episode(paths[u.key]) for u in floors})
    results = []
    for unit in units:
        human = humans[unit.key]
        metrics = heldout_metrics(runs[unit.key].data, human.data, human.metadata["cases"],
                                  len(human.metadata["config"]["stage_speeds_kmh"]))
        results.append(UnitResult(files=(paths[unit.key].relative_to(out_dir).as_posix(),),
                                  summary={"env_seed": int(human.metadata["seed"]),
                                           "metrics": json_ready(metrics.as_dict())}))
    return results


def _jobs(profiles: Sequence[DriverProfile], sessions: Mapping[str, Any], truth: Mapping[str, DriverProfile],
          seed: int) -> tuple[list[WorkUnit], dict[str, Any], dict[str, dict[str, str]]]:
    specs = comparator_specs(profiles, seed=seed)
    units, jobs, pilot_runs = [], {}, {}
    for index, profile in enumerate(profiles):
        driver = profile.driver_id
        pilot_runs[driver] = _unit_runs(specs[driver])
        labels = {label: specs[driver][name] for name, label in pilot_runs[driver].items()}
        if driver in truth:
            labels[FLOOR] = None
            pilot_runs[driver][FLOOR] = FLOOR
        for label, spec in labels.items():
            unit = WorkUnit(driver, index, SCENARIO, label, seed)
            units.append(unit)
            jobs[unit.key] = {"spec": spec, "human_log": str(sessions[driver]), "truth": truth.get(driver)}
    return units, jobs, pilot_runs


def run_heldout_validation(out_dir: str | os.PathLike[str], profiles: Sequence[DriverProfile],
                           heldout_dir: str | os.PathLike[str], *, seed: int = 0,
                           options: RunnerOptions | None = None, progress: bool = True,
                           floor: bool = True) -> HeldoutResult:
    """Drive every pilot on every driver's held-out realisation, score, compare (resumable).

    Args:
        out_dir: output folder.
        profiles: the session-A profiles the pilots are built from.
        heldout_dir: the session-B folder (``hwp manual --sessions 2``'s ``session-b``, or any
            folder of following drives with ``driver_id`` metadata).
        seed: seed of the shuffled pilot and of the floor's driver noise.
        floor: also drive each simulated driver again (needs ``truth.json`` in ``heldout_dir``).
    """
    profiles, heldout_dir = list(profiles), Path(heldout_dir)
    if not profiles:
        raise DataFormatError("the profiles file lists no driver")
    check_scalar(seed, "seed", min_val=0, integer=True)
    sessions = _sessions(heldout_dir, profiles)
    truth_path = heldout_dir / TRUTH_FILE
    truth = {p.driver_id: p for p in load_profiles(truth_path)} if floor and truth_path.is_file() else {}
    options = options or RunnerOptions()
    make_backend(options)
    units, jobs, pilot_runs = _jobs(profiles, sessions, truth, seed)
    run_info = {"experiment": "heldout-validation", "seed": seed, "profiles": [p.to_json_dict() for p in profiles],
                # The held-out drives by content, not by path: a moved results folder still resumes.
                "heldout": {d: file_sha256(path) for d, path in sessions.items()},
                "floor": bool(truth)}
    with output_lock(out_dir) as out:
        report = run_units(units, None, out, run_info=run_info, options=options, progress=progress,
                           description="hwp validate --heldout", manifest_name=MANIFEST_FILE,
                           execute_chunk=functools.partial(_execute, jobs=jobs),
                           chunk_key=lambda unit: jobs[unit.key]["spec"] is None)
        if not report.ok:
            first = next(iter(report.failed.items()))
            raise DataFormatError(f"{len(report.failed)} held-out run(s) failed, first {first[0]}: {first[1]}; "
                                  "fix the cause and rerun to redo only those")
        table = _metrics_table(out, profiles, pilot_runs, truth)
        stats = heldout_statistics(table, seed=seed)
        result = HeldoutResult(out, table, stats, report)
        atomic_write_text(out / "heldout-metrics.csv", table.to_csv(index=False, float_format="%.6g"))
        atomic_write_text(out / "heldout-statistics.csv", stats.to_csv(index=False, float_format="%.6g"))
        atomic_write_text(out / "heldout.md", heldout_markdown(result))
    return result


def _metrics_table(out: Path, profiles: Sequence[DriverProfile], pilot_runs: Mapping[str, Mapping[str, str]],
                   truth: Mapping[str, DriverProfile]) -> pd.DataFrame:
    summaries = {(e["driver_id"], e["algorithm"]): e["summary"]["metrics"]
                 for e in load_manifest(out / MANIFEST_FILE)["units"]}
    rows = []
    for profile in profiles:
        driver = profile.driver_id
        responder = truth[driver].style == "affected" if driver in truth else None
        for pilot in (*COMPARATORS, FLOOR):
            run = pilot_runs[driver].get(pilot)
            if run is None:
                continue
            values = {k: (np.nan if v is None else v) for k, v in summaries[(driver, run)].items()}
            rows.append({"driver_id": driver, "style": profile.style, "responder": responder, "pilot": pilot,
                         "run": run, **values})
    return pd.DataFrame(rows)


def heldout_statistics(table: pd.DataFrame, *, seed: int = 0, n_boot: int = 10_000) -> pd.DataFrame:
    """P against every other pilot (and the floor), per measure, over all drivers and the
    drivers profiled affected: :func:`~experiments.analysis.statistics.paired_comparison`."""
    rows = []
    groups = {"all": table, "profiled-affected": table[table["style"] == "affected"]}
    for group, rows_of in groups.items():
        for measure in HELDOUT_MEASURES:
            wide = rows_of.pivot(index="driver_id", columns="pilot", values=measure)
            if "P" not in wide.columns:
                continue
            for other in (c for c in (*COMPARATORS[1:], FLOOR) if c in wide.columns):
                pair = wide[["P", other]].dropna()
                if len(pair) < 2:
                    continue
                result = paired_comparison(pair["P"].to_numpy(), pair[other].to_numpy(), names=("P", other),
                                           n_boot=n_boot, random_state=seed)
                rows.append({"group": group, "measure": measure, **_row(result)})
    return pd.DataFrame(rows)


def _row(result: PairedComparison) -> dict[str, Any]:
    return {"comparator": result.b, "n": result.n, "n_tied": result.n_tied, "mean_P": result.mean_a,
            "mean_comparator": result.mean_b, "mean_difference": result.mean_difference, "ci_low": result.ci_low,
            "ci_high": result.ci_high, "wilcoxon_p": result.wilcoxon_p, "rank_biserial": result.rank_biserial,
            "P_lower_share": result.a_lower_share, "P_better": result.a_better}


def personalization_helps(statistics: pd.DataFrame, group: str = "all") -> bool | None:
    """The claim's rule: P significantly better than population-average AND shuffled on the
    primary measure (``None`` when either comparison is missing)."""
    primary = statistics[(statistics["group"] == group) & (statistics["measure"] == HELDOUT_MEASURES[0])]
    verdicts = {r.comparator: bool(r.P_better) for r in primary.itertuples()}
    if "population-average" not in verdicts or "shuffled" not in verdicts:
        return None
    return verdicts["population-average"] and verdicts["shuffled"]


def _fmt(value: Any) -> str:
    return "n/a" if value is None or (isinstance(value, float) and not np.isfinite(value)) else f"{value:.3g}"


def heldout_markdown(result: HeldoutResult) -> str:
    """The held-out validation as Markdown: the means per pilot, then P against each pilot."""
    table, stats = result.metrics, result.statistics
    helps = {g: personalization_helps(stats, g) for g in ("all", "profiled-affected")}
    verdict = {True: "yes", False: "no", None: "not testable"}
    lines = ["## Held-out validation", "",
             "Every pilot drove each driver's session-B scenario realisation and is scored against the human's "
             "own session-B drive (not against a model of the driver). Distance = centred lateral RMS / 0.10 m "
             "+ mean steady-headway error / 0.30 s + 10 (collision + safe-boundary share).", "",
             f"- drivers: {table['driver_id'].nunique()}; collisions: {int(table['collision'].sum())}",
             f"- personalization helps (P better than population-average and shuffled, Wilcoxon p < 0.05 and "
             f"the bootstrap 95 % CI of the mean difference below 0): all drivers **{verdict[helps['all']]}**, "
             f"drivers profiled affected **{verdict[helps['profiled-affected']]}**", "",
             "| pilot | " + " | ".join(HELDOUT_MEASURES) + " | min TTC [s] | RMS jerk [m/s^3] |",
             "|---" * (len(HELDOUT_MEASURES) + 3) + "|"]
    for pilot in (*COMPARATORS, FLOOR):
        rows = table[table["pilot"] == pilot]
        if rows.empty:
            continue
        lines.append(f"| {pilot} | " + " | ".join(_fmt(rows[m].mean()) for m in HELDOUT_MEASURES)
                     + f" | {_fmt(rows['min_ttc_s'].min())} | {_fmt(rows['rms_jerk_mps3'].mean())} |")
    lines += ["", "| group | measure | P vs | n (tied) | mean difference [95 % CI] | Wilcoxon p | rank-biserial |",
              "|---|---|---|---|---|---|---|"]
    for r in stats.itertuples():
        lines.append(f"| {r.group} | {r.measure} | {r.comparator} | {r.n} ({r.n_tied}) | {_fmt(r.mean_difference)} "
                     f"[{_fmt(r.ci_low)}, {_fmt(r.ci_high)}] | {_fmt(r.wilcoxon_p)} | {_fmt(r.rank_biserial)} |")
    return "\n".join(lines) + "\n"
