"""``hwp calibrate-idm``: personal IDM parameters and time headways from real car following.

Per pair a full IDM calibration by differential evolution on the closed-loop spacing
RMSPE; per driver a joint calibration on all their pairs, T_p per speed band by the shared
rule and an ``hwp.profiles/1`` profile (IDM parameters under ``extra["idm"]``); with
``--validate`` leave-one-pair-out validation. Every calibration is one unit of the
experiment runner (``<stem>-work/``: one ``hwp.calibration-unit/1`` JSON per unit and a
manifest per stage), so a rerun reuses finished fits. Outputs and figures:
``docs/car-following-calibration.md``. The library it runs: :mod:`experiments.analysis.idm_calibration`.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controllers.profiles import save_profiles
from experiments.cli.options import (
    FORCE_FLAG,
    add_force_option,
    add_runner_options,
    add_seed_option,
    integer,
    number,
    runner_options,
)
from experiments.runner import RunnerOptions, make_backend, output_lock
from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError, DataFormatError
from hwp_env.io import atomic_write_text, check_output
from hwp_env.messages import plural
from personalization import identifiability as ident
from personalization.car_following import (
    MIN_CALIBRATION_DURATION_S,
    CarFollowingPair,
    load_pairs,
)
from personalization.idm_simulation import params_to_vector
from personalization.idm_validation import validate
from experiments.analysis.idm_calibration import (
    BOUND_SETS,
    CalibrateIdmArgs,
    VALIDATION_BOUNDS,
    VALIDATION_PRIOR_LOG_SPACE,
    VALIDATION_PRIOR_WEIGHT,
    bootstrap_pairs,
    calibrate_drivers,
    calibrate_pairs,
    driver_profiles,
    fitted_names,
    pair_row,
    spacing_figure,
    summary_markdown,
    validate_drivers,
    write_identifiability,
)

__all__ = ["CalibrateIdmArgs", "long_enough", "register", "run", "run_duration_study"]


def long_enough(pairs: Sequence[CarFollowingPair], min_duration_s: float) -> list[CarFollowingPair]:
    """The pairs of at least ``min_duration_s``; a warning on stderr names those left out.

    Raises:
        DataFormatError: when no pair is long enough (the message says what the
            minimum is and why).
    """
    check_scalar(min_duration_s, "--min-duration", min_val=0.0, unit="s")
    if not pairs:
        raise ConfigError("no car-following pair given; pass CSV files or directories")
    kept = [p for p in pairs if p.duration_s >= min_duration_s - 1e-9]
    why = (f"the IDM needs at least {min_duration_s:g} s of car following to identify its parameters "
           "(docs/calibration.md)")
    if not kept:
        longest = max(pairs, key=lambda p: p.duration_s)
        where = longest.source or longest.pair_id
        if len(pairs) == 1:
            raise DataFormatError(f"{where}: pair is {longest.duration_s:.1f} s long; {why}; pass a longer "
                                  "recording (or lower --min-duration at your own risk)")
        raise DataFormatError(f"all {len(pairs)} pairs are shorter than {min_duration_s:g} s (longest "
                              f"{longest.duration_s:.1f} s, {where}); {why}; pass longer recordings "
                              "(or lower --min-duration at your own risk)")
    if len(kept) < len(pairs):
        print(f"hwp calibrate-idm: warning: {len(pairs) - len(kept)} of {plural(len(pairs), 'pair')} are shorter than "
              f"{min_duration_s:g} s and are left out: {why}", file=sys.stderr)
    return kept


def _check_outputs(args: CalibrateIdmArgs, names: list[str], force: bool) -> None:
    """Every output file (``<stem><name>``) and the work folder, before any work: none may be or
    lie inside an input, and no existing file is replaced unless ``force``."""
    stem = Path(args.out).with_suffix("")
    paths = [Path(args.out), *(Path(f"{stem}{name}") for name in names)]
    if paths[0] in paths[1:]:
        raise ConfigError(f"--out {args.out}: another output has its name; name the profiles FILE.json")
    for path in paths:
        check_output(path, inputs=args.paths, force=force, force_flag=FORCE_FLAG)
    # The work folder is resumed: its units are recognised by their hwp.calibration-unit/1 schema.
    check_output(args.work_dir(), inputs=args.paths, kind="folder", force=True, option="the work folder")


def run_duration_study(args: CalibrateIdmArgs, force: bool = False) -> dict[str, Any]:
    """``--duration-study``: refit the pairs of at least 45 s cut to 2 .. 45 s (how the
    minimum duration was derived; serial, not resumable). Writes ``<stem>-duration-study.md``
    and ``-duration-study.csv`` (one row per pair and cut)."""
    pairs = [p for p in load_pairs(args.paths) if p.duration_s >= ident.STUDY_MIN_PAIR_S - 1e-9]
    if not pairs:
        raise DataFormatError(f"--duration-study needs pairs of at least {ident.STUDY_MIN_PAIR_S:g} s to cut; "
                              "none was given")
    stem = Path(args.out).with_suffix("")
    md_path, csv_path = Path(f"{stem}-duration-study.md"), Path(f"{stem}-duration-study.csv")
    for path in (md_path, csv_path):
        check_output(path, inputs=args.paths, force=force, force_flag=FORCE_FLAG)
    settings = args.settings()
    rows = ident.truncation_study(pairs, ident.STUDY_DURATIONS_S, settings.calibrator)
    fitted = fitted_names(settings)
    lines = [f"# Pairs cut shorter ({plural(len(pairs), 'pair')} >= {ident.STUDY_MIN_PAIR_S:g} s, first D seconds refitted)", "",
             ("Median |p_cut - p_whole| / search range per parameter; parameters at a bound per fit; the cut "
              "fit's spacing RMSPE simulated over the whole pair (median, IQR)."), "",
             "| D [s] | " + " | ".join(fitted) + " | at bound per fit | RMSPE over the whole pair |",
             "|---" * (len(fitted) + 3) + "|"]
    for r in ident.summarise_truncation(rows, fitted):
        lines.append(f"| {r['duration_s']:g} | " + " | ".join(f"{r[n]:.2f}" for n in fitted)
                     + f" | {r['at_bound']:.1f} | {r['full_rmspe']:.1%} ({r['full_rmspe_q1']:.1%} to "
                     f"{r['full_rmspe_q3']:.1%}) |")
    atomic_write_text(csv_path, pd.DataFrame(rows).to_csv(index=False))
    atomic_write_text(md_path, "\n".join(lines) + "\n")
    return {"outputs": [md_path, csv_path], "rows": rows}


def run(args: CalibrateIdmArgs, *, force: bool = False) -> dict[str, Any]:
    """The whole command; returns the results (also used by the benchmark). ``force``:
    replace existing output files (never an input)."""
    out = Path(args.out)
    if isinstance(args.workers, bool) or not isinstance(args.workers, int) or args.workers < 1:
        raise ConfigError(f"--workers {args.workers} is invalid; give a number of processes >= 1")
    options = args.runner_options()
    make_backend(options)
    if args.validate and args.validation_bounds not in BOUND_SETS:
        raise ConfigError(f"validation bounds {args.validation_bounds!r} unknown; use one of {sorted(BOUND_SETS)}")
    if args.identifiability:
        check_scalar(args.bootstrap, "--bootstrap", min_val=2, integer=True)
    if args.duration_study:
        return run_duration_study(args, force)
    pairs = long_enough(load_pairs(args.paths), args.min_duration_s)
    _check_outputs(args, [".md", "-pairs.csv", "-spacing.png"]
                   + (["-identifiability.md", "-identifiability.csv"] if args.identifiability else []), force)
    with output_lock(args.work_dir()) as work:
        return _run_locked(args, out, pairs, options, work)


def _run_locked(args: CalibrateIdmArgs, out: Path, pairs: list[CarFollowingPair], options: RunnerOptions,
                work: Path) -> dict[str, Any]:
    start = time.perf_counter()
    settings = args.settings()
    common = {"settings": settings, "options": options, "work_dir": work, "progress": args.progress}
    pair_fits = calibrate_pairs(pairs, **common)
    pair_time = time.perf_counter() - start
    driver_fits = calibrate_drivers(pairs, **common)
    validation = None
    validation_time = 0.0
    if args.validate:
        started = time.perf_counter()
        validation = validate_drivers(
            pairs,
            pair_fits,
            prior_weight=args.prior_weight,
            prior_log_space=args.prior_log_space,
            bounds=args.validation_bounds,
            min_duration_s=args.min_validation_s,
            **common,
        )
        validation_time = time.perf_counter() - started
    boot = bootstrap_pairs(pairs, args.bootstrap, **common) if args.identifiability else None
    elapsed = time.perf_counter() - start

    fitted = fitted_names(settings)
    pair_theta = np.array([np.append(params_to_vector(f.params), f.reaction_time_s) for f in pair_fits])
    pair_boot = None if boot is None else [np.array(b.samples) for b in boot]
    pair_assess = ident.assess(pair_theta, fitted, pair_boot)
    driver_theta = np.array([np.append(params_to_vector(p), tau) for p, tau, _ in driver_fits.values()])
    assessments = {**{("driver", d): a for d, a in zip(driver_fits, ident.assess(driver_theta, fitted))},
                   **{("pair", f.pair_id): a for f, a in zip(pair_fits, pair_assess)}}
    save_profiles(driver_profiles(pairs, pair_fits, driver_fits, assessments=assessments), out)
    stem = out.with_suffix("")
    table = pd.DataFrame([pair_row(f, a, fitted) for f, a in zip(pair_fits, pair_assess)])
    csv_path = Path(f"{stem}-pairs.csv")
    atomic_write_text(csv_path, table.to_csv(index=False))
    extra_outputs = []
    if pair_boot is not None:
        extra_outputs = write_identifiability(Path(f"{stem}-identifiability.md"), args, pair_fits, pair_theta,
                                              pair_boot, pair_assess, fitted)
    fits = {f.pair_id: f for f in pair_fits}
    shown = sorted(pairs, key=lambda p: -p.duration_s)[: max(args.figure_pairs, 1)]
    figure = Path(f"{stem}-spacing.png")
    spacing_figure(shown, fits, figure)
    md = summary_markdown(args, pair_fits, driver_fits, validation, figure.name, elapsed, assessments)
    md_path = out.with_suffix(".md")
    atomic_write_text(md_path, md)
    return {
        "pairs": pairs,
        "pair_fits": pair_fits,
        "driver_fits": driver_fits,
        "validation": validation,
        "pair_time_s": pair_time,
        "validation_time_s": validation_time,
        "elapsed_s": elapsed,
        "outputs": [out, md_path, csv_path, figure, *extra_outputs],
        "assessments": assessments,
        "work_dir": work,
    }


def _main(ns: argparse.Namespace) -> int:
    options = runner_options(ns)
    args = CalibrateIdmArgs(
        paths=list(ns.paths),
        out=ns.out,
        workers=options.workers,
        backend=options.backend,
        ray_address=options.ray_address,
        progress=not ns.no_progress,
        seed=ns.seed,
        fit_exponent=not ns.fixed_exponent,
        fit_reaction_time=not ns.no_reaction_time,
        validate=ns.validate,
        prior_weight=ns.prior_weight,
        prior_log_space=not ns.linear_prior,
        validation_bounds=ns.validation_bounds,
        min_duration_s=ns.min_duration,
        identifiability=ns.identifiability,
        bootstrap=ns.bootstrap,
        duration_study=ns.duration_study,
    )
    result = run(args, force=ns.force)
    for path in result["outputs"]:
        print(path)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``calibrate-idm`` to the ``hwp`` command."""
    parser = subparsers.add_parser(
        "calibrate-idm",
        help="calibrate personal IDM parameters on recorded car-following pairs",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    parser.add_argument("paths", nargs="+", metavar="PATH", help="CSV files or directories of them")
    parser.add_argument("--out", required=True, metavar="FILE", help="profiles file to write (JSON)")
    add_runner_options(parser)
    add_force_option(parser, "existing output files (the profiles and the tables and figures beside them)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    add_seed_option(parser, "optimiser seed")
    parser.add_argument(
        "--fixed-exponent", action="store_true", help="hold delta at 4 (default: fitted)"
    )
    parser.add_argument(
        "--no-reaction-time", action="store_true", help="no reaction time (default: fitted, 0 .. 2 s)"
    )
    parser.add_argument(
        "--validate", action="store_true", help="also leave-one-pair-out validation per driver"
    )
    parser.add_argument(
        "--prior-weight",
        type=float,
        default=CalibrateIdmArgs.prior_weight,
        help=f"weight of the pooled prior in validation fits (default {VALIDATION_PRIOR_WEIGHT:g}; 0 disables it)",
    )
    parser.add_argument(
        "--linear-prior",
        action="store_true",
        default=not VALIDATION_PRIOR_LOG_SPACE,
        help="pooled prior on the parameters themselves (default: on log(1 + p))",
    )
    parser.add_argument(
        "--validation-bounds",
        choices=sorted(BOUND_SETS),
        default=VALIDATION_BOUNDS,
        help=f"bounds of the validation fits (default {VALIDATION_BOUNDS})",
    )
    parser.add_argument(
        "--min-duration", type=number(min_value=0.0), default=MIN_CALIBRATION_DURATION_S, metavar="S",
        help=f"shortest pair calibrated [s] (default {MIN_CALIBRATION_DURATION_S:g}: shorter pairs cannot "
        "identify the IDM parameters, see docs/calibration.md)",
    )
    parser.add_argument(
        "--identifiability", action="store_true",
        help="also block-bootstrap every pair and write <stem>-identifiability.md/.csv",
    )
    parser.add_argument(
        "--bootstrap", type=integer(min_value=2), default=CalibrateIdmArgs.bootstrap, metavar="N",
        help=f"bootstrap resamples per pair with --identifiability (default {CalibrateIdmArgs.bootstrap})",
    )
    parser.add_argument(
        "--duration-study", action="store_true",
        help="only refit the pairs >= 45 s cut to 2 .. 45 s and write <stem>-duration-study.md/.csv",
    )
    parser.set_defaults(func=_main)
