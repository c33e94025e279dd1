"""``hwp personalize``: driving styles and personal T_p, alpha, tau from logged driving.

Reads every driver's following-driving episode log and gaze logs under ``LOGDIR`` (found
from the files' metadata, e.g. the output of ``hwp manual``), runs
:func:`personalization.pipeline.personalize` and writes, next to ``--out``:

* ``FILE``: the profiles (``hwp.profiles/1``); per-driver details under
  ``extra["personalization"]``,
* ``<stem>-cases.csv``: the per-case table (both Hausdorff distances, lag, affected flag,
  per-case grid alpha, tau and fit error),
* ``<stem>-drivers.csv``: one row per driver (pc_a, pc_g, style, T_p, both lateral fits),
* ``<stem>.md``: a Markdown summary (styles, the AOI ANOVA, skipped cases, notes),
* with a ``truth.json`` in ``LOGDIR``: ``<stem>-recovery.md`` and ``<stem>-recovery.json``,
  the recovery of the true styles and parameters (also printed).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from controllers.profiles import load_profiles, save_profiles
from hwp_env.io import atomic_write_json, atomic_write_text
from hwp_env.errors import ConfigError
from personalization.pipeline import (
    METHODS,
    PersonalizationConfig,
    PersonalizationResult,
    RecoveryReport,
    discover_driver_logs,
    personalize,
    recovery_report,
)
from personalization.similarity import ALIGNMENTS, DIRECTIONS, AffectedTest

TRUTH_FILE = "truth.json"


@dataclass
class PersonalizeArgs:
    """Arguments of ``hwp personalize``."""

    log_dir: str
    out: str
    method: str = "pooled"
    seed: int = 0
    skip_bad_cases: bool = False
    direction: str = "closer"
    align: str = "mean"


def _summary_markdown(result: PersonalizationResult, args: PersonalizeArgs, seconds: float) -> str:
    lines = [
        f"# hwp personalize: {len(result.drivers)} drivers from `{args.log_dir}`",
        "",
        f"Arguments: `{json.dumps(asdict(args))}`; {seconds:.2f} s.",
        "",
        "| driver | style | pc_a (%) | pc_g (%) | T_p (s) | alpha pooled | tau pooled (s) "
        "| alpha paper | tau paper (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for a, style in zip(result.drivers, result.styles):
        headways = "/".join(f"{v:.2f}" for v in a.time_headway_s.values())
        lines.append(
            f"| {a.driver_id} | {style} | {a.pc_a:.0f} | {a.pc_g:.1f} | {headways} | "
            f"{a.pooled.alpha:.3f} | {a.pooled.tau_s:.2f} | {a.paper.alpha:.3f} | {a.paper.tau_s:.2f} |"
        )
    lines += ["", f"Profiles use the `{args.method}` fit; unaffected drivers get alpha = tau = 0.", ""]
    if result.anova is not None:
        lines += ["## AOI proportions in following driving by style (one-way ANOVA)", "",
                  "| AOI | mean C_a (%) | mean C_u (%) | F | p |", "|---|---|---|---|---|"]
        for aoi, row in result.anova.iterrows():
            lines.append(f"| {aoi} | {row.mean_affected:.2f} | {row.mean_unaffected:.2f} | "
                         f"{row.F:.3f} | {row.p:.3g} |")
        lines.append("")
    lines.append("## Skipped cases")
    lines += [f"- driver {d}, case {c}: {r}" for d, c, r in result.skipped] or ["- none"]
    lines += ["", "## Notes"]
    lines += [f"- {n}" for n in result.notes] or ["- none"]
    return "\n".join(lines) + "\n"


def run(args: PersonalizeArgs) -> tuple[PersonalizationResult, RecoveryReport | None]:
    """The whole command: load, personalize, write the outputs, compare with the truth."""
    if args.method not in METHODS:
        raise ConfigError(f"--method {args.method!r} is not one of {METHODS}")
    start = time.perf_counter()
    config = PersonalizationConfig(
        method=args.method,  # type: ignore[arg-type]
        affected_test=AffectedTest(direction=args.direction, align=args.align),  # type: ignore[arg-type]
        on_bad_case="skip" if args.skip_bad_cases else "error",
        random_state=args.seed,
    )
    out = Path(args.out)
    if not out.parent.is_dir():
        raise ConfigError(f"--out {out}: folder {out.parent} does not exist; create it first")
    drivers = discover_driver_logs(args.log_dir)
    result = personalize(drivers, config)
    seconds = time.perf_counter() - start
    report = None
    truth_path = Path(args.log_dir) / TRUTH_FILE
    if truth_path.is_file():
        report = recovery_report(result, load_profiles(truth_path))

    # Everything is computed before anything is written; each file is written atomically.
    stem = out.with_suffix("")
    save_profiles(result.profiles, out)
    atomic_write_text(f"{stem}-cases.csv", result.case_table.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(f"{stem}-drivers.csv", result.driver_table.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(f"{stem}.md", _summary_markdown(result, args, seconds))
    if report is not None:
        atomic_write_text(f"{stem}-recovery.md", report.to_markdown())
        atomic_write_json(f"{stem}-recovery.json", report.to_dict(), sort_keys=True)
    return result, report


def _main(namespace: argparse.Namespace) -> int:
    args = PersonalizeArgs(
        log_dir=namespace.log_dir, out=namespace.out, method=namespace.method,
        seed=namespace.seed, skip_bad_cases=namespace.skip_bad_cases,
        direction=namespace.direction, align=namespace.align,
    )
    start = time.perf_counter()
    result, report = run(args)
    styles = [s for s in result.styles]
    print(f"hwp personalize: {len(result.drivers)} drivers, {styles.count('affected')} affected, "
          f"{len(result.skipped)} cases skipped; profiles ({args.method}) written to {args.out} "
          f"in {time.perf_counter() - start:.2f} s")
    for note in result.notes:
        print(f"hwp personalize: note: {note}")
    if report is not None:
        print(report.to_markdown(), end="")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "personalize", help="driving styles and personal T_p, alpha, tau from driving logs",
        description="Affected-case test (Hausdorff), K-means driving styles, T_p per speed band and "
                    "alpha/tau from the following-driving and gaze logs under LOGDIR; writes the "
                    "profiles and per-case/per-driver tables, and a recovery report when LOGDIR "
                    "has a truth.json.")
    parser.add_argument("log_dir", metavar="LOGDIR", help="folder with the logs (searched recursively)")
    parser.add_argument("--out", required=True, help="profiles file to write (hwp.profiles/1)")
    parser.add_argument("--method", choices=METHODS, default="pooled",
                        help="alpha/tau written to the profiles: pooled (default) or paper")
    parser.add_argument("--seed", type=int, default=0, help="K-means seed (default 0)")
    parser.add_argument("--skip-bad-cases", action="store_true",
                        help="leave out (and list) cases with NaNs, too few samples or an unsettled "
                             "leader instead of stopping with an error")
    parser.add_argument("--direction", choices=DIRECTIONS, default="closer",
                        help="affected when H(ego, leader) is smaller (closer, default) or larger "
                             "(farther, the paper's wording) than H(reference, leader)")
    parser.add_argument("--align", choices=ALIGNMENTS, default="mean",
                        help="move the ego's mean offset onto the leader's before comparing (mean, "
                             "default) or compare raw offsets (none, the paper)")
    parser.set_defaults(func=_main)
