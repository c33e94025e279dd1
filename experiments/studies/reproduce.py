"""``hwp reproduce``: the main job, the paper's whole pipeline on a simulated population, twice.

By construction (the paper analog): Eq. 5 drivers, manual-driving experiment
(:mod:`experiments.studies.manual`), personalization (:mod:`personalization`), P/C1/C2
scored against the drivers' true preferences (:mod:`experiments.studies.validate`).
Held-out: drivers of ``--human-model`` drive two sessions, are personalized on the first,
and every pilot is scored against the second (:mod:`experiments.studies.heldout`). One
``report.md`` keeps the two apart. Every stage is resumable; ``--quick`` is a smoke run.
Output layout: ``docs/validation.md``.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from controllers.profiles import load_profiles, save_profiles
from experiments.cli.options import add_runner_options, add_seed_option, runner_options
from experiments.runner import MANIFEST_SCHEMA, RunnerOptions, make_backend, output_lock
from experiments.runner.progress import progress_mode, stage_line
from experiments.runner.timing import describe_runs, load_runs, record_run
from experiments.studies.comparators import COMPARATORS
from experiments.studies.heldout import FLOOR, heldout_markdown, run_heldout_validation
from experiments.studies.manual import OWN_MANIFESTS as MANUAL_MANIFESTS, driver_log_paths, run_manual_experiment
from experiments.studies.population import NOISE_LEVELS, check_human_model, check_noise, parse_population
from experiments.studies.validate import p_lowest_share, run_validation, statistics_table, summary_markdown
from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError
from hwp_env.io import OwnManifest, atomic_write_bytes, atomic_write_text, check_output
from hwp_env.logs import load_episode
from personalization.discovery import find_driver_logs
from personalization.pipeline import PersonalizationConfig, personalize
from personalization.provenance import fitted_provenance
from personalization.recovery import recovery_report
from personalization.styles import STYLE_NAMES

__all__ = ["QUICK_CONFIGS", "QUICK_DRIVERS", "TIMING_FILE", "OWN_MANIFESTS", "reproduce", "register"]

#: Every run's wall time (``hwp.timing/1``, :mod:`experiments.runner.timing`): a resumed run's
#: report states the original and the resumed time.
TIMING_FILE = "timing.json"

#: Scenario overrides of ``--quick``: a 10 s free drive and a two-stage following drive with
#: 8 cases (the fewest with which the responder test can tell a responder: with 4 cases no
#: permutation p-value gets below q = 0.05).
QUICK_CONFIGS: dict[str, dict[str, Any]] = {
    "free": {"duration_s": 10.0},
    "following": {"stage_speeds_kmh": (90.0, 120.0), "offset_magnitudes_m": (0.2, 0.3, 0.5, 0.6), "settle_s": 5.0,
                  "offset_hold_s": 1.0, "offset_pause_s": 3.0, "leaderless_s": 4.0},
}
#: Drivers of ``--quick`` (the first ones of the population).
QUICK_DRIVERS = 8
#: How ``hwp reproduce`` recognises its own folder to resume into: by the manifest of its first
#: stage, the manual-driving run in ``manual/`` (two sessions, or one with ``--human-model``).
OWN_MANIFESTS = tuple(OwnManifest(f"manual/{m.name}", m.schema, m.experiment) for m in MANUAL_MANIFESTS)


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
    human_model: str = "eq5"
    noise: str = "literature"

    def runner_options(self) -> RunnerOptions:
        return RunnerOptions(self.backend, self.workers, self.ray_address)


def _log(args: ReproduceArgs, message: str, started: float | None = None) -> None:
    """A stage line on stderr (not with ``--no-progress``); each runner stage adds its own bar or lines."""
    after = "" if started is None else f" (after {time.perf_counter() - started:.0f} s)"
    stage_line(progress_mode(args.progress), f"hwp reproduce: {message}{after}")


def reproduce(args: ReproduceArgs) -> Path:
    """Run the main job; returns the path of ``report.md``."""

    check_scalar(args.seed, "seed", min_val=0, integer=True)
    out = Path(args.out)
    parse_population(args.population)  # bad input fails before anything is written
    check_human_model(args.human_model)
    check_noise(args.noise)
    options = args.runner_options()
    make_backend(options)
    check_output(out, kind="folder", resumable=OWN_MANIFESTS)
    with output_lock(out):
        return _reproduce_locked(args, out, options)


@dataclass
class _Stage:
    """What one personalization of one population produced (paper analog or held-out session A)."""

    result: Any
    truth: list
    recovery: Any
    logs: Path
    provenance: dict[str, Any]


def _manual(args: ReproduceArgs, folder: Path, options: RunnerOptions, human_model: str, sessions: int) -> Any:
    manual = run_manual_experiment(folder, args.population, args.seed, human_model=human_model, noise=args.noise,
                                   sessions=sessions, options=options, progress=args.progress,
                                   scenario_configs=QUICK_CONFIGS if args.quick else {},
                                   max_drivers=QUICK_DRIVERS if args.quick else None)
    if not manual.ok:
        reports = manual.sessions.values() if manual.sessions else (manual,)
        first = next(item for r in reports for item in r.run.failed.items())
        raise ConfigError(f"manual-driving unit {first[0]} failed: {first[1]}; rerun to retry it")
    return manual


def _personalize(args: ReproduceArgs, logs: Path) -> _Stage:

    truth = load_profiles(logs / "truth.json")
    files = find_driver_logs(logs)
    provenance = fitted_provenance(files, logs)  # what the profiles were fitted on (hwp personalize's block)
    result = personalize((f.load() for f in files), PersonalizationConfig(random_state=args.seed))
    return _Stage(result, truth, recovery_report(result, truth), logs, provenance)


def _write_stage_tables(stage: _Stage, tables: Path, prefix: str = "") -> None:
    result = stage.result
    atomic_write_text(tables / f"{prefix}personalization-cases.csv",
                      result.case_table.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(tables / f"{prefix}personalization-drivers.csv",
                      result.driver_table.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(tables / f"{prefix}recovery.md", stage.recovery.to_markdown())
    if result.anova is not None:
        atomic_write_text(tables / f"{prefix}aoi-anova.csv", result.anova.to_csv(float_format="%.6g"))


def _reproduce_locked(args: ReproduceArgs, out: Path, options: RunnerOptions) -> Path:

    tables, figures = out / "tables", out / "figures"  # created by their first file (after the manifest)
    configs = QUICK_CONFIGS if args.quick else {}
    started = time.perf_counter()
    same_model = args.human_model == "eq5"  # the paper analog's own sessions serve the held-out test too

    _log(args, f"1/5 manual-driving experiment, Eq. 5 drivers ({args.population}, seed {args.seed}, "
         f"{args.noise} noise)", started)
    _manual(args, out / "manual", options, "eq5", 2 if same_model else 1)
    paper_logs = out / "manual" / "session-a" if same_model else out / "manual"
    atomic_write_bytes(out / "truth.json", (paper_logs / "truth.json").read_bytes())

    _log(args, "2/5 personalization", started)
    paper = _personalize(args, paper_logs)
    save_profiles(paper.result.profiles, out / "profiles.json", provenance=paper.provenance)
    _write_stage_tables(paper, tables)

    _log(args, "3/5 validation by construction: P, C1 and C2 against the Eq. 5 truth", started)
    validation = run_validation(out / "validation", list(paper.result.profiles), paper.truth, seed=args.seed,
                                options=options, progress=args.progress, config=configs.get("following", {}))
    atomic_write_text(tables / "metrics.csv", validation.metrics.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(tables / "statistics.csv",
                      statistics_table(validation.comparisons).to_csv(index=False, float_format="%.6g"))

    _log(args, f"4/5 held-out validation, {args.human_model} drivers: every pilot against each driver's "
               "session B", started)
    if same_model:
        sessions, held = out / "manual", paper
    else:
        _manual(args, out / "heldout" / "sessions", options, args.human_model, 2)
        sessions = out / "heldout" / "sessions"
        held = _personalize(args, sessions / "session-a")
        save_profiles(held.result.profiles, out / "heldout" / "profiles.json", provenance=held.provenance)
        _write_stage_tables(held, tables, prefix="heldout-")
    heldout = run_heldout_validation(out / "heldout" / "validation", list(held.result.profiles),
                                     sessions / "session-b", seed=args.seed, options=options, progress=args.progress)
    atomic_write_text(tables / "heldout-metrics.csv", heldout.metrics.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(tables / "heldout-statistics.csv", heldout.statistics.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(tables / "heldout-reliability.csv", heldout.reliability.to_csv(index=False, float_format="%.6g"))

    _log(args, "5/5 figures and report", started)
    shown = _figures(paper, validation, heldout, figures)
    runs = record_run(out / TIMING_FILE, time.perf_counter() - started, quick=args.quick, workers=args.workers)
    seconds = describe_runs(runs, load_runs(out / TIMING_FILE)[1])
    report = _report_markdown(args, paper, validation, held, heldout, seconds, shown)
    atomic_write_text(out / "report.md", report)
    _log(args, f"done in {time.perf_counter() - started:.0f} s (in all: {seconds}): {out / 'report.md'}")
    return out / "report.md"


def _figures(paper: _Stage, validation: Any, heldout: Any, figures: Path) -> str:
    """The paper's figure analogs of the by-construction run, and the held-out distances."""
    from experiments.analysis import paper_figures  # matplotlib: only when figures are drawn


    result = paper.result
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
    log = load_episode(driver_log_paths(paper.logs, shown)["following"])
    cases = result.case_table[result.case_table["driver_id"] == shown]
    paper_figures.plot_case_grid(log.data, log.metadata["cases"], dict(zip(cases["case"], cases["affected"])),
                                 figures / "fig5_cases.png",
                                 title=f"Driver {shown}: ego (red) and leader (blue dashed), affected cases green")
    paper_figures.plot_affected_share(drivers, figures / "fig6_affected.png")
    if result.clustering is not None:  # cluster_centers_ are ordered as STYLE_NAMES: affected first
        gap = result.separability
        verdict = "" if gap is None else f"; gap statistic: two styles {'' if gap.separable else 'not '}separable"
        paper_figures.plot_clustering(drivers, result.clustering.cluster_centers_, STYLE_NAMES,
                                      figures / "fig9_clustering.png", style_column="kmeans_style",
                                      title=f"the paper's K-means clusters{verdict}")
    distance = validation.comparisons.get("preference_distance")
    paper_figures.plot_measure_by_algorithm(validation.metrics, figures / "preference_distance.png",
                                            anova=(distance.one_way.f, distance.one_way.p) if distance else None,
                                            ylabel="distance to the Eq. 5 truth")
    paper_figures.plot_measure_by_algorithm(heldout.metrics, figures / "heldout_response_mismatch.png",
                                            measure="response_mismatch_m",
                                            ylabel="response mismatch to the B drive [m]",
                                            column="pilot", conditions=(*COMPARATORS, FLOOR))
    return shown


