"""``hwp reproduce``: the main job, the paper's whole pipeline on a simulated population.

1. **Manual-driving experiment** (section 2.2, :mod:`experiments.manual`): every driver of
   the population drives FreeDriving and FollowingDriving with the human-driver model.
2. **Personalization** (sections 2.2.2, 3.3, :mod:`personalization.pipeline`): affected
   cases, driving styles, T_p, alpha and tau from those logs, scored against the truth.
3. **Validation** (section 4, :mod:`experiments.validate`): P, C1 and C2 of every fitted
   profile drive FollowingDriving; each run is scored against the driver's true
   preferences and the algorithms are compared statistically.
4. **Report**: ``report.md`` with the tables and the paper's figure analogs.

Output folder (``--out``, default ``results/``)::

    report.md, profiles.json, truth.json
    tables/   personalization-cases.csv, personalization-drivers.csv, recovery.md,
              aoi-anova.csv, metrics.csv, statistics.csv
    figures/  fig4_10_gaze.png, fig5_cases.png, fig6_affected.png, fig9_clustering.png,
              fig11_12_mismatch.png, fig12_lateral_error.png
    manual/   the manual-driving run (logs, truth, manifest)
    validation/  the validation runs (logs, manifest)

Every stage is resumable: kill the job and rerun it with the same arguments, and it
continues where it stopped and produces the same files as an uninterrupted run (the
simulations derive their seeds from the work unit, the personalization is deterministic).
``--quick`` runs 8 drivers on a shortened scenario (a smoke run of the whole pipeline).
"""

from __future__ import annotations

import argparse
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from experiments.backends import RunnerOptions
from experiments.cli_options import add_runner_options, runner_options
from hwp_env.errors import ConfigError

__all__ = ["QUICK_CONFIGS", "QUICK_DRIVERS", "reproduce", "register"]

#: Scenario overrides of ``--quick``: a 10 s free drive and a two-stage following drive.
QUICK_CONFIGS: dict[str, dict[str, Any]] = {
    "free": {"duration_s": 10.0},
    "following": {"stage_speeds_kmh": (90.0, 120.0), "offset_magnitudes_m": (0.3, 0.6), "settle_s": 5.0,
                  "offset_hold_s": 1.0, "offset_pause_s": 3.0, "leaderless_s": 4.0},
}
#: Drivers of ``--quick`` (the first ones of the population).
QUICK_DRIVERS = 8


@dataclass(frozen=True)
class ReproduceArgs:
    out: str = "results"
    population: str = "table2"
    seed: int = 0
    workers: int = 1
    quick: bool = False
    progress: bool = True
    backend: str = "local"
    ray_address: str | None = None

    def runner_options(self) -> RunnerOptions:
        return RunnerOptions(self.backend, self.workers, self.ray_address)


def _log(message: str) -> None:
    print(f"hwp reproduce: {message}", flush=True)


def reproduce(args: ReproduceArgs) -> Path:
    """Run the main job; returns the path of ``report.md``."""
    from experiments.backends import make_backend
    from experiments.population import parse_population
    from experiments.runner import output_lock

    if args.seed < 0:
        raise ConfigError(f"--seed {args.seed} must be >= 0")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} exists and is not a folder")
    parse_population(args.population)  # bad input fails before anything is written
    options = args.runner_options()
    make_backend(options)
    with output_lock(out):
        return _reproduce_locked(args, out, options)