def _demote(markdown: str, levels: int) -> str:
    """Push every heading of an embedded Markdown document ``levels`` levels down."""
    return "\n".join("#" * levels + line if line.startswith("#") else line for line in markdown.splitlines())


def _case_grid_driver(drivers: pd.DataFrame) -> str:
    """The driver of the Fig. 5 analog: the fitted-affected driver with the most affected cases."""
    affected = drivers[drivers["style"] == "affected"]
    rows = affected if not affected.empty else drivers
    return str(rows.sort_values(["pc_a", "driver_id"], ascending=[False, True]).iloc[0]["driver_id"])


def _gaze_table(anova: Any) -> str:
    if anova is None:
        return ""
    rows = "\n".join(f"| {aoi} | {row['mean_affected']:.1f} | {row['mean_unaffected']:.1f} | {row['F']:.2f} | "
                     f"{row['p']:.2g} |" for aoi, row in anova.iterrows())
    return ("| AOI (following) | affected [%] | unaffected [%] | F | p |\n|---|---|---|---|---|\n" + rows
            + "\n\nThe paper: panel 13.1 vs 19.3 % (p = 0.24), front 53.2 vs 42.6 % (F = 31.6, p = 0.00006).")


def _construction_verdict(validation: Any) -> str:
    distance = validation.comparisons.get("preference_distance")
    if distance is None:
        return ""
    best = min(distance.means, key=distance.means.get)
    return (f"P has the lowest mean distance to the Eq. 5 truth: {'yes' if best == 'P' else 'no (' + best + ')'}; "
            f"lowest for {p_lowest_share(validation.metrics):.0%} of the drivers; one-way ANOVA "
            f"F = {distance.one_way.f:.2f}, p = {distance.one_way.p:.2g}; repeated-measures ANOVA "
            f"F = {distance.repeated.f:.2f}, p = {distance.repeated.p:.2g}. This holds largely by construction: "
            "the drivers, the pilot P and the score are the same Eq. 5 model.")