def _reproduce_locked(args: ReproduceArgs, out: Path, options: RunnerOptions) -> Path:
    from controllers.profiles import load_profiles, save_profiles
    from experiments import paper_figures
    from experiments.manual import driver_log_paths, run_manual_experiment
    from experiments.validate import run_validation, statistics_table, summary_markdown
    from hwp_env.io import atomic_write_text
    from hwp_env.recording import load_episode
    from personalization.pipeline import (PersonalizationConfig, discover_driver_logs, personalize,
                                          recovery_report)
    from personalization.styles import STYLE_NAMES

    for name in ("tables", "figures"):
        (out / name).mkdir(parents=True, exist_ok=True)
    configs = QUICK_CONFIGS if args.quick else {}
    started = time.perf_counter()

    _log(f"1/4 manual-driving experiment ({args.population}, seed {args.seed})")
    manual = run_manual_experiment(out / "manual", args.population, args.seed, options=options,
                                   progress=args.progress, scenario_configs=configs,
                                   max_drivers=QUICK_DRIVERS if args.quick else None)
    if not manual.run.ok:
        first = next(iter(manual.run.failed.items()))
        raise ConfigError(f"manual-driving unit {first[0]} failed: {first[1]}; rerun to retry it")
    truth = load_profiles(manual.truth_path)
    shutil.copyfile(manual.truth_path, out / ".truth.json.tmp")
    os.replace(out / ".truth.json.tmp", out / "truth.json")

    _log("2/4 personalization")
    result = personalize(discover_driver_logs(out / "manual"), PersonalizationConfig(random_state=args.seed))
    save_profiles(result.profiles, out / "profiles.json")
    recovery = recovery_report(result, truth)
    tables = out / "tables"
    atomic_write_text(tables / "personalization-cases.csv", result.case_table.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(tables / "personalization-drivers.csv",
                      result.driver_table.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(tables / "recovery.md", recovery.to_markdown())
    if result.anova is not None:
        atomic_write_text(tables / "aoi-anova.csv", result.anova.to_csv(float_format="%.6g"))

    _log("3/4 validation: P, C1 and C2 for every driver")
    validation = run_validation(out / "validation", list(result.profiles), truth, seed=args.seed,
                                options=options, progress=args.progress,
                                config=configs.get("following", {}))
    atomic_write_text(tables / "metrics.csv", validation.metrics.to_csv(index=False, float_format="%.6g"))
    stats = statistics_table(validation.comparisons)
    atomic_write_text(tables / "statistics.csv", stats.to_csv(index=False, float_format="%.6g"))

    _log("4/4 figures and report")
    figures = out / "figures"
    drivers = result.driver_table
    gaze_rows = []
    for analysis, style in zip(result.drivers, result.styles):
        gaze_rows.append({"driver_id": analysis.driver_id, "style": style, "scenario": "following",
                          **analysis.aoi_following})
        if analysis.aoi_free:
            gaze_rows.append({"driver_id": analysis.driver_id, "style": style, "scenario": "free",
                              **analysis.aoi_free})
    paper_figures.plot_gaze_groups(pd.DataFrame(gaze_rows), figures / "fig4_10_gaze.png", result.anova)
    shown = _case_grid_driver(drivers)
    log = load_episode(driver_log_paths(out / "manual", shown)["following"])
    cases = result.case_table[result.case_table["driver_id"] == shown]
    paper_figures.plot_case_grid(log.data, log.metadata["cases"], dict(zip(cases["case"], cases["affected"])),
                                 figures / "fig5_cases.png",
                                 title=f"Driver {shown}: ego (red) and leader (blue dashed), affected cases green")
    paper_figures.plot_affected_share(drivers, figures / "fig6_affected.png")
    # cluster_centers_ are ordered as STYLE_NAMES: affected first.
    paper_figures.plot_clustering(drivers, result.clustering.cluster_centers_, STYLE_NAMES,
                                  figures / "fig9_clustering.png")
    mismatch = validation.comparisons.get("preference_mismatch")
    paper_figures.plot_mismatch(validation.metrics, figures / "fig11_12_mismatch.png",
                                anova=(mismatch.one_way.f, mismatch.one_way.p) if mismatch else None)
    lateral = validation.comparisons.get("lateral_error_m")
    paper_figures.plot_mismatch(validation.metrics, figures / "fig12_lateral_error.png", measure="lateral_error_m",
                                anova=(lateral.one_way.f, lateral.one_way.p) if lateral else None,
                                ylabel="lateral preference error [m]")
    report = _report_markdown(args, recovery.to_markdown(), summary_markdown(validation), result, validation,
                              time.perf_counter() - started, shown)
    atomic_write_text(out / "report.md", report)
    _log(f"done in {time.perf_counter() - started:.0f} s: {out / 'report.md'}")
    return out / "report.md"


def _demote(markdown: str, levels: int) -> str:
    """Push every heading of an embedded Markdown document ``levels`` levels down."""
    return "\n".join("#" * levels + line if line.startswith("#") else line for line in markdown.splitlines())


def _case_grid_driver(drivers: pd.DataFrame) -> str:
    """The driver of the Fig. 5 analog: the fitted-affected driver with the most affected cases."""
    affected = drivers[drivers["style"] == "affected"]
    rows = affected if not affected.empty else drivers
    return str(rows.sort_values(["pc_a", "driver_id"], ascending=[False, True]).iloc[0]["driver_id"])


def _report_markdown(args: ReproduceArgs, recovery_md: str, validation_md: str, result: Any, validation: Any,
                     seconds: float, shown: str) -> str:
    from experiments.validate import p_lowest_share

    mismatch = validation.comparisons.get("preference_mismatch")
    verdict = ""
    if mismatch is not None:
        means = mismatch.means
        best = min(means, key=means.get)
        verdict = (f"P has the lowest mean preference mismatch: {'yes' if best == 'P' else 'no (' + best + ')'}; "
                   f"lowest for {p_lowest_share(validation.metrics):.0%} of the drivers; one-way ANOVA "
                   f"F = {mismatch.one_way.f:.2f}, p = {mismatch.one_way.p:.2g}; repeated-measures ANOVA "
                   f"F = {mismatch.repeated.f:.2f}, p = {mismatch.repeated.p:.2g}. The paper reports P better "
                   "than C1 and C2 with p < 0.01 (on ECG workload, not on this proxy).")
    anova = result.anova
    gaze = ""
    if anova is not None:
        gaze = "\n".join(
            f"| {aoi} | {row['mean_affected']:.1f} | {row['mean_unaffected']:.1f} | {row['F']:.2f} | {row['p']:.2g} |"
            for aoi, row in anova.iterrows())
        gaze = ("| AOI (following) | affected [%] | unaffected [%] | F | p |\n|---|---|---|---|---|\n" + gaze
                + "\n\nThe paper: panel 13.1 vs 19.3 % (p = 0.24), front 53.2 vs 42.6 % (F = 31.6, p = 0.00006).")
    mode = f"--quick ({QUICK_DRIVERS} drivers, shortened scenario)" if args.quick else "full fidelity"
    return f"""# hwp reproduce: the paper's pipeline, simulated

**Everything in this report is simulated.** The drivers are the human-driver model of
`controllers.human` with the `{args.population}` population (seed {args.seed}; ground truth in
`truth.json`), not people; the workload measure is the *preference mismatch index*, a
simulation proxy for how far an automation drives from the driver's preference, not ECG.
Run: {mode}, {seconds:.0f} s.

## 1. Manual-driving experiment and personalization (paper sections 2.2, 3.3)

Figures: [gaze per group (Fig. 4/10)](figures/fig4_10_gaze.png),
[case grid of driver {shown} (Fig. 5)](figures/fig5_cases.png),
[affected cases per driver (Fig. 6)](figures/fig6_affected.png),
[style clustering (Fig. 9)](figures/fig9_clustering.png).

{gaze}

{_demote(recovery_md, 2)}

## 2. Validation experiment (paper section 4)

{verdict}

Figures: [preference mismatch per driver and algorithm (Fig. 11/12)](figures/fig11_12_mismatch.png),
[lateral preference error (Fig. 12)](figures/fig12_lateral_error.png).
Tables: `tables/metrics.csv`, `tables/statistics.csv`.

{_demote(validation_md, 2)}

![mismatch](figures/fig11_12_mismatch.png)

![cases](figures/fig5_cases.png)
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "reproduce", help="run the main job: the paper's whole pipeline on a simulated population",
        description="Manual-driving experiment, personalization, validation and report (resumable).")
    parser.add_argument("--out", default="results", help="output folder (default: results)")
    parser.add_argument("--population", default="table2", help="'table2' (default) or 'random:N'")
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    add_runner_options(parser, workers=None)
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_DRIVERS} drivers, shortened scenario")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")

    def run(args: argparse.Namespace) -> int:
        options = runner_options(args)
        report = reproduce(ReproduceArgs(out=args.out, population=args.population, seed=args.seed,
                                         workers=options.workers, quick=args.quick, progress=not args.no_progress,
                                         backend=options.backend, ray_address=options.ray_address))
        print(f"wrote {report}")
        return 0

    parser.set_defaults(func=run)