def _recovery_figures(recovery: Any) -> str:
    return (f"styles {recovery.style_accuracy:.0%} right, alpha MAE {recovery.affected_profile_alpha_mae['pooled']:.3f} "
            f"and tau MAE {recovery.affected_profile_tau_mae_s['pooled']:.3f} s over the {recovery.n_affected} true "
            f"responders (pooled profiles), T_p MAE {recovery.time_headway_mae_s:.3f} s")


def _noise_line(args: ReproduceArgs, paper: _Stage, held: _Stage) -> str:
    """The noise level of every driver here and the recovery it allowed."""
    sizes = "literature sizes" if args.noise == "literature" else "the reduced sizes of `--noise low`"
    line = (f"**Noise: `{args.noise}`** (HDM perception errors and lane wander at {sizes}; "
            f"docs/human-driver-model.md). Recovery against the truth: Eq. 5 drivers: {_recovery_figures(paper.recovery)}")
    if held is not paper:
        line += f"; {args.human_model} drivers, session A: {_recovery_figures(held.recovery)}"
    return line + "."


def _report_markdown(args: ReproduceArgs, paper: _Stage, validation: Any, held: _Stage, heldout: Any,
                     seconds: str, shown: str) -> str:

    mode = f"--quick ({len(paper.truth)} drivers, shortened scenario)" if args.quick else "full fidelity"
    held_recovery = "" if held is paper else \
        f"Personalization of the {args.human_model} drivers on session A:\n\n{_demote(held.recovery.to_markdown(), 2)}"
    return f"""# hwp reproduce: the paper's pipeline, simulated

**Everything in this report is simulated.** The drivers are simulated human drivers
(`controllers.human`, `controllers.lateral_models`) of the `{args.population}` population (seed
{args.seed}; ground truth in `truth.json`), not people. No measure here is a workload measure:
the paper's Fig. 11/12 show ECG workload, which needs real participants (`hwp drive`,
`hwp workload`). Run: {mode}, {seconds}.

{_noise_line(args, paper, held)}

# Part I. By construction (the paper analog)

The drivers follow the paper's own Eq. 5, the pilot P is Eq. 5 fitted to them, and the
score is the distance to Eq. 5 with the true parameters. This part reproduces the
paper's pipeline; it cannot show that personalization helps a driver the method did not
invent.

## 1. Manual-driving experiment and personalization (paper sections 2.2, 3.3)

Figures: [gaze per group (Fig. 4/10)](figures/fig4_10_gaze.png),
[case grid of driver {shown} (Fig. 5)](figures/fig5_cases.png),
[affected cases per driver (Fig. 6)](figures/fig6_affected.png),
[style clustering (Fig. 9)](figures/fig9_clustering.png).

{_gaze_table(paper.result.anova)}

{_demote(paper.recovery.to_markdown(), 2)}

## 2. Validation against the Eq. 5 truth (paper section 4, by construction)

{_construction_verdict(validation)}

Figure: [distance to the truth per driver and algorithm](figures/preference_distance.png).
Tables: `tables/metrics.csv`, `tables/statistics.csv`.

{_demote(summary_markdown(validation), 2)}

# Part II. Held-out ({args.human_model} drivers)

The drivers drove two sessions with independent noise and traffic, session B on a leader
script of its own; they were personalized on session A, and every pilot drove each
driver's session-B realisation and is scored against what the driver did there
(`docs/validation.md`). The verdicts are also in `heldout/validation/heldout-verdict.json`.

{held_recovery}

{_demote(heldout_markdown(heldout), 1)}

Figure: [response mismatch per driver and pilot](figures/heldout_response_mismatch.png).
Tables: `tables/heldout-metrics.csv`, `tables/heldout-statistics.csv`, `tables/heldout-reliability.csv`.

![held-out](figures/heldout_response_mismatch.png)
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "reproduce", help="run the main job: the paper's pipeline by construction and on held-out drives",
        description="Manual-driving experiment, personalization, validation against the Eq. 5 truth, and the "
                    "held-out validation (resumable); one report.")
    parser.add_argument("--out", default="results", help="output folder (default: results)")
    parser.add_argument("--population", default="table2",
                        help="'table2' (default), 'random:N', 'null:N' or 'uniform:N'")
    parser.add_argument("--human-model", default="eq5",
                        help="the drivers of the held-out part: eq5 (default), two-point, intermittent, nonlinear "
                             "or mixed (docs/human-driver-model.md)")
    parser.add_argument("--noise", default="literature", choices=NOISE_LEVELS,
                        help="sizes of the drivers' perception errors and lane wander: literature (default) or low "
                             "(docs/human-driver-model.md)")
    add_seed_option(parser)
    add_runner_options(parser, workers=None)
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_DRIVERS} drivers, shortened scenario")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")

    def run(args: argparse.Namespace) -> int:
        options = runner_options(args)
        report = reproduce(ReproduceArgs(out=args.out, population=args.population, seed=args.seed,
                                         workers=options.workers, quick=args.quick, progress=not args.no_progress,
                                         backend=options.backend, ray_address=options.ray_address,
                                         human_model=args.human_model, noise=args.noise))
        print(f"wrote {report}")
        return 0

    parser.set_defaults(func=run)
